"""The one registry of placement methods: Algorithm 1 (``learned``) and every fixed strategy.

A *method* is how a training run gets its tau sensors, behind one interface
(`PlacementMethod`), so a run's training has one path whatever the method:

- `LearnedPlacement` -- Algorithm 1: the sensors are placed *while* the task network trains
  (warm-up, sparsify, round to exactly tau, fine-tune; `CoLearner`);
- `FixedPlacement` -- a strategy of `baselines` (random, QR, variance, farthest point, manual,
  full) is fitted on the training split first; its placement then trains the same network for
  as many epochs as Algorithm 1 may train in all (`CoLearningConfig.max_epochs`), so no
  baseline's network trains less than the learned one's.

The method names (`METHODS`), the order tables list them in (`method_sort_key`) and the
special names (`LEARNED`, `FULL`, `RANDOM`) live here and nowhere else; `make_method` builds a
method by name. Importing this module needs neither torch nor the strategies' libraries.
A new placement method: a strategy class in `baselines` (see ``docs/architecture.md``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    import torch

    from .baselines import PlacementData, PlacementStrategy
    from .learned import CoLearner, CoLearningConfig
    from .placement import Placement

__all__ = [
    "FULL",
    "LEARNED",
    "MANUAL",
    "METHODS",
    "METHOD_ORDER",
    "RANDOM",
    "FixedPlacement",
    "LearnedPlacement",
    "PlacementMethod",
    "make_method",
    "method_sort_key",
]

#: Algorithm 1 of the paper: the placement is learnt with the task.
LEARNED = "learned"
#: Every candidate: its tau is N, the per-problem floor of the error.
FULL = "full"
#: Uniformly drawn sensors: the floor every other placement must beat.
RANDOM = "random"
#: A placement file written by a person (``softsense pick``).
MANUAL = "manual"
#: Every placement method an experiment can compare, in the order help texts list them
#: (the fixed ones are the strategies of `baselines.STRATEGIES`).
METHODS = (LEARNED, RANDOM, "qr", "variance", "farthest_point", MANUAL, FULL)
#: Preferred column order of the tables; unknown methods follow alphabetically, then ``full``.
METHOD_ORDER = (LEARNED, RANDOM, "qr", "variance", "farthest_point", MANUAL)


def method_sort_key(method: str) -> tuple[int, str]:
    """Sort key that puts methods in `METHOD_ORDER`, then others alphabetically, ``full`` last."""
    if method in METHOD_ORDER:
        return (METHOD_ORDER.index(method), "")
    if method == FULL:
        return (len(METHOD_ORDER) + 2, "")
    return (len(METHOD_ORDER) + 1, method)


class PlacementMethod(Protocol):
    """How a run gets its sensors. ``preparing``: what the run is doing while the method is
    set up (a progress text)."""

    name: str
    preparing: str

    def budget(self, requested: int, n: int) -> int:
        """The number of sensors a run of ``requested`` sensors on ``n`` candidates uses."""
        ...

    def learner(
        self,
        model: torch.nn.Module,
        task_loss: Callable,
        config: CoLearningConfig,
        data: PlacementData,
        seed: int,
        score: Callable[[torch.Tensor], float] | None = None,
    ) -> CoLearner:
        """The `CoLearner` that trains ``model`` with this method's placement. ``config``
        holds Algorithm 1's settings (its ``budget`` from `budget`); ``data`` is the training
        split, the only data a fixed strategy may look at; ``score(mask)`` is greedy
        rounding's score on training data."""
        ...

    def placement(self, learner: CoLearner, robot: str, seed: int) -> Placement:
        """The placement the run keeps, once ``learner`` has fixed it."""
        ...

    def results(self, learner: CoLearner) -> tuple[dict, dict[str, np.ndarray]]:
        """What the method adds to a finished run: metrics and named arrays."""
        ...


class LearnedPlacement:
    """Algorithm 1 as a placement method: `CoLearner` places the sensors while it trains.

    Its placement keeps Algorithm 1's settings; a finished run adds ``converged``,
    ``phase1_epochs`` and ``padded`` to its metrics and the selection probabilities after
    every epoch (``theta``, (epochs, N) float32)."""

    name = LEARNED
    preparing = "building"

    def budget(self, requested: int, n: int) -> int:
        return requested

    def learner(self, model, task_loss, config, data, seed, score=None) -> CoLearner:
        from .learned import CoLearner

        return CoLearner(model, task_loss, config, score=score)

    def placement(self, learner: CoLearner, robot: str, seed: int) -> Placement:
        return learner.placement(robot, self.name)

    def results(self, learner: CoLearner) -> tuple[dict, dict[str, np.ndarray]]:
        metrics = {
            "converged": bool(learner.converged),
            "phase1_epochs": int(learner.phase1_epochs),
            "padded": int(learner.padded),
        }
        return metrics, {"theta": np.stack(learner.thetas).astype(np.float32)}


class FixedPlacement:
    """A fitted strategy's placement, trained from Algorithm 1's phase 2 for
    `CoLearningConfig.max_epochs` epochs (no warm-up, no sparsifying).

    Args:
        strategy: a strategy of `baselines` (``fit(data, budget, seed) -> Placement``).
        all_candidates: the strategy places a sensor on every candidate (``full``): a run's
            budget is then N whatever was requested.
    """

    preparing = "placing sensors"

    def __init__(self, strategy: PlacementStrategy, all_candidates: bool = False) -> None:
        self.strategy = strategy
        self.name = strategy.name
        self.all_candidates = all_candidates

    def budget(self, requested: int, n: int) -> int:
        return n if self.all_candidates else requested

    def learner(self, model, task_loss, config, data, seed, score=None) -> CoLearner:
        import torch

        from .learned import CoLearner

        placement = self.strategy.fit(data, config.budget, seed)
        mask = torch.from_numpy(placement.mask(data.num_candidates))
        config = replace(config, warmup_epochs=0, finetune_epochs=config.max_epochs)
        return CoLearner(model, task_loss, config, fixed_mask=mask)

    def placement(self, learner: CoLearner, robot: str, seed: int) -> Placement:
        placement = learner.placement(robot, self.name)
        placement.settings = {"training": "fixed placement", "seed": seed}
        return placement

    def results(self, learner: CoLearner) -> tuple[dict, dict[str, np.ndarray]]:
        return {}, {}


def make_method(name: str, manual: str | None = None) -> PlacementMethod:
    """The placement method called ``name`` (one of `METHODS`); ``manual``: the placement JSON
    file of ``manual``."""
    from .baselines import ManualPlacement, make_strategy

    if name == LEARNED:
        return LearnedPlacement()
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choose from {', '.join(METHODS)}")
    if name == MANUAL:
        if not manual:
            raise ValueError("method 'manual' needs a placement JSON file (manual=...)")
        return FixedPlacement(ManualPlacement(manual))
    return FixedPlacement(make_strategy(name), all_candidates=name == FULL)
