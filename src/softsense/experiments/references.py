"""Reference predictors: how much does a run's network add over looking the answer up?

Every finished run scores five predictors that are not networks on the run's own data -- the
same train/validation/test splits, the same normalised inputs and targets, and the same error
as the run's headline (`LearningTask.error`): the mean squared error of the normalised targets
(proprioception, grasp-stiffness) or the classification error rate (grasp-shape).

======================  ======================================================================
``mean``                no sensors: each target's training-split mean (``DummyRegressor``;
                        proprioception: every particle's coordinate and velocity on its own),
                        or the training split's most frequent class (``DummyClassifier``; ties
                        go to the smallest label)
``nn1_tau``             1-nearest neighbour (``KNeighborsRegressor`` / ``KNeighborsClassifier``,
                        ``n_neighbors=1``, brute force, Euclidean) over the training split,
                        reading the run's tau chosen sensors (the placement's indices)
``nn1_all``             the same over all N candidates (it does not depend on the placement:
                        equal for every method of one data set, seed and split)
``ridge_tau``           a linear reader on the tau chosen sensors: ``Ridge`` (regression) or
                        ``RidgeClassifier`` (classes, one-vs-all on +-1 codes), with an
                        intercept; alpha is the `ALPHAS` value of the lowest validation error
                        (ties: the largest alpha), refitted nowhere else
``ridge_all``           the same linear reader on all N candidates (placement-independent, as
                        ``nn1_all``): what a linear read-out of every sensor gets, the floor
                        a tau-sensor network is measured against besides ``full``
======================  ======================================================================

Features: a sample's normalised readings of the sensors it reads, flattened -- a frame's
(tau, 2 d) strains and strain rates (proprioception), or a grasp's (tau, T, 2 d) readings of
every kept frame (the tactile tasks; the network's input, after ``frame_stride`` and the
per-sensor scaling). Targets: the normalised (N_t, 2 d) body state flattened (proprioception),
the class (grasp-shape) or the standardised log10 E (grasp-stiffness). Every predictor is
fitted on the training split only; the validation split chooses ridge's alpha and nothing
else; the test split is only scored. With read noise (``RunConfig.noise``) the validation and
test inputs carry the run's drawn noise, as the network's do, and the training inputs none.

Each reference's entry in ``metrics.json["references"]`` is ``{"test_error", "val_error",
"sensors"}`` (sensors read: 0, tau or N), ``"alpha"`` for ridge and, for proprioception, the
test split's `state_breakdown` (the same keys the network's run has, without ``test_``).

`state_breakdown` splits a proprioception error: position RMSE in mm and velocity RMSE in mm/s
(from the normalised error times each channel's training std), the normalised MSE of the
position and of the velocity channels, and the position RMSE in a body frame, after the best
rigid rotation about the centre of mass of each frame's predicted positions onto the true ones
(`rotated_onto`, Kabsch: rotation only, never a reflection) -- strain cannot see a rigid
rotation of a floating robot, so a reader cannot be asked to. RMSEs are taken over every
frame, particle and coordinate, like ``test_position_rmse_mm`` always was.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ALPHAS",
    "REFERENCES",
    "FittedReference",
    "ReferenceProblem",
    "evaluate",
    "fit_mean",
    "fit_nn1",
    "fit_ridge",
    "rotated_onto",
    "state_breakdown",
]

#: Ridge's regularisation strengths, the validation split picks one. Up to 1e5: on held-out
#: restarts (elephant2d, heldout) the validation split chose the largest of 1e-3..1e3 for
#: tau sensors and 1e3-1e4 for all 400.
ALPHAS = tuple(float(a) for a in np.logspace(-3, 5, 9))
#: The reference predictors of every run, in table order.
REFERENCES = ("mean", "nn1_tau", "nn1_all", "ridge_tau", "ridge_all")


@dataclass
class ReferenceProblem:
    """A task's split data as the reference predictors see it.

    Attributes:
        features: split name -> (samples, N, k) float32 normalised readings of each candidate
            (k = 2 d for a frame, T * 2 d for a grasp).
        targets: split name -> (samples, m) float targets (regression; m may be absent: (S,))
            or (samples,) int classes (``classify``).
        classify: the error is the classification error rate, else the mean squared error.
    """

    features: dict[str, np.ndarray]
    targets: dict[str, np.ndarray]
    classify: bool = False

    @property
    def num_candidates(self) -> int:
        return self.features["train"].shape[1]

    def error(self, predicted: np.ndarray, truth: np.ndarray) -> float:
        """Error rate of predicted classes, or MSE over every target of every sample."""
        predicted, truth = np.asarray(predicted), np.asarray(truth)
        if self.classify:
            return float(np.mean(predicted != truth))
        diff = predicted.astype(np.float64) - truth.astype(np.float64)
        return float(np.mean(diff**2))


@dataclass
class FittedReference:
    """A reference fitted on a training split: reads ``indices`` (None: every candidate; an
    empty array: none) through the scikit-learn ``estimator``; ``alpha``: ridge's chosen one."""

    indices: np.ndarray | None
    estimator: object
    alpha: float | None = None

    @property
    def sensors(self) -> int | None:
        """How many sensors it reads (None: every candidate)."""
        return None if self.indices is None else len(self.indices)

    def inputs(self, features: np.ndarray) -> np.ndarray:
        """(samples, N, k) -> (samples, sensors * k): the read sensors' features, flattened (a
        predictor without sensors gets one constant column)."""
        if self.indices is not None and len(self.indices) == 0:
            return np.zeros((len(features), 1), np.float32)
        chosen = features if self.indices is None else features[:, self.indices]
        return chosen.reshape(len(features), -1)

    def predict(self, features: np.ndarray) -> np.ndarray:
        """Predictions for (samples, N, k) features: targets or classes."""
        return self.estimator.predict(self.inputs(features))

    def error(self, problem: ReferenceProblem, split: str) -> float:
        """The problem's error of this predictor on ``split``."""
        return problem.error(self.predict(problem.features[split]), problem.targets[split])


def _indices(indices) -> np.ndarray | None:
    return None if indices is None else np.asarray(indices, np.int64).reshape(-1)


def fit_mean(problem: ReferenceProblem) -> FittedReference:
    """No sensors: each target's training mean, or the most frequent training class."""
    from sklearn.dummy import DummyClassifier, DummyRegressor

    ref = FittedReference(np.zeros(0, np.int64), None)
    train = problem.features["train"]
    estimator = DummyClassifier(strategy="most_frequent") if problem.classify else DummyRegressor()
    ref.estimator = estimator.fit(ref.inputs(train), problem.targets["train"])
    return ref


def fit_nn1(problem: ReferenceProblem, indices=None) -> FittedReference:
    """1-nearest neighbour (Euclidean) over the training split, on the features of
    ``indices`` (None: all candidates)."""
    from sklearn.neighbors import KNeighborsClassifier, KNeighborsRegressor

    cls = KNeighborsClassifier if problem.classify else KNeighborsRegressor
    ref = FittedReference(_indices(indices), cls(n_neighbors=1, algorithm="brute"))
    ref.estimator.fit(ref.inputs(problem.features["train"]), problem.targets["train"])
    return ref


def fit_ridge(
    problem: ReferenceProblem, indices=None, alphas: tuple[float, ...] = ALPHAS
) -> FittedReference:
    """A linear reader (``Ridge`` / ``RidgeClassifier``) on the features of ``indices``, fitted
    on the training split for each alpha; the one of the lowest validation error is returned
    (ties: the largest alpha). The test split is never read."""
    from sklearn.linear_model import Ridge, RidgeClassifier

    if not alphas:
        raise ValueError("fit_ridge needs at least one alpha")
    cls = RidgeClassifier if problem.classify else Ridge
    chosen = _indices(indices)
    reader = FittedReference(chosen, None)
    x_train = reader.inputs(problem.features["train"]).astype(np.float64)
    x_val = reader.inputs(problem.features["val"]).astype(np.float64)
    best: tuple[float, FittedReference] | None = None
    for alpha in sorted(alphas, reverse=True):  # the first of equal errors: the largest alpha
        estimator = cls(alpha=alpha).fit(x_train, problem.targets["train"])
        val = problem.error(estimator.predict(x_val), problem.targets["val"])
        if best is None or val < best[0]:
            best = (val, FittedReference(chosen, estimator, float(alpha)))
    return best[1]


def evaluate(
    problem: ReferenceProblem,
    indices,
    breakdown: Callable[[np.ndarray], dict] | None = None,
) -> dict[str, dict]:
    """Every reference of `REFERENCES` fitted on ``problem``'s training split, with
    ``indices`` the run's tau chosen sensors: name -> ``{"test_error", "val_error",
    "sensors"}`` (+ ``"alpha"`` for ridge) + ``breakdown(test predictions)`` when given."""
    tau = _indices(indices)
    fitted = {
        "mean": fit_mean(problem),
        "nn1_tau": fit_nn1(problem, tau),
        "nn1_all": fit_nn1(problem, None),
        "ridge_tau": fit_ridge(problem, tau),
        "ridge_all": fit_ridge(problem, None),
    }
    out: dict[str, dict] = {}
    for name, ref in fitted.items():
        test = ref.predict(problem.features["test"])
        entry = {
            "test_error": problem.error(test, problem.targets["test"]),
            "val_error": ref.error(problem, "val"),
            "sensors": problem.num_candidates if ref.sensors is None else ref.sensors,
        }
        if ref.alpha is not None:
            entry["alpha"] = ref.alpha
        if breakdown is not None:
            entry.update(breakdown(test))
        out[name] = entry
    return out


# ----------------------------------------------------------------------------- proprioception


def rotated_onto(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``predicted`` (F, n, d) positions rotated, frame by frame, by the proper rotation about
    the origin (the centre of mass: both are relative to it) that brings them closest to
    ``truth`` (F, n, d) in the least-squares sense (Kabsch; d = 2 or 3; the determinant is
    forced to +1, so a mirror image is never undone)."""
    p = np.asarray(predicted, np.float64)
    t = np.asarray(truth, np.float64)
    h = np.einsum("fni,fnj->fij", p, t)  # (F, d, d) cross-covariance
    u, _, vt = np.linalg.svd(h)
    sign = np.sign(np.linalg.det(np.einsum("fij,fjk->fik", u, vt)))
    sign[sign == 0] = 1.0
    fix = np.ones(u.shape[:-1])
    fix[:, -1] = sign
    rotation = np.einsum("fij,fj,fjk->fik", u, fix, vt)  # p @ rotation ~ t
    return np.einsum("fni,fij->fnj", p, rotation)


def state_breakdown(
    predicted: np.ndarray, truth: np.ndarray, mean: np.ndarray, std: np.ndarray, dim: int
) -> dict[str, float]:
    """A proprioception error split by channel, for normalised (F, N, 2 d) body states.

    Args:
        predicted, truth: normalised ``[x - com, v - com_v]`` of N particles in F frames.
        mean, std: (2 d,) the target normaliser's channel statistics (m, then m/s).
        dim: d.

    Returns:
        ``position_rmse_mm`` (mm) and ``velocity_rmse_mm_s`` (mm/s): RMS over frames,
        particles and coordinates; ``position_error`` / ``velocity_error``: the normalised
        MSE of those channels alone (their mean is the task's error); ``body_position_rmse_mm``
        (mm): the position RMSE after `rotated_onto`.
    """
    d = dim
    pred = np.asarray(predicted, np.float64)
    true = np.asarray(truth, np.float64)
    mean, std = np.asarray(mean, np.float64), np.asarray(std, np.float64)
    diff = pred - true
    pos_m = diff[..., :d] * std[:d]
    vel_m = diff[..., d:] * std[d:]
    pred_x = pred[..., :d] * std[:d] + mean[:d]
    true_x = true[..., :d] * std[:d] + mean[:d]
    body = rotated_onto(pred_x, true_x) - true_x
    return {
        "position_rmse_mm": float(np.sqrt(np.mean(pos_m**2)) * 1000.0),
        "velocity_rmse_mm_s": float(np.sqrt(np.mean(vel_m**2)) * 1000.0),
        "position_error": float(np.mean(diff[..., :d] ** 2)),
        "velocity_error": float(np.mean(diff[..., d:] ** 2)),
        "body_position_rmse_mm": float(np.sqrt(np.mean(body**2)) * 1000.0),
    }
