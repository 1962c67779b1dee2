"""Sensor placement strategies; every one produces a `Placement`.

`Placement` (JSON, the human baseline's format); the learned strategy, the paper's
Algorithm 1 (`CoLearner` / `co_learn`: sparsify, round to exactly tau (`round_to_budget`, or
`greedy_round`), fine-tune; shown on a
planted problem in the tests to recover the informative sensors and beat random). The baselines of issue 5 (`baselines`: random, full, QR via PySensors,
variance, farthest point, manual JSON) share one interface: ``make_strategy(name).fit(
PlacementData(...), budget, seed) -> Placement``.
"""

from .baselines import (
    STRATEGIES,
    FarthestPointPlacement,
    FullPlacement,
    ManualPlacement,
    PlacementData,
    PlacementStrategy,
    QRPlacement,
    RandomPlacement,
    VariancePlacement,
    make_strategy,
)
from .learned import (
    CoLearner,
    CoLearningConfig,
    CoLearningResult,
    co_learn,
    greedy_round,
    round_to_budget,
)
from .placement import Placement

__all__ = [
    "STRATEGIES",
    "CoLearner",
    "CoLearningConfig",
    "CoLearningResult",
    "FarthestPointPlacement",
    "FullPlacement",
    "ManualPlacement",
    "Placement",
    "PlacementData",
    "PlacementStrategy",
    "QRPlacement",
    "RandomPlacement",
    "VariancePlacement",
    "co_learn",
    "greedy_round",
    "make_strategy",
    "round_to_budget",
]
