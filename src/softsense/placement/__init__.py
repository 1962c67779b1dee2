"""Sensor placement: every method produces a `Placement`, and one registry names them all.

`Placement` (JSON, the human baseline's format); the learned strategy, the paper's
Algorithm 1 (`CoLearner` / `co_learn`: sparsify, round to exactly tau (`round_to_budget`, or
`greedy_round`), fine-tune; shown on a planted problem in the tests to recover the informative
sensors and beat random). The baselines of issue 5 (`baselines`: random, full, QR via
PySensors, variance, farthest point, manual JSON) and the supervised ``ridge_greedy``
(`supervised`: greedy forward selection scored by a ridge reader of the training targets)
share one interface: ``make_strategy(name).fit(PlacementData(...), budget, seed) ->
Placement``, and so does Algorithm 1 on in-memory arrays (``make_strategy("learned")``,
`learned_strategy.LearnedStrategy`: the proprioception network, no store, no run folder).
`methods` is the registry of method names (`METHODS`, `method_sort_key`) and wraps Algorithm 1 and the fixed strategies behind one
interface for training runs (`make_method`).

Names are loaded on first use (PEP 562), so the registry and the baselines can be imported
without torch.
"""

from __future__ import annotations

from ..lazy import lazy_exports

#: Public name -> the submodule that defines it.
_EXPORTS = {
    "LAZY_STRATEGIES": "baselines",
    "LearnedStrategy": "learned_strategy",
    "STRATEGIES": "baselines",
    "FarthestPointPlacement": "baselines",
    "FullPlacement": "baselines",
    "ManualPlacement": "baselines",
    "PlacementData": "baselines",
    "PlacementStrategy": "baselines",
    "QRPlacement": "baselines",
    "RandomPlacement": "baselines",
    "RidgeGreedyPlacement": "supervised",
    "VariancePlacement": "baselines",
    "make_strategy": "baselines",
    "CoLearner": "learned",
    "CoLearningConfig": "learned",
    "CoLearningResult": "learned",
    "co_learn": "learned",
    "greedy_round": "learned",
    "round_to_budget": "learned",
    "share_generator": "learned",
    "FULL": "methods",
    "LEARNED": "methods",
    "METHODS": "methods",
    "FixedPlacement": "methods",
    "LearnedPlacement": "methods",
    "PlacementMethod": "methods",
    "make_method": "methods",
    "method_sort_key": "methods",
    "Placement": "placement",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
