"""Algorithm 1 of the paper: co-learn the task and a placement of exactly tau sensors.

Phases, one `CoLearner.epoch` call each epoch:

- ``warmup`` (optional, not in the paper): only the task network trains; masks are still
  sampled but W is frozen and there is no sparsity loss. Without it the sparsity term can drive
  every theta down before the network has learnt which sensors matter (seen on the planted
  problem in the tests).
- ``sparsify`` (phase 1): every weight, W included, trains on
  ``L = L_t + w_s |sum(theta) - tau| / N`` until ``sum(theta) < tau`` and
  ``sum(round(theta)) <= tau`` (the paper's rule), or ``max_sparsify_epochs`` have passed.
- ``finetune`` (phase 2): theta is rounded and frozen, the task network trains on.

Exactly tau sensors: if rounding leaves fewer than tau sensors on (possible, since phase 1
stops as soon as ``sum(theta) < tau``), sensors are added until there are tau. Two rules
(``CoLearningConfig.rounding``):

- ``"theta"``: the unselected candidates with the highest theta -- the ones the training was
  least sure to drop.
- ``"greedy"``: the rounded-on sensors are kept and the rest are added one at a time, each the
  candidate among the ``greedy_pool`` most probable that gives the phase-1 network the lowest
  ``score(mask)`` (the task error on training data with that deterministic mask). Why: phase 1
  often ends with only 2-3 theta above 0.5 and the rest of the mass spread over ~10-30
  candidates with similar theta, so the order among those is close to noise; the network that
  was trained on masks drawn from them can tell which completion of the placement it reads best.

If phase 1 ran out of epochs with more than tau rounded on, the tau most probable are kept.

Randomness is explicit: a `CoLearner` owns a `torch.Generator` (``generator``, seeded with
``CoLearningConfig.seed``) and gives it to every sampling layer of the model (`share_generator`:
the selection layer's mask samples, the VAE's latent samples); a caller that shuffles or adds
noise draws from it too (`softsense.experiments.train` does). Nothing reads or seeds torch's
global generator, and scoring (eval mode) draws nothing, so it needs no save and restore.

A `CoLearner` has a ``state_dict`` (model, optimiser, phase, logs and its generator's state),
so an interrupted training resumes at the next epoch and ends with the numbers of an
uninterrupted one.

The ablations of Algorithm 1 (the methods ``greedy_only`` and ``learned_retrain`` of
`softsense.placement.methods`) are `CoLearner` subclasses with other phase rules, in
`softsense.placement.ablations`; they override `_advance`, `_fix` and `_start_finetune`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from .placement import Placement

PHASES = ("warmup", "sparsify", "finetune", "done")
ROUNDINGS = ("theta", "greedy")


@dataclass
class CoLearningConfig:
    """Settings of Algorithm 1.

    Attributes:
        budget: tau, the number of sensors to place.
        w_s: weight of the sparsifying loss.
        lr: Adam learning rate (paper: 1e-3 for proprioception, 5e-4 for tactile tasks).
        logit_lr: learning rate of the selection logits W (default: ``lr``).
        warmup_epochs: epochs before phase 1 in which only the task network trains.
        max_sparsify_epochs: give up phase 1 after this many epochs (then round anyway).
        finetune_epochs: epochs of phase 2.
        seed: seeds the learner's `torch.Generator` (the sampling of masks, and whatever the
            caller draws from ``CoLearner.generator``).
        w_s_growth: w_s is multiplied by this after every phase-1 epoch (1: the paper's
            constant weight). Above 1, phase 1 starts gently -- the task gradient can tell the
            sensors apart before the sparsity term dominates -- and still ends in finite time.
        rounding: how sensors are added when fewer than tau round on: ``"theta"`` or
            ``"greedy"`` (see the module docstring; needs a ``score`` in `CoLearner`).
        greedy_pool: the greedy rule chooses among this many most probable unselected
            candidates (0: all of them).
        weight_decay: decoupled weight decay (AdamW) of the task network's weights, per step
            at rate ``lr * weight_decay``; never of the selection logits. 0: plain Adam.
    """

    budget: int
    w_s: float = 1.0
    lr: float = 1e-3
    logit_lr: float | None = None
    warmup_epochs: int = 0
    max_sparsify_epochs: int = 300
    finetune_epochs: int = 50
    seed: int = 0
    w_s_growth: float = 1.0
    rounding: str = "theta"
    greedy_pool: int = 0
    weight_decay: float = 0.0

    @classmethod
    def from_settings(cls, settings: object, budget: int, seed: int) -> CoLearningConfig:
        """The config of a holder of training settings with the same names (a run's
        `RunConfig`, a `LearnedStrategy`): ``epochs`` is ``finetune_epochs``; a holder
        without ``weight_decay`` trains with plain Adam."""
        return cls(
            budget=budget,
            w_s=settings.w_s,
            w_s_growth=settings.w_s_growth,
            lr=settings.lr,
            logit_lr=settings.logit_lr,
            warmup_epochs=settings.warmup_epochs,
            max_sparsify_epochs=settings.max_sparsify_epochs,
            finetune_epochs=settings.epochs,
            seed=int(seed),
            rounding=settings.rounding,
            greedy_pool=settings.greedy_pool,
            weight_decay=getattr(settings, "weight_decay", 0.0),
        )

    def __post_init__(self) -> None:
        if self.rounding not in ROUNDINGS:
            raise ValueError(f"rounding must be one of {ROUNDINGS}, got {self.rounding!r}")
        if self.greedy_pool < 0:
            raise ValueError(
                f"greedy_pool must be >= 0 (0: every candidate), got {self.greedy_pool}"
            )

    @property
    def max_epochs(self) -> int:
        """The most epochs Algorithm 1 can train: ``warmup_epochs + max_sparsify_epochs +
        finetune_epochs``. A fixed placement trains this long (`methods.FixedPlacement`): a
        learned run's network has trained through phases 0 and 1 before its fine-tuning."""
        return self.warmup_epochs + self.max_sparsify_epochs + self.finetune_epochs


@dataclass
class CoLearningResult:
    """The `Placement` plus the logged history: ``theta`` (epochs, N) after every epoch,
    ``loss`` (epochs,) mean task loss per epoch, ``phase`` (epochs,) the phase index of each
    epoch (0 warm-up, 1 sparsify, 2 fine-tune), ``phase1_epochs`` and whether phase 1 met its
    stopping rule (``converged``); ``padded`` = sensors added to reach exactly tau."""

    placement: Placement
    theta: np.ndarray
    loss: np.ndarray
    phase1_epochs: int
    converged: bool
    padded: int = 0
    phase: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    settings: dict = field(default_factory=dict)


def round_to_budget(theta: torch.Tensor, tau: int) -> tuple[torch.Tensor, int]:
    """Algorithm 1's rounding made exact: (N,) theta -> ((N,) 0/1 mask with tau ones, number of
    sensors added to the rounding). See the module docstring."""
    mask = torch.round(theta)
    padded = int(tau - mask.sum().item())
    if padded > 0:  # fewer than tau after rounding: add the most probable of the rest
        order = torch.argsort(theta.masked_fill(mask > 0, -1.0), descending=True, stable=True)
        mask[order[:padded]] = 1.0
    elif padded < 0:  # phase 1 did not converge: keep the tau most probable
        mask = torch.zeros_like(theta)
        mask[torch.argsort(theta, descending=True, stable=True)[:tau]] = 1.0
        padded = 0
    return mask, padded


def share_generator(model: nn.Module, generator: torch.Generator | None) -> int:
    """Make every sampling layer of ``model`` draw from ``generator``: each submodule whose
    ``generator`` attribute is None or a `torch.Generator` (softsense's `SparseSensorSelection`
    and `ProprioceptionVAE`) gets it. Returns how many submodules were given it."""
    count = 0
    for module in model.modules():
        if isinstance(getattr(module, "generator", False), (torch.Generator, type(None))):
            module.generator = generator
            count += 1
    return count


def greedy_round(
    theta: torch.Tensor, tau: int, score: Callable[[torch.Tensor], float], pool: int = 0
) -> tuple[torch.Tensor, int]:
    """Algorithm 1's rounding completed greedily: keep ``round(theta)`` (the tau most probable
    if more round on), then add the candidate that minimises ``score(mask)`` until tau are on.
    ``pool`` > 0 limits the choice to the ``pool`` most probable unselected candidates.
    Returns ((N,) 0/1 mask with tau ones, number of sensors added)."""
    mask = torch.round(theta)
    if mask.sum() >= tau:
        return round_to_budget(theta, tau)
    padded = int(tau - mask.sum().item())
    return greedy_add(mask, theta, tau, score, pool), padded


def greedy_add(
    mask: torch.Tensor,
    theta: torch.Tensor,
    tau: int,
    score: Callable[[torch.Tensor], float],
    pool: int = 0,
) -> torch.Tensor:
    """Greedy forward selection: add to the (N,) 0/1 ``mask`` (fewer than tau on; not changed)
    the candidate that minimises ``score(mask)``, one at a time, until tau are on. Candidates
    are tried in descending (N,) ``theta`` order, ties keeping the earlier one; ``pool`` > 0
    tries only the ``pool`` most probable unselected ones. Returns the new (N,) mask."""
    mask = mask.clone()
    for _ in range(int(tau - mask.sum().item())):
        order = torch.argsort(theta.masked_fill(mask > 0, -1.0), descending=True, stable=True)
        free = order[: len(order) - int(mask.sum().item())]  # the unselected, by theta
        candidates = free[:pool] if pool > 0 else free
        best, best_score = -1, float("inf")
        for c in candidates.tolist():
            trial = mask.clone()
            trial[c] = 1.0
            value = float(score(trial))
            if value < best_score:  # ties keep the more probable candidate (theta order)
                best, best_score = c, value
        mask[best] = 1.0
    return mask


class CoLearner:
    """Algorithm 1 as a resumable state machine (see the module docstring).

    Args:
        model: has a `SparseSensorSelection` as ``model.select`` (e.g. through a `PSFE`).
        task_loss: ``task_loss(model, batch) -> scalar tensor`` (L_t).
        config: `CoLearningConfig`.
        fixed_mask: train a *given* placement instead (N,) 0/1: the run starts in phase 2 and
            lasts ``config.finetune_epochs`` -- how every non-learned baseline trains the same
            network, so methods differ only in where the sensors are.
        score: ``score(mask) -> float``, lower is better: the task error of the model with a
            deterministic (N,) 0/1 mask, for ``config.rounding = "greedy"``; it must draw no
            random numbers from ``generator`` (eval mode draws none).

    Attributes:
        generator: the learner's `torch.Generator` (CPU), seeded with ``config.seed`` and
            shared with the model's sampling layers (`share_generator`); its state is part of
            `state_dict`.
    """

    def __init__(
        self,
        model: nn.Module,
        task_loss: Callable[[nn.Module, object], torch.Tensor],
        config: CoLearningConfig,
        fixed_mask: torch.Tensor | None = None,
        score: Callable[[torch.Tensor], float] | None = None,
    ) -> None:
        self.model, self.task_loss, self.config = model, task_loss, config
        if config.rounding == "greedy" and score is None and fixed_mask is None:
            raise ValueError("rounding='greedy' needs a score(mask) function")
        self.score = score
        select = model.select
        self.n = select.logits.numel()
        tau = config.budget
        if not 1 <= tau <= self.n:
            raise ValueError(
                f"budget must lie in [1, {self.n}] (the number of candidates), got {tau}"
            )
        self.generator = torch.Generator().manual_seed(int(config.seed))
        share_generator(model, self.generator)
        self.opt = self._optimiser()
        self.thetas: list[np.ndarray] = []
        self.losses: list[float] = []
        self.phases: list[int] = []
        self.phase1_epochs = 0
        self.converged = False
        self.padded = 0
        self.finetuned = 0
        if fixed_mask is not None:
            if int(fixed_mask.sum()) != tau:
                raise ValueError(f"fixed_mask has {int(fixed_mask.sum())} sensors, budget {tau}")
            select.fix(fixed_mask)
            self.phase = "finetune" if config.finetune_epochs > 0 else "done"
        elif config.warmup_epochs > 0:
            self.phase = "warmup"
        else:
            self.phase = "sparsify"
        self._apply_phase()

    def _optimiser(self) -> torch.optim.Adam:
        """A fresh Adam: the task network at ``lr``, the selection logits W at ``logit_lr``;
        with ``weight_decay`` > 0 an AdamW that decays the network's weights only (the logits
        are the placement, not a weight to shrink). Plain Adam at 0, so runs without decay
        keep their numbers."""
        logits, cfg = self.model.select.logits, self.config
        others = [p for p in self.model.parameters() if p is not logits]
        groups = [
            {"params": others, "lr": cfg.lr},
            {"params": [logits], "lr": cfg.logit_lr or cfg.lr},
        ]
        if cfg.weight_decay <= 0:
            return torch.optim.Adam(groups)
        groups[0]["weight_decay"] = cfg.weight_decay
        groups[1]["weight_decay"] = 0.0
        return torch.optim.AdamW(groups)

    # -- phases -------------------------------------------------------------------------
    def _apply_phase(self) -> None:
        logits = self.model.select.logits
        logits.requires_grad_(self.phase == "sparsify")
        if logits.grad is not None:
            logits.grad = None

    def _sparsity(self) -> torch.Tensor:
        theta = self.model.select.theta
        w_s = self.config.w_s * self.config.w_s_growth**self.phase1_epochs
        return w_s * torch.abs(theta.sum() - self.config.budget) / self.n

    def _fix(self) -> None:
        theta, cfg = self.model.select.theta.detach(), self.config
        if cfg.rounding == "greedy":
            mask, self.padded = greedy_round(theta, cfg.budget, self.score, cfg.greedy_pool)
            self.model.train()
        else:
            mask, self.padded = round_to_budget(theta, cfg.budget)
        self.model.select.fix(mask)

    @property
    def done(self) -> bool:
        return self.phase == "done"

    def epoch(self, batches: Iterable) -> float:
        """Train one epoch over ``batches`` (the training minibatches); returns the mean task
        loss and advances the phase by Algorithm 1's rules."""
        if self.done:
            raise RuntimeError("co-learning is finished")
        self.model.train()
        sparsify = self.phase == "sparsify"
        total, count = 0.0, 0
        for batch in batches:
            self.opt.zero_grad()
            loss = self.task_loss(self.model, batch)
            (loss + self._sparsity() if sparsify else loss).backward()
            self.opt.step()
            total += float(loss.detach())
            count += 1
        mean = total / max(count, 1)
        self.losses.append(mean)
        self.phases.append(PHASES.index(self.phase))
        theta = self.model.select.theta.detach()
        sel = self.model.select
        # Logged before a phase change, so the last phase-1 entry is theta itself.
        self.thetas.append((sel.fixed_mask if sel.fixed else theta).cpu().numpy().copy())
        self._advance(theta)
        self._apply_phase()
        return mean

    def _advance(self, theta: torch.Tensor) -> None:
        """Algorithm 1's rules after an epoch: (N,) ``theta`` is the epoch's last."""
        cfg = self.config
        if self.phase == "warmup":
            if len(self.losses) >= cfg.warmup_epochs:
                self.phase = "sparsify"
        elif self.phase == "sparsify":
            self.phase1_epochs += 1
            if theta.sum() < cfg.budget and torch.round(theta).sum() <= cfg.budget:
                self.converged = True
            if self.converged or self.phase1_epochs >= cfg.max_sparsify_epochs:
                self._fix()
                self._start_finetune()
        else:
            self.finetuned += 1
            if self.finetuned >= cfg.finetune_epochs:
                self.phase = "done"

    def _start_finetune(self) -> None:
        """Phase 2 starts (the placement was just fixed)."""
        self.phase = "finetune" if self.config.finetune_epochs > 0 else "done"

    @property
    def phase1_rounded(self) -> int:
        """How many of the tau sensors phase 1 placed (its rounding): tau minus the ones
        added to reach tau (by theta or greedily, ``padded``)."""
        return int(self.config.budget - self.padded)

    # -- results and resume -------------------------------------------------------------
    def placement(self, robot: str = "", strategy: str = "learned") -> Placement:
        """The fixed placement (available from phase 2 on)."""
        sel = self.model.select
        if not sel.fixed:
            raise RuntimeError("the placement is fixed at the end of phase 1; train further")
        indices = torch.nonzero(sel.fixed_mask > 0.5).flatten().tolist()
        return Placement(
            indices=indices,
            budget=self.config.budget,
            strategy=strategy,
            robot=robot,
            settings=asdict(self.config),
        )

    def result(self, robot: str = "") -> CoLearningResult:
        return CoLearningResult(
            self.placement(robot),
            np.stack(self.thetas) if self.thetas else np.zeros((0, self.n)),
            np.asarray(self.losses),
            self.phase1_epochs,
            self.converged,
            self.padded,
            np.asarray(self.phases),
            asdict(self.config),
        )

    def state_dict(self) -> dict:
        sel = self.model.select
        return {
            "model": self.model.state_dict(),
            "opt": self.opt.state_dict(),
            "phase": self.phase,
            "fixed": sel.fixed,
            "thetas": list(self.thetas),
            "losses": list(self.losses),
            "phases": list(self.phases),
            "counters": (self.phase1_epochs, self.converged, self.padded, self.finetuned),
            "rng": self.generator.get_state(),  # (5056,) uint8, weights_only-loadable
        }

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        sel = self.model.select
        if state["fixed"]:
            sel.fix(sel.fixed_mask.clone())
        self.opt.load_state_dict(state["opt"])
        self.phase = state["phase"]
        self.thetas = list(state["thetas"])
        self.losses = list(state["losses"])
        self.phases = list(state["phases"])
        self.phase1_epochs, self.converged, self.padded, self.finetuned = state["counters"]
        self.generator.set_state(state["rng"])
        self._apply_phase()


def co_learn(
    model: nn.Module,
    task_loss: Callable[[nn.Module, object], torch.Tensor],
    batches: Callable[[], Iterable],
    config: CoLearningConfig,
    robot: str = "",
) -> CoLearningResult:
    """Run Algorithm 1 to the end on ``model``; ``batches()`` is called once per epoch and
    returns the minibatches of the training split."""
    learner = CoLearner(model, task_loss, config)
    while not learner.done:
        learner.epoch(batches())
    return learner.result(robot)
