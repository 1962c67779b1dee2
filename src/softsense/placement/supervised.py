"""Supervised placement baselines: strategies that look at the training targets too.

`RidgeGreedyPlacement` (``ridge_greedy``) is greedy forward selection scored by a linear
reader: the strongest algorithmic baseline we know of for proprioception. On held-out
restarts of elephant2d (tau = 5) its placements read by ridge beat those of every
unsupervised strategy and Algorithm 1's, so "learned is at least as good as the strongest
baseline" has to be measured against it (`experiments.targets.STRONG_BASELINES`).

Like every strategy of `baselines` it sees a `PlacementData` of the training split only, so
it can read neither validation nor test frames; unlike them it needs
``PlacementData.targets``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .baselines import PlacementData
    from .placement import Placement

__all__ = ["RidgeGreedyPlacement", "ridge_training_sse"]


def ridge_training_sse(
    gram: np.ndarray, cross: np.ndarray, y_sq: float, alpha: float
) -> np.ndarray:
    """Residual sum of squares of ridge fits, from cross products only.

    For centred features X (frames, p) and centred targets Y (frames, m), ridge's weights are
    ``B = A^-1 X^T Y`` with ``A = X^T X + alpha I``, and its training residual is
    ``||Y - X B||^2 = ||Y||^2 - tr(A^-1 H) - alpha tr(A^-2 H)`` with ``H = X^T Y Y^T X``
    (expand the square and use ``X^T X = A - alpha I``). Nothing of size m is needed here.

    Args:
        gram: (..., p, p) float64 ``X^T X`` of each fit.
        cross: (..., p, p) float64 ``H = (X^T Y)(X^T Y)^T`` of each fit.
        y_sq: ``||Y||^2``, the sum of squares of the centred targets.
        alpha: the ridge penalty (> 0).

    Returns:
        (...,) float64 residual sums of squares (target units squared).
    """
    p = gram.shape[-1]
    a = gram + alpha * np.eye(p)
    b = np.linalg.solve(a, cross)  # A^-1 H
    c = np.linalg.solve(a, b)  # A^-2 H
    return y_sq - np.trace(b, axis1=-2, axis2=-1) - alpha * np.trace(c, axis1=-2, axis2=-1)


class RidgeGreedyPlacement:
    """Greedy forward selection of the candidates a ridge reader reads the targets best from.

    From the empty set, each step adds the candidate whose addition gives the lowest mean
    squared *training* error of a ridge regression (with an intercept: features and targets
    centred over the frames) from the chosen candidates' flattened readings, (frames, k * C)
    in normalised units, to the targets (frames, m), also as given (normalised). Ties go to
    the lower index; the strategy is deterministic and ``seed`` is unused.

    Fast by construction: the Gram matrix ``X^T X`` of all N * C reading columns and the
    target cross products ``H = (X^T Y)(X^T Y)^T`` are formed once in float64; a candidate's
    score then needs only its (k C x k C) blocks of both (`ridge_training_sse`), solved for
    all candidates of a step at once. On elephant2d (N = 400, 1020 frames, m = 1600, C = 4)
    tau = 5 takes seconds.

    Args:
        alpha: ridge penalty (> 0), in the units of the normalised readings squared; 1.0 is
            small next to the ~frames-sized diagonal of the Gram of unit-variance readings.

    Fitted: ``order_`` (budget,) candidates in the order they were added; ``errors_``
    (budget,) the training MSE after each addition (target units squared, averaged over
    frames and the m targets); ``mean_error_`` the MSE of predicting the training mean
    (what the first sensor improves on).
    """

    name = "ridge_greedy"

    def __init__(self, alpha: float = 1.0) -> None:
        if not np.isfinite(alpha) or alpha <= 0:
            raise ValueError(f"alpha must be a finite number > 0, got {alpha}")
        self.alpha = float(alpha)

    def fit(self, data: PlacementData, budget: int, seed: int = 0) -> Placement:
        # Imported here: `baselines` registers this strategy, so it imports this module.
        from .baselines import _check_budget, _placement

        n = data.num_candidates
        budget = _check_budget(budget, n)
        if data.targets is None:
            raise ValueError(
                "ridge_greedy needs the training targets (PlacementData.targets): it scores "
                "candidates by a ridge fit of them"
            )
        frames, _, c = data.readings.shape
        x = data.readings.reshape(frames, n * c).astype(np.float64)
        x -= x.mean(axis=0)
        y = data.targets - data.targets.mean(axis=0)
        gram = x.T @ x  # (N C, N C)
        if y.shape[1] > frames:  # H = X^T (Y Y^T) X: cheaper when targets outnumber frames
            cross = x.T @ ((y @ y.T) @ x)
        else:
            xty = x.T @ y  # (N C, m)
            cross = xty @ xty.T
        y_sq = float((y * y).sum())
        size = frames * y.shape[1]
        columns = np.arange(n * c).reshape(n, c)  # the C columns of each candidate
        order: list[int] = []
        errors: list[float] = []
        for _ in range(budget):
            chosen = columns[order].ravel()
            # (N, (k + 1) C): the chosen columns, then each candidate's own
            idx = np.concatenate([np.broadcast_to(chosen, (n, chosen.size)), columns], axis=1)
            rows, cols = idx[:, :, None], idx[:, None, :]
            sse = ridge_training_sse(gram[rows, cols], cross[rows, cols], y_sq, self.alpha)
            sse[order] = np.inf  # never re-pick
            best = int(np.argmin(sse))  # argmin returns the first minimum: lowest index
            order.append(best)
            errors.append(float(sse[best]) / size)
        self.order_ = np.asarray(order)
        self.errors_ = np.asarray(errors)
        self.mean_error_ = y_sq / size
        self.placement_ = _placement(data, order, self.name, {"alpha": self.alpha})
        return self.placement_
