"""Algorithm 1 of the paper: co-learn the task and a placement of exactly tau sensors.

Phase 1 trains every weight -- the task network and the selection logits W -- on
``L = L_t + w_s |sum(theta) - tau| / N`` until ``sum(theta) < tau`` and
``sum(round(theta)) <= tau``. Then theta is rounded and frozen, and phase 2 fine-tunes the task
network with that fixed mask.

Exactly tau sensors: if rounding leaves fewer than tau sensors on (possible, since phase 1
stops as soon as ``sum(theta) < tau``), the unselected candidates with the highest theta are
added until there are tau -- they are the ones the training was least sure to drop.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from .placement import Placement


@dataclass
class CoLearningConfig:
    """Settings of Algorithm 1.

    Attributes:
        budget: tau, the number of sensors to place.
        w_s: weight of the sparsifying loss.
        lr: Adam learning rate (paper: 1e-3 for proprioception, 5e-4 for tactile tasks).
        logit_lr: learning rate of the selection logits W (default: ``lr``); a larger one
            lets the sparsification finish in fewer epochs.
        warmup_epochs: epochs before phase 1 in which only the task network trains (masks
            are still sampled, W is frozen, no sparsity loss). Not in the paper: without it
            the sparsity term can drive every theta down before the task network has learnt
            which sensors matter (seen on the planted test problem).
        max_sparsify_epochs: give up phase 1 after this many epochs (then round anyway).
        finetune_epochs: epochs of phase 2.
        seed: seeds torch for the sampling of masks.
    """

    budget: int
    w_s: float = 1.0
    lr: float = 1e-3
    logit_lr: float | None = None
    warmup_epochs: int = 0
    max_sparsify_epochs: int = 300
    finetune_epochs: int = 50
    seed: int = 0


@dataclass
class CoLearningResult:
    """The `Placement` plus the logged history: ``theta`` (epochs, N) after every epoch,
    ``loss`` (epochs,) mean task loss per epoch, ``phase1_epochs`` and whether phase 1 met its
    stopping rule (``converged``)."""

    placement: Placement
    theta: np.ndarray
    loss: np.ndarray
    phase1_epochs: int
    converged: bool
    padded: int = 0
    settings: dict = field(default_factory=dict)


def _epoch(model, batches, task_loss, opt, extra=None) -> float:
    total, count = 0.0, 0
    for batch in batches():
        opt.zero_grad()
        loss = task_loss(model, batch)
        full = loss + (extra() if extra is not None else 0.0)
        full.backward()
        opt.step()
        total += float(loss.detach())
        count += 1
    return total / max(count, 1)


def co_learn(
    model: nn.Module,
    task_loss: Callable[[nn.Module, object], torch.Tensor],
    batches: Callable[[], Iterable],
    config: CoLearningConfig,
    robot: str = "",
) -> CoLearningResult:
    """Run Algorithm 1 on ``model`` (which has a `SparseSensorSelection` as ``model.select``,
    e.g. through a `PSFE`).

    Args:
        task_loss: ``task_loss(model, batch) -> scalar tensor`` (L_t).
        batches: called once per epoch, returns the minibatches of the training split.
    """
    select = model.select
    n = select.logits.numel()
    tau = config.budget
    if not 1 <= tau <= n:
        raise ValueError(f"budget must lie in [1, {n}] (the number of candidates), got {tau}")
    torch.manual_seed(config.seed)
    model.train()
    others = [p for p in model.parameters() if p.requires_grad and p is not select.logits]
    opt = torch.optim.Adam(
        [
            {"params": others, "lr": config.lr},
            {"params": [select.logits], "lr": config.logit_lr or config.lr},
        ]
    )

    def sparsity() -> torch.Tensor:
        return config.w_s * torch.abs(select.theta.sum() - tau) / n

    thetas, losses = [], []
    if config.warmup_epochs > 0:
        select.logits.requires_grad_(False)
        warm = torch.optim.Adam(others, lr=config.lr)
        for _ in range(config.warmup_epochs):
            losses.append(_epoch(model, batches, task_loss, warm))
            thetas.append(select.theta.detach().cpu().numpy().copy())
        select.logits.requires_grad_(True)
    converged = False
    epochs = 0
    for epochs in range(1, config.max_sparsify_epochs + 1):  # noqa: B007 (used after the loop)
        losses.append(_epoch(model, batches, task_loss, opt, sparsity))
        theta = select.theta.detach()
        thetas.append(theta.cpu().numpy().copy())
        if theta.sum() < tau and torch.round(theta).sum() <= tau:
            converged = True
            break
    theta = select.theta.detach()
    mask = torch.round(theta)
    padded = int(tau - mask.sum().item())
    if padded > 0:  # fewer than tau after rounding: add the most probable of the rest
        order = torch.argsort(theta.masked_fill(mask > 0, -1.0), descending=True)
        mask[order[:padded]] = 1.0
    elif padded < 0:  # phase 1 did not converge: keep the tau most probable
        mask = torch.zeros_like(theta)
        mask[torch.argsort(theta, descending=True)[:tau]] = 1.0
        padded = 0
    select.fix(mask)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=config.lr)
    for _ in range(config.finetune_epochs):
        losses.append(_epoch(model, batches, task_loss, opt))
        thetas.append(mask.cpu().numpy().copy())
    indices = torch.nonzero(mask > 0.5).flatten().tolist()
    placement = Placement(
        indices=indices, budget=tau, strategy="learned", robot=robot, settings=asdict(config)
    )
    return CoLearningResult(
        placement, np.stack(thetas), np.asarray(losses), epochs, converged, padded, asdict(config)
    )
