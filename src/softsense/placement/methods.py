"""The one registry of placement methods: Algorithm 1 (``learned``), its ablations and every
fixed strategy.

A *method* is how a training run gets its tau sensors, behind one interface
(`PlacementMethod`), so a run's training has one path whatever the method:

- `LearnedPlacement` -- Algorithm 1: the sensors are placed *while* the task network trains
  (warm-up, sparsify, round to exactly tau, fine-tune; `CoLearner`);
- `FixedPlacement` -- a strategy of `baselines` (random, QR, variance, farthest point,
  ridge_greedy, manual, full) is fitted on the training split first; its placement then trains the same network for
  as many epochs as Algorithm 1 may train in all (`CoLearningConfig.max_epochs`), so no
  baseline's network trains less than the learned one's.

The ablations of Algorithm 1 (issue 17), each a method of its own, trained on the same path
with the same epoch rules, each answering one question:

- ``learned_theta`` (`LearnedThetaPlacement`): Algorithm 1 with theta-order rounding whatever
  the run's ``rounding`` -- how much does greedy rounding add to the selection layer's order?
- ``greedy_only`` (`GreedyOnlyPlacement`, `RandomMaskLearner`): no selection layer learning;
  the network trains Algorithm 1's phase 0 + 1 budget on random masks, then greedy forward
  selection from the empty set and the same fine-tuning -- does the sparse sensor selection
  layer add anything over greedy selection with a network trained on random sensor subsets
  (phase 1 often rounds only 1-3 of tau; greedy adds the rest)?
- ``learned_retrain`` (`LearnedRetrainPlacement`, `RetrainLearner`): Algorithm 1's placement
  (the one ``learned`` of the same seed and settings fixes), then the run's fresh network
  trained on it with the fixed-placement rule -- is the gain the placement, or the network
  co-trained on ~N -> tau sampled sensors before its placement was fixed? Only the retraining
  epochs are scored, so it compares with the baselines network for network.

Every learned-like method adds ``phase1_rounded`` (sensors placed by phase 1's rounding) and
``padded`` (sensors added after it, by theta or greedily) to its metrics: how much of the
placement is the selection layer's.

The method names (`METHODS`), the order tables list them in (`method_sort_key`) and the
special names (`LEARNED`, `FULL`, `RANDOM`) live here and nowhere else; `make_method` builds a
method by name. Importing this module needs neither torch nor the strategies' libraries.
A new placement method: a strategy class in `baselines` (see ``docs/architecture.md``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, replace
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    import torch

    from .baselines import PlacementData, PlacementStrategy
    from .learned import CoLearner, CoLearningConfig
    from .placement import Placement

__all__ = [
    "ABLATIONS",
    "FULL",
    "GREEDY_ONLY",
    "LEARNED",
    "LEARNED_RETRAIN",
    "LEARNED_THETA",
    "MANUAL",
    "METHODS",
    "METHOD_ORDER",
    "RANDOM",
    "FixedPlacement",
    "GreedyOnlyPlacement",
    "LearnedPlacement",
    "LearnedRetrainPlacement",
    "LearnedThetaPlacement",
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
#: Ablation: Algorithm 1 with theta-order rounding, whatever the run's ``rounding``.
LEARNED_THETA = "learned_theta"
#: Ablation: a network trained on random masks, then greedy selection (no selection learning).
GREEDY_ONLY = "greedy_only"
#: Ablation: Algorithm 1's placement, retrained from the fresh network by the fixed rule.
LEARNED_RETRAIN = "learned_retrain"
#: The ablations of Algorithm 1 (see the module docstring), in table order.
ABLATIONS = (LEARNED_THETA, GREEDY_ONLY, LEARNED_RETRAIN)
#: Every placement method an experiment can compare, in the order help texts list them
#: (the fixed ones are the strategies of `baselines.STRATEGIES`).
METHODS = (
    LEARNED,
    *ABLATIONS,
    RANDOM,
    "qr",
    "variance",
    "farthest_point",
    "ridge_greedy",
    MANUAL,
    FULL,
)
#: Preferred column order of the tables; unknown methods follow alphabetically, then ``full``.
METHOD_ORDER = tuple(m for m in METHODS if m != FULL)


def method_sort_key(method: str) -> tuple[int, str]:
    """Sort key that puts methods in `METHOD_ORDER`, then others alphabetically, ``full`` last."""
    if method in METHOD_ORDER:
        return (METHOD_ORDER.index(method), "")
    if method == FULL:
        return (len(METHOD_ORDER) + 2, "")
    return (len(METHOD_ORDER) + 1, method)


class PlacementMethod(Protocol):
    """How a run gets its sensors.

    Attributes:
        preparing: what the run is doing while the method is set up (a progress text).
        fine_tunes: the run is scored on Algorithm 1's fine-tuning epochs (``epochs``, phase
            2) after the method fixes its placement, so it needs ``epochs >= 1``; else it is
            scored on a fixed placement's training (`CoLearningConfig.max_epochs` epochs).
        fixed_length: a run trains exactly `CoLearningConfig.max_epochs` epochs in all (a
            fixed placement's rule; a learned run stops phase 1 when it converges).
    """

    name: str
    preparing: str
    fine_tunes: bool
    fixed_length: bool

    def budget(self, requested: int, n: int) -> int:
        """The number of sensors a run of ``requested`` sensors on ``n`` candidates uses."""
        ...

    def most_epochs(self, warmup: int, sparsify: int, epochs: int) -> int:
        """The most epochs a run trains, given Algorithm 1's ``warmup_epochs``,
        ``max_sparsify_epochs`` (``sparsify``) and fine-tuning ``epochs``."""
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
    ``phase1_epochs``, ``phase1_rounded`` (sensors phase 1's rounding placed) and ``padded``
    (sensors added after it: ``phase1_rounded + padded = tau``) to its metrics and the
    selection probabilities after every epoch (``theta``, (epochs, N) float32)."""

    name = LEARNED
    preparing = "building"
    fine_tunes = True
    fixed_length = False

    def budget(self, requested: int, n: int) -> int:
        return requested

    def most_epochs(self, warmup: int, sparsify: int, epochs: int) -> int:
        return warmup + sparsify + epochs  # fewer when phase 1 converges early

    def learner(self, model, task_loss, config, data, seed, score=None) -> CoLearner:
        from .learned import CoLearner

        return CoLearner(model, task_loss, config, score=score)

    def placement(self, learner: CoLearner, robot: str, seed: int) -> Placement:
        return learner.placement(robot, self.name)

    def results(self, learner: CoLearner) -> tuple[dict, dict[str, np.ndarray]]:
        metrics = {
            "converged": bool(learner.converged),
            "phase1_epochs": int(learner.phase1_epochs),
            "phase1_rounded": learner.phase1_rounded,
            "padded": int(learner.padded),
        }
        return metrics, {"theta": np.stack(learner.thetas).astype(np.float32)}


class LearnedThetaPlacement(LearnedPlacement):
    """Algorithm 1 with theta-order rounding (``rounding = "theta"``) whatever the run's
    ``rounding``: the ablation of greedy rounding. The same as `LearnedPlacement` on a run
    whose ``rounding`` is ``"theta"``; its placement's settings say ``rounding: theta``."""

    name = LEARNED_THETA

    def learner(self, model, task_loss, config, data, seed, score=None) -> CoLearner:
        from .learned import CoLearner

        return CoLearner(model, task_loss, replace(config, rounding="theta"), score=score)

    def placement(self, learner: CoLearner, robot: str, seed: int) -> Placement:
        placement = learner.placement(robot, self.name)
        placement.settings["training"] = "Algorithm 1, theta-order rounding"
        return placement


class GreedyOnlyPlacement(LearnedPlacement):
    """The greedy-only ablation (`RandomMaskLearner`): the network trains Algorithm 1's
    phase 0 + 1 budget (``warmup_epochs + max_sparsify_epochs``) on random masks, W never
    trains, then greedy forward selection from the empty set picks the tau sensors (the run's
    training-split ``score``) and the network fine-tunes for ``epochs``: a run trains
    `CoLearningConfig.max_epochs` epochs, as a fixed placement does (Algorithm 1's budget and
    epoch cap, always reached). Its metrics add ``phase1_rounded`` = 0 and ``padded`` = tau
    (greedy chose every sensor) and ``random_mask_epochs``."""

    name = GREEDY_ONLY
    fixed_length = True  # no phase 1 to stop early

    def learner(self, model, task_loss, config, data, seed, score=None) -> CoLearner:
        from .ablations import RandomMaskLearner

        return RandomMaskLearner(model, task_loss, config, score=score)

    def placement(self, learner: CoLearner, robot: str, seed: int) -> Placement:
        placement = learner.placement(robot, self.name)
        cfg = learner.config
        placement.settings = {
            "training": "greedy selection from the empty set, network trained on random masks",
            "masks": "a fresh one per minibatch: k log-uniform in [tau, N], k uniform candidates",
            "random_mask_epochs": learner.random_epochs,
            "finetune_epochs": cfg.finetune_epochs,
            "lr": cfg.lr,
            "seed": seed,
        }
        return placement

    def results(self, learner: CoLearner) -> tuple[dict, dict[str, np.ndarray]]:
        metrics = {
            "phase1_rounded": learner.phase1_rounded,
            "padded": int(learner.padded),
            "random_mask_epochs": int(learner.random_epochs),
        }
        return metrics, {}


class LearnedRetrainPlacement(LearnedPlacement):
    """Algorithm 1's placement retrained from scratch (`RetrainLearner`): phases 0 and 1 and
    the rounding of `LearnedPlacement` (the same placement, same seed and settings), then the
    run's fresh network trains on it for `CoLearningConfig.max_epochs` epochs, a fixed
    placement's rule; only those epochs are scored. Its metrics add Algorithm 1's
    (``converged``, ``phase1_epochs``, ``phase1_rounded``, ``padded``) and
    ``retrain_epochs``; ``theta`` is logged over both parts."""

    name = LEARNED_RETRAIN
    fine_tunes = False  # scored on the retraining, a fixed placement's epochs

    def most_epochs(self, warmup: int, sparsify: int, epochs: int) -> int:
        # Algorithm 1's phases 0 and 1 (phase 1 may stop early), then a fixed placement's
        return warmup + sparsify + (warmup + sparsify + epochs)

    def learner(self, model, task_loss, config, data, seed, score=None) -> CoLearner:
        from .ablations import RetrainLearner

        return RetrainLearner(model, task_loss, config, config.max_epochs, score=score)

    def placement(self, learner: CoLearner, robot: str, seed: int) -> Placement:
        placement = learner.placement(robot, self.name)
        placement.settings = {
            "training": "Algorithm 1's placement, fresh network retrained as a fixed placement",
            "algorithm1": asdict(learner.algorithm1),
            "retrain_epochs": learner.retrain_epochs,
            "seed": seed,
        }
        return placement

    def results(self, learner: CoLearner) -> tuple[dict, dict[str, np.ndarray]]:
        metrics, arrays = super().results(learner)
        metrics["retrain_epochs"] = int(learner.retrain_epochs)
        return metrics, arrays


class FixedPlacement:
    """A fitted strategy's placement, trained from Algorithm 1's phase 2 for
    `CoLearningConfig.max_epochs` epochs (no warm-up, no sparsifying).

    Args:
        strategy: a strategy of `baselines` (``fit(data, budget, seed) -> Placement``).
        all_candidates: the strategy places a sensor on every candidate (``full``): a run's
            budget is then N whatever was requested.
    """

    preparing = "placing sensors"
    fine_tunes = False
    fixed_length = True

    def __init__(self, strategy: PlacementStrategy, all_candidates: bool = False) -> None:
        self.strategy = strategy
        self.name = strategy.name
        self.all_candidates = all_candidates

    def budget(self, requested: int, n: int) -> int:
        return n if self.all_candidates else requested

    def most_epochs(self, warmup: int, sparsify: int, epochs: int) -> int:
        return warmup + sparsify + epochs  # `CoLearningConfig.max_epochs`, always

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

    learned = {
        LEARNED: LearnedPlacement,
        LEARNED_THETA: LearnedThetaPlacement,
        GREEDY_ONLY: GreedyOnlyPlacement,
        LEARNED_RETRAIN: LearnedRetrainPlacement,
    }
    if name in learned:
        return learned[name]()
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choose from {', '.join(METHODS)}")
    if name == MANUAL:
        if not manual:
            raise ValueError("method 'manual' needs a placement JSON file (manual=...)")
        return FixedPlacement(ManualPlacement(manual))
    return FixedPlacement(make_strategy(name), all_candidates=name == FULL)
