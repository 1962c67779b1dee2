"""Algorithm 1 mechanics: stopping rule, rounding to exactly tau sensors, theta log, JSON.

(The planted-problem test of issue 5 -- recover the informative sensors and beat random --
is not here yet: see the issue note.)"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch import nn

from softsense.models import SparseSensorSelection
from softsense.placement import CoLearningConfig, Placement, co_learn


class _Only(nn.Module):
    """A 'task' whose loss only prefers some sensors on: -sum(prefer * mask)."""

    def __init__(self, n: int, prefer: list[int]) -> None:
        super().__init__()
        self.select = SparseSensorSelection(n, "paper", init_logit=3.0)
        self.bias = nn.Parameter(torch.zeros(1))
        self.prefer = torch.zeros(n)
        self.prefer[prefer] = 1.0


def _loss(model, _batch):
    return -(model.prefer * model.select()).sum() * 0.05 + model.bias**2


def test_phase1_stops_by_the_paper_rule_and_keeps_exactly_tau():
    torch.manual_seed(0)
    model = _Only(30, prefer=[2, 11, 25])
    cfg = CoLearningConfig(
        budget=3, w_s=1.0, lr=1e-2, logit_lr=0.05, max_sparsify_epochs=2000, finetune_epochs=3
    )
    res = co_learn(model, _loss, lambda: range(4), cfg, robot="test")
    assert res.converged and res.phase1_epochs < 2000
    theta_end = res.theta[res.phase1_epochs - 1]
    assert theta_end.sum() < 3 and np.round(theta_end).sum() <= 3  # Algorithm 1's rule
    assert len(res.placement.indices) == 3  # exactly tau, padding documented
    assert res.placement.indices == [2, 11, 25]  # the sensors the task rewards
    assert res.theta.shape == (res.phase1_epochs + 3, 30)  # theta logged every epoch
    assert not model.select.logits.requires_grad  # frozen for fine-tuning


def test_padding_adds_the_most_probable_candidates():
    torch.manual_seed(0)
    model = _Only(20, prefer=[])
    cfg = CoLearningConfig(
        budget=4, w_s=5.0, lr=1e-2, logit_lr=0.2, max_sparsify_epochs=500, finetune_epochs=0
    )
    res = co_learn(model, _loss, lambda: range(2), cfg)
    theta = res.theta[res.phase1_epochs - 1]
    assert res.padded > 0 and len(res.placement.indices) == 4
    chosen = np.zeros(20, bool)
    chosen[res.placement.indices] = True
    assert theta[chosen].min() >= theta[~chosen].max()  # the most probable (ties allowed)


def test_placement_json_roundtrip_and_errors(tmp_path):
    p = Placement(indices=[5, 1, 9], budget=3, strategy="manual", robot="arm2d")
    assert p.indices == [1, 5, 9]
    back = Placement.load(p.save(tmp_path / "p.json"))
    assert back == p
    assert p.mask(12).tolist() == [0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0]
    with pytest.raises(ValueError, match="3 sensors for a budget of 4"):
        Placement(indices=[1, 2, 3], budget=4, strategy="manual")
    with pytest.raises(ValueError, match="unique"):
        Placement(indices=[1, 1], budget=2, strategy="manual")
    with pytest.raises(ValueError, match="out of range"):
        p.mask(8)
    (tmp_path / "hand.json").write_text(json.dumps({"indices": [0, 2], "budget": 2}))
    with pytest.raises(ValueError, match="lacks strategy"):
        Placement.load(tmp_path / "hand.json")
