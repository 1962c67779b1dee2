"""`SoftsenseSSPOR`: any softsense placement strategy behind the PySensors ``SSPOR`` surface.

For users of the PySensors ecosystem: ``fit(X)`` on a snapshot matrix, ``get_selected_sensors()``
(feature indices, best first), ``predict(x_sensors)`` (the full state reconstructed linearly from
the selected features), ``score``, ``reconstruction_error``, ``selected_sensors``,
``set_number_of_sensors`` -- the names and formulas of ``pysensors.reconstruction.SSPOR`` (0.4),
with the sensors chosen by ``make_strategy(strategy, **settings)``::

    model = SoftsenseSSPOR("variance", n_sensors=5, basis_modes=8).fit(X)  # X (samples, features)
    x_hat = model.predict(X[:, model.get_selected_sensors()])             # (samples, features)

**Features and candidates.** PySensors treats a feature (one column of X) as one scalar sensor
location; softsense treats a *candidate* as one physical sensor that reads C channels. The
``channels`` argument says how many consecutive features one candidate owns:

- ``channels=1`` (the default, PySensors' convention): every feature is its own candidate, so a
  PySensors snapshot matrix works as it is and ``"qr"`` selects what ``SSPOR`` selects.
- ``channels=C``: features ``i C, ..., i C + C - 1`` are candidate i's channels. A softsense
  reading array (frames, N, C) maps to ``X = readings.reshape(frames, N * C)`` (channels
  candidate-major, as `QRPlacement.feature_matrix` orders them); ``n_sensors`` then counts
  candidates and `get_selected_sensors` returns all C features of each chosen candidate, in the
  order the candidates were chosen. Use this for softsense data: one strain sensor reads all its
  channels at once, so picking one of its channels and not the others saves nothing.

**Basis.** ``basis_modes=None`` is PySensors' default ``Identity`` basis (every sample is a mode:
``basis_matrix_ = X.T``); ``basis_modes=r`` its ``SVD(n_basis_modes=r)``: the r leading right
singular vectors of the *uncentred* X (PySensors' ``SVD`` assumes the user centred X). Here the
SVD is exact (LAPACK), where PySensors' default is scikit-learn's randomized SVD; they agree to
rounding on data whose spectrum has a gap after mode r (tested on a planted rank-r matrix and on
rollout readings).

**Strategies.** ``"qr"`` is QR column pivoting of the basis, ``scipy.linalg.qr(basis_matrix_.T,
pivoting=True)`` -- the call of PySensors' ``QR`` optimizer -- with the ranking beyond the r-th
sensor permuted by ``numpy.random.default_rng(seed)`` as ``SSPOR.fit(X, seed=seed)`` does, so
with ``channels=1`` the whole ranking equals ``SSPOR``'s. (`QRPlacement` is the same pivoting on
the centred float32 readings rather than on a basis, which is why the adapter does not call it.)
Every other name (``random``, ``variance``, ``farthest_point``, ``ridge_greedy``, ``manual``,
``full``, ``learned``) is ``make_strategy(name, **settings).fit(data, n_sensors, seed)`` on a
`PlacementData` made from X: readings (samples, N, 2 d) with the candidate's ``channels``
features first and zero channels after (a `PlacementData` has 2 d channels); targets = the same
array, i.e. the supervised strategies and ``learned`` learn to reconstruct X itself. Rest
positions are ``fit``'s ``rest_positions`` (N, d) in metres or, without them, candidate i at
(i, 0, ...): the feature index as a position on a line, PySensors' one-dimensional picture.

Only ``learned`` imports torch (when it is fitted); scipy is imported by the methods that solve.
"""

from __future__ import annotations

import math
import operator
import warnings
from collections.abc import Callable

import numpy as np

from .baselines import LAZY_STRATEGIES, STRATEGIES, PlacementData, make_strategy
from .placement import Placement

__all__ = ["SoftsenseSSPOR"]


def _positive_int(value, name: str) -> int:
    try:
        v = operator.index(value)  # ints and numpy ints; rejects 2.5 and "3"
    except TypeError:
        raise ValueError(f"{name} must be a positive integer, got {value!r}") from None
    if isinstance(value, bool) or v < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(v)


class SoftsenseSSPOR:
    """A softsense placement strategy with the ``SSPOR`` interface (module docstring).

    Args:
        strategy: a strategy name (`baselines.STRATEGIES`, ``"learned"``) or a strategy object
            with ``fit(data, budget, seed) -> Placement``.
        n_sensors: the number of candidates to select (= features when ``channels=1``).
        basis_modes: r, the SVD modes of the reconstruction basis; None: the identity basis
            (every training sample is a mode), as in PySensors.
        seed: seeds the strategy (``random``, ``learned``) and ``qr``'s shuffle beyond mode r.
        channels: consecutive features per candidate (1: every feature is a candidate).
        settings: the strategy's constructor settings (e.g. ``epochs=20`` for ``learned``);
            ``qr`` takes none.

    Fitted: ``basis_matrix_`` (n_features, r) float64; ``singular_values_`` (r,) the RMS over
    samples of X's coordinates on each mode (PySensors' ``singular_values``, the prior of
    ``predict(method=None)``); ``ranked_sensors_`` (features) and ``ranked_candidates_``
    (candidates), best first: every one for ``qr`` and ``variance``, the ``n_sensors`` chosen
    for the others; ``placement_`` the softsense `Placement` of the selected candidates;
    ``strategy_`` the fitted strategy object (None for ``qr``); ``rest_positions_`` (N, d) the
    candidates' positions the strategy saw; ``n_features_in_``.
    """

    def __init__(
        self,
        strategy="qr",
        n_sensors: int = 5,
        basis_modes: int | None = None,
        seed: int = 0,
        channels: int = 1,
        **settings,
    ) -> None:
        if isinstance(strategy, str):
            if strategy not in STRATEGIES and strategy not in LAZY_STRATEGIES:
                valid = ", ".join(sorted({*STRATEGIES, *LAZY_STRATEGIES}))
                raise ValueError(f"unknown placement strategy {strategy!r}; valid names: {valid}")
            if strategy == "qr" and settings:
                raise ValueError(
                    f"the adapter's qr pivots the basis and takes no settings, got "
                    f"{sorted(settings)}"
                )
        elif not callable(getattr(strategy, "fit", None)):
            raise ValueError(
                f"strategy must be a name or have fit(data, budget, seed): {strategy!r}"
            )
        elif settings:
            raise ValueError("settings go to a strategy given by name, not to a strategy object")
        self.strategy = strategy
        self.n_sensors = _positive_int(n_sensors, "n_sensors")
        self.basis_modes = (
            None if basis_modes is None else _positive_int(basis_modes, "basis_modes")
        )
        self.seed = int(seed)
        self.channels = _positive_int(channels, "channels")
        self.settings = settings

    # -- fitting -------------------------------------------------------------------------------

    def fit(self, X, rest_positions: np.ndarray | None = None, robot: str = "") -> SoftsenseSSPOR:
        """Choose ``n_sensors`` candidates from the snapshot matrix ``X`` (n_samples,
        n_features), e.g. ``readings.reshape(frames, -1)``; ``rest_positions`` (N, d) metres of
        the N = n_features / channels candidates (optional); ``robot`` goes into the
        `Placement`. Returns self."""
        x = self._check_matrix(X)
        m, n_features = x.shape
        c = self.channels
        if n_features % c:
            raise ValueError(
                f"X has {n_features} features, not a multiple of channels={c} per candidate"
            )
        n = n_features // c
        if self.n_sensors > n:
            raise ValueError(f"n_sensors={self.n_sensors} exceeds the {n} candidates of X")
        self.basis_matrix_ = self._basis(x)
        r = self.basis_matrix_.shape[1]
        self.singular_values_ = np.linalg.norm(x @ self.basis_matrix_, axis=0) / math.sqrt(m)
        rest = self._rest_positions(rest_positions, n)
        self.rest_positions_ = rest
        if self.strategy == "qr":
            from scipy.linalg import qr

            ranked = qr(self.basis_matrix_.T, pivoting=True)[2]
            # SSPOR.fit shuffles the ranks beyond the r-th: they are arbitrary there (every
            # residual of the pivoting is ~0), and a fixed order would look meaningful.
            ranked[r:] = np.random.default_rng(self.seed).permutation(ranked[r:])
            candidate = ranked // c
            _, first = np.unique(candidate, return_index=True)  # first occurrence, in order
            self.ranked_candidates_ = candidate[np.sort(first)]
            self.strategy_ = None
            chosen = sorted(self.ranked_candidates_[: self.n_sensors].tolist())  # as Placement
            settings = {"basis_modes": self.basis_modes, "channels": c, "seed": self.seed}
            self.placement_ = Placement(
                chosen, len(chosen), "qr", robot, rest[chosen].tolist(), settings
            )
        else:
            self._fit_strategy(x.reshape(m, n, c), rest, robot)
        self.ranked_sensors_ = (self.ranked_candidates_[:, None] * c + np.arange(c)).ravel()
        self.n_features_in_ = n_features
        return self

    def _basis(self, x: np.ndarray) -> np.ndarray:
        if self.basis_modes is None:
            return x.T.copy()  # PySensors' Identity basis
        r = self.basis_modes
        if r > min(x.shape):
            raise ValueError(
                f"basis_modes={r} exceeds min(n_samples, n_features) = {min(x.shape)} of X"
            )
        vt = np.linalg.svd(x, full_matrices=False)[2]
        return vt[:r].T.copy()

    def _rest_positions(self, rest_positions, n: int) -> np.ndarray:
        if rest_positions is None:
            d = max(1, math.ceil(self.channels / 2))
            rest = np.zeros((n, d))
            rest[:, 0] = np.arange(n)  # the feature index as a position on a line
            return rest
        rest = np.asarray(rest_positions, dtype=np.float64)
        if rest.ndim != 2 or rest.shape[0] != n:
            raise ValueError(f"rest_positions must be (N={n}, d), got shape {rest.shape}")
        if self.channels > 2 * rest.shape[1]:
            raise ValueError(
                f"channels={self.channels} exceeds the 2 d = {2 * rest.shape[1]} channels of "
                f"a {rest.shape[1]}D candidate"
            )
        return rest

    def _fit_strategy(self, readings: np.ndarray, rest: np.ndarray, robot: str) -> None:
        m, n, c = readings.shape
        padded = np.zeros((m, n, 2 * rest.shape[1]))
        padded[..., :c] = readings  # a PlacementData has 2 d channels; the rest read zero
        data = PlacementData(padded, rest, robot, targets=padded.reshape(m, -1))
        if isinstance(self.strategy, str):
            strategy = make_strategy(self.strategy, **self.settings)
        else:
            strategy = self.strategy
        self.placement_ = strategy.fit(data, self.n_sensors, self.seed)
        self.strategy_ = strategy
        chosen = set(self.placement_.indices)
        # The strategy's own order where it has one (ridge_greedy, farthest_point: order of
        # addition; variance: the full ranking); otherwise a placement is a set: sorted.
        order = getattr(strategy, "order_", None)
        if order is None:
            order = getattr(strategy, "ranking_", None)
        order = np.asarray(order if order is not None else self.placement_.indices, dtype=int)
        if set(order[: self.n_sensors].tolist()) != chosen:
            order = np.asarray(self.placement_.indices)
        self.ranked_candidates_ = order

    # -- selection -----------------------------------------------------------------------------

    def _check_fitted(self) -> None:
        if not hasattr(self, "ranked_sensors_"):
            raise ValueError("this SoftsenseSSPOR is not fitted yet; call fit(X) first")

    def get_selected_sensors(self) -> np.ndarray:
        """(n_sensors * channels,) feature indices of the selected sensors, best first (a
        candidate's channels together)."""
        self._check_fitted()
        return self.ranked_sensors_[: self.n_sensors * self.channels]

    @property
    def selected_sensors(self) -> np.ndarray:
        """`get_selected_sensors`."""
        return self.get_selected_sensors()

    @property
    def selected_candidates(self) -> np.ndarray:
        """(n_sensors,) candidate indices of the selection, best first (= the features when
        ``channels=1``; sorted, they are ``placement_.indices``)."""
        self._check_fitted()
        return self.ranked_candidates_[: self.n_sensors]

    def get_all_sensors(self) -> np.ndarray:
        """Every feature the strategy ranks, best first (all of them for ``qr`` and
        ``variance``; the selected ones for strategies that choose a set)."""
        self._check_fitted()
        return self.ranked_sensors_

    @property
    def all_sensors(self) -> np.ndarray:
        """`get_all_sensors`."""
        return self.get_all_sensors()

    @property
    def singular_values(self) -> np.ndarray:
        """PySensors' name for ``singular_values_``."""
        self._check_fitted()
        return self.singular_values_

    def set_number_of_sensors(self, n_sensors: int) -> None:
        """Use the first ``n_sensors`` candidates of the ranking, without refitting (a strategy
        that ranks only its selection cannot give more: refit with a larger ``n_sensors``)."""
        self._check_fitted()
        k = _positive_int(n_sensors, "n_sensors")
        if k > len(self.ranked_candidates_):
            raise ValueError(
                f"the {self.strategy_name} strategy ranked {len(self.ranked_candidates_)} "
                f"candidates; refit with n_sensors={k}"
            )
        self.n_sensors = k
        chosen = sorted(self.ranked_candidates_[:k].tolist())
        old = self.placement_
        rest = self.rest_positions_[chosen].tolist()
        self.placement_ = Placement(chosen, k, old.strategy, old.robot, rest, old.settings)

    set_n_sensors = set_number_of_sensors

    @property
    def strategy_name(self) -> str:
        return self.strategy if isinstance(self.strategy, str) else self.strategy.name

    # -- reconstruction ------------------------------------------------------------------------

    def predict(
        self,
        x,
        method: str | None = "unregularized",
        prior="decreasing",
        noise: float | None = None,
        **solve_kws,
    ) -> np.ndarray:
        """The full state from the selected sensors' values: ``x`` (n_samples, n_selected) or
        (n_selected,), columns in `get_selected_sensors` order -> (n_samples, n_features) or
        (n_features,).

        ``method="unregularized"`` (the default here): ``Psi (Psi_S)^+ x``, the least-squares
        fit of the basis coordinates to the sensors (``scipy.linalg.solve`` when as many
        features are selected as there are modes, ``lstsq`` otherwise), SSPOR's formula for
        that method. ``method=None``: SSPOR's own default, the regularised reconstruction with
        a Gaussian ``prior`` on the mode coordinates (``"decreasing"``: ``singular_values_``,
        or an (r,) array) and sensor ``noise`` (None: the prior's mean, with SSPOR's warning).
        Both are linear in ``x``."""
        self._check_fitted()
        sensors = self.get_selected_sensors()
        x = self._check_sensor_values(x, len(sensors))
        if method == "unregularized":
            out = self._lstsq_predict(x.T, sensors, **solve_kws).T
        elif method is None:
            out = self._regularized_predict(x.T, sensors, prior, noise).T
        else:
            raise ValueError(f"method must be 'unregularized' or None, got {method!r}")
        return out

    def _lstsq_predict(self, values: np.ndarray, sensors: np.ndarray, **solve_kws) -> np.ndarray:
        """(k, ...) sensor values -> (n_features, ...) = Psi (Psi_S)^+ values."""
        from scipy.linalg import lstsq, solve

        psi = self.basis_matrix_
        if len(sensors) == psi.shape[1]:
            return psi @ solve(psi[sensors], values, **solve_kws)
        return psi @ lstsq(psi[sensors], values, **solve_kws)[0]

    def _regularized_predict(self, values, sensors, prior, noise) -> np.ndarray:
        psi = self.basis_matrix_
        if isinstance(prior, str) and prior == "decreasing":
            prior = self.singular_values_
        else:
            prior = np.asarray(prior, dtype=np.float64)
            if prior.shape != (psi.shape[1],):
                raise ValueError(f"prior must be of shape ({psi.shape[1]},), got {prior.shape}")
        if noise is None:
            msg = "noise is None. noise will be set to the average of the computed prior"
            warnings.warn(msg, stacklevel=3)  # SSPOR's warning, pointing at predict's caller
            noise = prior.mean()
        sel = psi[sensors]
        composite = np.diag(1.0 / prior**2) + sel.T @ sel / noise**2
        return psi @ np.linalg.solve(composite, sel.T @ values / noise**2)

    def score(
        self,
        x,
        y=None,
        score_function: Callable | None = None,
        score_kws: dict | None = None,
        solve_kws: dict | None = None,
    ) -> float:
        """Minus the RMS error of the unregularised reconstruction of ``x`` (n_samples,
        n_features) from its selected columns (higher is better, as scikit-learn expects), or
        ``score_function(x, x_hat, **score_kws)``. ``y`` is ignored (scikit-learn's API)."""
        self._check_fitted()
        x = self._check_matrix(x, self.n_features_in_)
        pred = self.predict(x[:, self.get_selected_sensors()], **(solve_kws or {}))
        if score_function is None:
            return -float(np.sqrt(np.mean((pred - x) ** 2)))
        return score_function(x, pred, **(score_kws or {}))

    def reconstruction_error(
        self, x_test, sensor_range=None, score: Callable | None = None, **solve_kws
    ) -> np.ndarray:
        """(len(sensor_range),) error of the unregularised reconstruction of ``x_test``
        (n_samples, n_features) from the first n ranked candidates, for each n of
        ``sensor_range`` (default 1, ..., n_sensors); ``score(x, x_hat)`` (default: RMS)."""
        self._check_fitted()
        x = self._check_matrix(x_test, self.n_features_in_)
        if sensor_range is None:
            sensor_range = np.arange(1, self.n_sensors + 1)
        sensor_range = np.atleast_1d(np.asarray(sensor_range))
        ranked = len(self.ranked_candidates_)
        if sensor_range.size == 0 or sensor_range.min() < 1 or sensor_range.max() > ranked:
            raise ValueError(f"sensor_range must lie in [1, {ranked}] (the ranked candidates)")
        if score is None:

            def score(a, b):
                return np.sqrt(np.mean((a - b) ** 2))

        error = np.zeros(sensor_range.size)
        for i, k in enumerate(sensor_range):
            sensors = self.ranked_sensors_[: int(k) * self.channels]
            pred = self._lstsq_predict(x.T[sensors], sensors, **solve_kws).T
            error[i] = score(pred, x)
        return error

    # -- input checks --------------------------------------------------------------------------

    @staticmethod
    def _check_matrix(X, n_features: int | None = None) -> np.ndarray:
        x = np.asarray(X, dtype=np.float64)
        if x.ndim != 2 or 0 in x.shape:
            hint = " (softsense readings (frames, N, C): reshape(frames, -1), channels=C)"
            raise ValueError(
                f"X must be a non-empty (n_samples, n_features) matrix, got shape "
                f"{x.shape}{hint if x.ndim == 3 else ''}"
            )
        if n_features is not None and x.shape[1] != n_features:
            raise ValueError(f"x has {x.shape[1]} features (columns), but should have {n_features}")
        if not np.isfinite(x).all():
            raise ValueError("X must be finite (no NaN or inf)")
        return x

    @staticmethod
    def _check_sensor_values(x, k: int) -> np.ndarray:
        v = np.asarray(x, dtype=np.float64)
        if v.ndim not in (1, 2) or v.shape[-1] != k:
            raise ValueError(
                f"x must hold the {k} selected sensors' values, (n_samples, {k}) or ({k},), "
                f"got shape {v.shape}"
            )
        return v
