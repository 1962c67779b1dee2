"""The baseline placement strategies of issue 5: random, full, QR, variance, farthest point, manual
(and the supervised ``ridge_greedy`` of `supervised`, registered here).

One interface for all of them, in the style of PySensors / scikit-learn: a strategy is an object
with settings given to its constructor and a ``fit(data, budget, seed) -> Placement``; what it
learnt is kept in attributes ending with ``_`` (``placement_`` always, plus e.g. ``ranking_`` or
``scores_``). A strategy only ever sees a `PlacementData`, i.e. the *training split*, so no
baseline can peek at validation or test frames.

Every strategy returns exactly ``budget`` sorted, unique candidate indices and raises
``ValueError`` for a budget outside ``[1, N]``::

    strategy = make_strategy("qr")  # or QRPlacement(channels="strain")
    placement = strategy.fit(PlacementData(readings, rest_positions, "arm2d"), budget=8)
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from .placement import Placement
from .supervised import RidgeGreedyPlacement

__all__ = [
    "STRATEGIES",
    "FarthestPointPlacement",
    "FullPlacement",
    "ManualPlacement",
    "PlacementData",
    "PlacementStrategy",
    "QRPlacement",
    "RandomPlacement",
    "RidgeGreedyPlacement",
    "VariancePlacement",
    "make_strategy",
]


@dataclass
class PlacementData:
    """What a non-learned strategy may look at: the training split only.

    Attributes:
        readings: (frames, N, C) float32 normalised sensor readings of the N candidates over the
            training frames; C = 2d channels, the strain diagonal (d) then the strain-rate
            diagonal (d). Frames of all training trajectories may be stacked in any order.
        rest_positions: (N, d) rest positions of the candidates, metres.
        robot: the robot's name (copied into the `Placement`).
        targets: (frames, m) float64 task targets of the training frames (row i belongs to
            ``readings[i]``), in the task's normalised units, or None. Only the supervised
            strategies (`supervised`, ``ridge_greedy``) read them; the others ignore them.
            Any (frames, ...) array is flattened to (frames, m).
    """

    readings: np.ndarray
    rest_positions: np.ndarray
    robot: str = ""
    targets: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.readings = np.asarray(self.readings, dtype=np.float32)
        self.rest_positions = np.asarray(self.rest_positions, dtype=np.float64)
        if self.rest_positions.ndim != 2 or self.rest_positions.shape[0] == 0:
            raise ValueError(
                f"rest_positions must be (N, d) with N >= 1, got {self.rest_positions.shape}"
            )
        n, d = self.rest_positions.shape
        if self.readings.ndim != 3 or self.readings.shape[1:] != (n, 2 * d):
            raise ValueError(
                f"readings must be (frames, N={n}, C={2 * d}) for {n} candidates in {d}D, "
                f"got {self.readings.shape}"
            )
        if self.targets is not None:
            t = np.asarray(self.targets, dtype=np.float64)
            frames = self.readings.shape[0]
            if t.ndim == 0 or t.shape[0] != frames:
                raise ValueError(
                    f"targets must have one row per frame of the readings ({frames}), "
                    f"got shape {t.shape}"
                )
            t = t.reshape(frames, -1)
            if t.shape[1] == 0 or not np.isfinite(t).all():
                raise ValueError(
                    f"targets must be finite with m >= 1 values per frame, got {t.shape}"
                )
            self.targets = t

    @property
    def num_candidates(self) -> int:
        """N, the number of candidate sensors."""
        return self.rest_positions.shape[0]

    @property
    def dim(self) -> int:
        """d, the spatial dimension (2 or 3)."""
        return self.rest_positions.shape[1]

    @property
    def num_frames(self) -> int:
        return self.readings.shape[0]


@runtime_checkable
class PlacementStrategy(Protocol):
    """A swappable placement strategy: ``fit`` returns a `Placement` of exactly ``budget``
    candidates (and keeps it as ``placement_``)."""

    name: str

    def fit(self, data: PlacementData, budget: int, seed: int = 0) -> Placement: ...


def _check_budget(budget: int, n: int) -> int:
    try:
        b = operator.index(budget)  # ints and numpy ints; rejects 2.5 and "3"
    except TypeError:
        raise ValueError(f"budget must be an integer, got {budget!r}") from None
    if isinstance(budget, bool) or not 1 <= b <= n:
        raise ValueError(f"budget must be in [1, N={n}] (the number of candidates), got {budget}")
    return b


def _placement(
    data: PlacementData, indices: np.ndarray | list[int], name: str, settings: dict
) -> Placement:
    idx = sorted(int(i) for i in indices)
    return Placement(
        indices=idx,
        budget=len(idx),
        strategy=name,
        robot=data.robot,
        rest_positions=data.rest_positions[idx].tolist(),
        settings=settings,
    )


class RandomPlacement:
    """``budget`` candidates drawn uniformly without replacement with
    ``numpy.random.default_rng(seed)``.

    Chosen a priori: the readings are never looked at, so this is the "no information" floor that
    every other strategy must beat (DESIGN.md, "Testing the science")."""

    name = "random"

    def fit(self, data: PlacementData, budget: int, seed: int = 0) -> Placement:
        n = data.num_candidates
        budget = _check_budget(budget, n)
        rng = np.random.default_rng(seed)
        chosen = rng.choice(n, size=budget, replace=False)
        self.placement_ = _placement(data, chosen, self.name, {"seed": int(seed)})
        return self.placement_


class FullPlacement:
    """Every candidate: the upper bound a sparse placement is compared with.

    ``budget`` must equal N; ``budget=None`` means N (so callers need not know N)."""

    name = "full"

    def fit(self, data: PlacementData, budget: int | None = None, seed: int = 0) -> Placement:
        n = data.num_candidates
        if budget is None:
            budget = n
        budget = _check_budget(budget, n)
        if budget != n:
            raise ValueError(
                f"the full placement uses all N={n} candidates; got budget={budget} "
                "(pass budget=None or N)"
            )
        self.placement_ = _placement(data, np.arange(n), self.name, {})
        return self.placement_


class VariancePlacement:
    """The ``budget`` candidates whose channels vary most over the training frames.

    Score of a candidate: the sum over its C channels of the variance over frames (in normalised
    units). Ties go to the lower index, so the result is deterministic; ``seed`` is unused.

    Fitted: ``scores_`` (N,) float64 scores, ``ranking_`` (N,) candidates best first.
    """

    name = "variance"

    def fit(self, data: PlacementData, budget: int, seed: int = 0) -> Placement:
        n = data.num_candidates
        budget = _check_budget(budget, n)
        if data.num_frames < 1:
            raise ValueError("the variance strategy needs at least one training frame")
        # float64: summing many float32 squares loses digits that decide near-ties.
        self.scores_ = data.readings.astype(np.float64).var(axis=0).sum(axis=-1)
        # lexsort sorts by its last key first: highest score, then lowest index.
        self.ranking_ = np.lexsort((np.arange(n), -self.scores_))
        self.placement_ = _placement(data, self.ranking_[:budget], self.name, {})
        return self.placement_


class QRPlacement:
    """QR column pivoting (Manohar et al. 2018) on the training readings, via PySensors.

    The feature matrix (`feature_matrix`) is frames x (N * k): the k channels used of every
    candidate, columns ordered candidate-major (column ``i * k + j`` is channel j of candidate
    i), each column centred over the frames. Centring makes the pivoting rank *variation*: a
    candidate with a large constant offset (e.g. pre-strain at rest) carries no information about
    the motion but would otherwise win the first pivot by its norm.

    Channels: by default only the d strain channels (``channels="strain"``). QR pivoting picks
    the columns from which the snapshot of the data is best reconstructed, and the strain of a
    frame *is* the deformation state; the strain rate of the same frame is its time derivative,
    a finite difference that amplifies noise, and in normalised units its noisy columns would
    compete on equal terms for the largest-residual pivots. ``channels="all"`` uses all 2d.

    A candidate is the physical unit (one sensor reads all its channels), so candidates are
    taken in the order in which their first channel appears in the QR ranking, skipping the
    ones already chosen, until ``budget`` distinct candidates are chosen. Beyond the numerical
    rank of the data the pivot order is arbitrary (every residual is ~0), though deterministic.

    If there are more than ``max_frames`` training frames, ``max_frames`` evenly spaced ones are
    used (deterministic; the cost of the QR grows linearly with the frames). ``seed`` is unused.

    Fitted: ``pivots_`` (N * k,) column ranking; ``ranking_`` (N,) candidates best first;
    ``frames_used_`` the number of frames in the feature matrix.
    """

    name = "qr"

    def __init__(self, channels: str = "strain", max_frames: int = 5000) -> None:
        if channels not in ("strain", "all"):
            raise ValueError(f"channels must be 'strain' or 'all', got {channels!r}")
        if max_frames < 1:
            raise ValueError(f"max_frames must be >= 1, got {max_frames}")
        self.channels = channels
        self.max_frames = max_frames

    def feature_matrix(self, data: PlacementData) -> np.ndarray:
        """(frames', N * k) float64 centred feature matrix that the QR pivots on (k = d for
        ``channels="strain"``, 2d for ``"all"``; frames' = min(frames, max_frames))."""
        r = data.readings
        if r.shape[0] < 1:
            raise ValueError("the QR strategy needs at least one training frame")
        if r.shape[0] > self.max_frames:
            keep = np.linspace(0, r.shape[0] - 1, self.max_frames).round().astype(int)
            r = r[keep]
        if self.channels == "strain":
            r = r[:, :, : data.dim]  # strain diagonal first, then the strain rate
        x = r.reshape(r.shape[0], -1).astype(np.float64)
        return x - x.mean(axis=0, keepdims=True)

    def fit(self, data: PlacementData, budget: int, seed: int = 0) -> Placement:
        n = data.num_candidates
        budget = _check_budget(budget, n)
        x = self.feature_matrix(data)
        # Imported here: PySensors pulls in scikit-learn, which is slow to import and is needed
        # by this strategy only.
        from pysensors.optimizers import QR

        # The QR optimizer of PySensors rather than SSPOR(basis=Identity()): SSPOR.fit also
        # forms an n_frames x n_frames projection for singular values that are not used here,
        # and randomly shuffles the ranking beyond n_frames. The optimizer takes the basis as
        # (n_features, n_modes), i.e. the transpose of the frames x features data.
        self.pivots_ = np.asarray(QR().fit(x.T).get_sensors())
        k = x.shape[1] // n
        candidate_of_pivot = self.pivots_ // k
        # np.unique's first-occurrence indices, re-sorted, keep the order of the ranking.
        _, first = np.unique(candidate_of_pivot, return_index=True)
        self.ranking_ = candidate_of_pivot[np.sort(first)]
        self.frames_used_ = x.shape[0]
        settings = {
            "channels": self.channels,
            "max_frames": self.max_frames,
            "frames_used": int(self.frames_used_),
        }
        self.placement_ = _placement(data, self.ranking_[:budget], self.name, settings)
        return self.placement_


class FarthestPointPlacement:
    """Greedy farthest-point sampling of the rest positions: spread the sensors over the body.

    Starts from the candidate closest to the centroid of all candidates (a deterministic, central
    start; starting at a random one would make the baseline depend on a seed), then repeatedly
    adds the candidate whose minimal distance to the chosen ones is largest. Ties go to the lower
    index; ``seed`` is unused; the readings are never looked at.

    Fitted: ``order_`` (budget,) candidates in the order they were added.
    """

    name = "farthest_point"

    def fit(self, data: PlacementData, budget: int, seed: int = 0) -> Placement:
        n = data.num_candidates
        budget = _check_budget(budget, n)
        p = data.rest_positions
        first = int(np.argmin(np.linalg.norm(p - p.mean(axis=0), axis=1)))
        order = [first]
        min_dist = np.linalg.norm(p - p[first], axis=1)
        min_dist[first] = -np.inf  # never re-pick, even if another candidate shares its position
        for _ in range(budget - 1):
            nxt = int(np.argmax(min_dist))  # argmax returns the first maximum: lowest index
            order.append(nxt)
            min_dist = np.minimum(min_dist, np.linalg.norm(p - p[nxt], axis=1))
            min_dist[order] = -np.inf
        self.order_ = np.asarray(order)
        self.placement_ = _placement(data, order, self.name, {"start": "closest_to_centroid"})
        return self.placement_


class ManualPlacement:
    """A placement written by a person (the paper's human baseline), loaded from JSON.

    ``fit`` checks the file against the data: its budget must equal the requested one, its
    indices must exist among the N candidates, its robot (if given) must be the data's robot,
    and its rest positions (if given) must match the candidates'. Errors name the file. The
    returned placement has strategy ``"manual"`` (a different strategy in the file is kept as
    ``settings["source_strategy"]``), the data's robot and rest positions filled in where the
    file left them out, and ``settings["path"]``. ``seed`` is unused.
    """

    name = "manual"

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def fit(self, data: PlacementData, budget: int, seed: int = 0) -> Placement:
        n = data.num_candidates
        budget = _check_budget(budget, n)
        loaded = Placement.load(self.path)  # its errors already name the file
        if loaded.budget != budget:
            raise ValueError(
                f"{self.path}: the placement has budget {loaded.budget}, but {budget} was requested"
            )
        try:
            loaded.validate(n)
        except ValueError as e:
            raise ValueError(f"{self.path}: {e}") from None
        if loaded.robot and data.robot and loaded.robot != data.robot:
            raise ValueError(
                f"{self.path}: the placement is for robot {loaded.robot!r}, "
                f"the data for {data.robot!r}"
            )
        expected = data.rest_positions[loaded.indices]
        if loaded.rest_positions is not None:
            given = np.asarray(loaded.rest_positions, dtype=np.float64)
            # 1 micrometre: survives a JSON round trip, catches a file made for another mesh.
            if given.shape != expected.shape or not np.allclose(given, expected, atol=1e-6):
                raise ValueError(
                    f"{self.path}: the rest positions in the file do not match those of "
                    f"candidates {loaded.indices}"
                )
        settings = dict(loaded.settings)
        settings["path"] = str(self.path)
        if loaded.strategy != self.name:
            settings["source_strategy"] = loaded.strategy
        self.placement_ = Placement(
            indices=loaded.indices,
            budget=loaded.budget,
            strategy=self.name,
            robot=loaded.robot or data.robot,
            rest_positions=expected.tolist()
            if loaded.rest_positions is None
            else loaded.rest_positions,
            settings=settings,
        )
        return self.placement_


STRATEGIES: dict[str, type] = {
    cls.name: cls
    for cls in (
        RandomPlacement,
        FullPlacement,
        QRPlacement,
        VariancePlacement,
        FarthestPointPlacement,
        RidgeGreedyPlacement,
        ManualPlacement,
    )
}


def _learned() -> type:
    # Imported when asked for: it imports torch, and `STRATEGIES` (the fixed strategies) and
    # this module stay torch-free.
    from .learned_strategy import LearnedStrategy

    return LearnedStrategy


#: Strategies whose module imports torch, loaded when asked for: name -> a function returning
#: the class. ``learned`` is Algorithm 1 on in-memory arrays (`learned_strategy`).
LAZY_STRATEGIES = {"learned": _learned}


def make_strategy(name: str, **kwargs) -> PlacementStrategy:
    """A strategy by name (a key of `STRATEGIES` or `LAZY_STRATEGIES`), with ``kwargs`` for its
    constructor (e.g. ``make_strategy("manual", path="mine.json")``,
    ``make_strategy("qr", channels="all")``, ``make_strategy("learned", epochs=50)``).
    """
    if name in LAZY_STRATEGIES:
        cls = LAZY_STRATEGIES[name]()
    else:
        try:
            cls = STRATEGIES[name]
        except KeyError:
            valid = ", ".join(sorted({*STRATEGIES, *LAZY_STRATEGIES}))
            raise ValueError(f"unknown placement strategy {name!r}; valid names: {valid}") from None
    return cls(**kwargs)
