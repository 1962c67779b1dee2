"""Two ablations of Algorithm 1 (issue 17), `CoLearner` subclasses with other phase rules:
the learners of the methods ``greedy_only`` and ``learned_retrain`` of
`softsense.placement.methods`.

- `RandomMaskLearner` (``greedy_only``): the network trains on random masks (`random_mask`),
  the selection logits W never train, then tau sensors are selected greedily from the empty
  set (`greedy_add`) and the network fine-tunes as Algorithm 1's does -- does the sparse
  sensor selection layer add anything over greedy selection?
- `RetrainLearner` (``learned_retrain``): Algorithm 1 to its rounding, then the model's
  initial weights train again on that placement, as a fixed placement trains -- is the gain
  the placement, or the network co-trained before its placement was fixed?

Both keep `CoLearner`'s contract: one `CoLearner.epoch` call per epoch, every draw from the
learner's ``generator``, and a ``state_dict`` from which an interrupted run resumes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import replace

import numpy as np
import torch
from torch import nn

from .learned import CoLearner, CoLearningConfig, greedy_add

__all__ = ["RandomMaskLearner", "RetrainLearner", "random_mask"]


def random_mask(n: int, tau: int, generator: torch.Generator) -> torch.Tensor:
    """(N,) 0/1 mask of k candidates drawn uniformly without replacement, the size k
    log-uniform in [tau, N] (P(k) proportional to log((k + 1) / k)); two draws from
    ``generator`` (the size, then a permutation of the candidates).

    Why log-uniform, not uniform in [tau, N] or Bernoulli(p) with p ~ U(tau/N, 1): the
    network is scored and fine-tuned on masks of tau sensors (greedy selection reads masks of
    1 to tau), and a uniform size puts almost every mask far above that (N = 400, tau = 5:
    P(k <= 20) = 4 %); a log-uniform size gives every octave of sizes the same weight
    (P(k <= 20) = 32 %), as Algorithm 1's phase 1 sweeps sum(theta) from N init_theta down to
    tau."""
    lo, hi = np.log(tau), np.log(n + 1)
    u = float(torch.rand((), generator=generator, dtype=torch.float64))
    k = min(max(int(np.floor(np.exp(lo + u * (hi - lo)))), tau), n)
    mask = torch.zeros(n)
    mask[torch.randperm(n, generator=generator)[:k]] = 1.0
    return mask


class RandomMaskLearner(CoLearner):
    """The ``greedy_only`` ablation: no selection layer learning, greedy selection instead.

    The task network trains ``warmup_epochs + max_sparsify_epochs`` epochs (the most
    Algorithm 1's phases 0 and 1 may train; logged as ``warmup``: W stays at its initial
    value and there is no sparsity loss), each minibatch reading a fresh `random_mask` drawn
    from ``generator``; then tau sensors are chosen by greedy forward selection from the empty
    set (`greedy_add`, every candidate tried, ties to the lower index: with no theta there is
    no pool to rank), scored by ``score(mask)`` as greedy rounding is; then phase 2 fine-tunes
    for ``finetune_epochs`` as Algorithm 1 does. ``padded`` is tau: every sensor was added.

    Args: as `CoLearner`; ``score`` is required.
    """

    def __init__(
        self,
        model: nn.Module,
        task_loss: Callable[[nn.Module, object], torch.Tensor],
        config: CoLearningConfig,
        score: Callable[[torch.Tensor], float] | None = None,
    ) -> None:
        if score is None:
            raise ValueError("greedy selection needs a score(mask) function")
        super().__init__(model, task_loss, config, score=score)
        #: Epochs on random masks before the greedy selection.
        self.random_epochs = config.warmup_epochs + config.max_sparsify_epochs
        if self.random_epochs > 0:
            self.phase = "warmup"
        else:
            self._fix()
            self._start_finetune()
        self._apply_phase()

    def epoch(self, batches: Iterable) -> float:
        if self.phase == "warmup":
            batches = self._with_random_masks(batches)
        return super().epoch(batches)

    def _with_random_masks(self, batches: Iterable):
        """``batches``, each read with a fresh random mask; afterwards the selection layer is
        free again (nothing fixed, so checkpoints and eval see W as it is)."""
        select = self.model.select
        try:
            for batch in batches:
                select.fix(random_mask(self.n, self.config.budget, self.generator))
                yield batch
        finally:
            select.fixed = False
            select.fixed_mask.zero_()

    def _advance(self, theta: torch.Tensor) -> None:
        if self.phase == "warmup":
            if len(self.losses) >= self.random_epochs:
                self._fix()
                self._start_finetune()
        else:
            super()._advance(theta)

    def _fix(self) -> None:
        empty = torch.zeros(self.n)
        mask = greedy_add(empty, torch.zeros(self.n), self.config.budget, self.score)
        self.padded = self.config.budget
        self.model.train()
        self.model.select.fix(mask)


class RetrainLearner(CoLearner):
    """The ``learned_retrain`` ablation: Algorithm 1's placement, then a fresh network.

    Phases 0 and 1 and the rounding are Algorithm 1's (a `CoLearner` of the same model,
    config and seed fixes the same placement). Then, instead of Algorithm 1's fine-tuning
    (which cannot change the placement), the network is reset to the weights it had when it
    was given to the learner (the run's fresh, seeded network: `initial`), the generator is
    re-seeded with ``config.seed`` and the optimiser is made anew, and that network trains on
    the fixed placement for ``retrain_epochs`` (phase ``finetune``) -- the training a fixed
    placement gets, so the retrained numbers are those of a fixed-placement run of that
    placement.

    Args: as `CoLearner`; ``retrain_epochs``: the epochs of the retraining (a fixed
    placement's, `CoLearningConfig.max_epochs`).

    Attributes:
        algorithm1: the `CoLearningConfig` of the Algorithm 1 part (``config`` as given).
        initial: the model's state dict when it was given (tensors copied), None once the
            retraining has started; part of `state_dict` until then.
    """

    def __init__(
        self,
        model: nn.Module,
        task_loss: Callable[[nn.Module, object], torch.Tensor],
        config: CoLearningConfig,
        retrain_epochs: int,
        score: Callable[[torch.Tensor], float] | None = None,
    ) -> None:
        if retrain_epochs < 1:
            raise ValueError(f"retrain_epochs must be >= 1, got {retrain_epochs}")
        self.algorithm1 = config
        self.initial: dict | None = {k: v.detach().clone() for k, v in model.state_dict().items()}
        super().__init__(
            model, task_loss, replace(config, finetune_epochs=retrain_epochs), score=score
        )

    @property
    def retrain_epochs(self) -> int:
        return self.config.finetune_epochs

    def _start_finetune(self) -> None:
        select = self.model.select
        mask = select.fixed_mask.clone()
        self.model.load_state_dict(self.initial)
        select.fix(mask)
        self.generator.manual_seed(int(self.config.seed))
        self.opt = self._optimiser()
        self.initial = None
        super()._start_finetune()

    def state_dict(self) -> dict:
        state = super().state_dict()
        if self.initial is not None:
            state["initial"] = self.initial
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        if "initial" in state:
            self.initial = dict(state["initial"])
        elif self.phase in ("finetune", "done"):
            self.initial = None
