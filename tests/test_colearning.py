"""Algorithm 1: the planted problem (recover the informative sensors with exactly tau and beat
random), stopping rule, rounding to exactly tau sensors, theta log, resume, JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch import nn

from softsense.models import PSFE, SparseSensorSelection
from softsense.placement import (
    CoLearner,
    CoLearningConfig,
    Placement,
    co_learn,
    greedy_round,
    round_to_budget,
)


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


# -- the planted problem ------------------------------------------------------------------
# 40 candidates with i.i.d. readings; the target depends on sensors 3, 17 and 29 only. A
# placement method must find exactly those with tau = 3 -- a random placement of 3 contains
# all three with probability 1 / C(40, 3) = 1 / 9880.
PLANTED_N, PLANTED = 40, (3, 17, 29)


def _planted(seed: int, frames: int):
    g = np.random.default_rng(seed)
    r = g.normal(size=(frames, PLANTED_N, 4)).astype(np.float32)
    y = r[:, 3, 0] - 1.5 * r[:, 17, 0] + 2.0 * r[:, 29, 0]
    rest = np.random.default_rng(100).uniform(-1, 1, size=(PLANTED_N, 2)).astype(np.float32)
    pts = np.concatenate([r, np.broadcast_to(rest, (frames, PLANTED_N, 2))], axis=-1)
    return torch.from_numpy(pts), torch.from_numpy(y)


class _Regressor(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.psfe = PSFE(PLANTED_N, 2, hidden=(64, 64), features=64)
        self.select = self.psfe.select
        self.head = nn.Sequential(nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, 1))

    def forward(self, pts, mask=None):
        return self.head(self.psfe(pts, mask)).squeeze(-1)


def _mse(model, batch):
    return torch.mean((model(batch[0]) - batch[1]) ** 2)


def _batches(pts, y, size=100, generator=None):
    """Minibatches in a random order drawn from ``generator`` (pass the learner's: its stream
    is saved with it, torch's global one is not)."""
    perm = torch.randperm(len(pts), generator=generator)
    return [(pts[perm[i : i + size]], y[perm[i : i + size]]) for i in range(0, len(pts), size)]


def _relative_test_error(model, pts, y) -> float:
    model.eval()
    with torch.no_grad():
        return float(torch.mean((model(pts) - y) ** 2) / y.var())


def test_planted_sensors_are_recovered_with_exactly_tau_and_beat_random():
    torch.set_num_threads(1)
    pts, y = _planted(0, 2000)
    test_pts, test_y = _planted(1, 500)
    cfg = CoLearningConfig(
        budget=3, w_s=1.0, lr=1e-3, logit_lr=0.01, warmup_epochs=20,
        max_sparsify_epochs=300, finetune_epochs=30, seed=0,
    )  # fmt: skip
    torch.manual_seed(0)
    model = _Regressor()
    learner = CoLearner(model, _mse, cfg)
    while not learner.done:
        learner.epoch(_batches(pts, y, generator=learner.generator))
    res = learner.result("planted")
    assert res.placement.indices == list(PLANTED)
    assert res.converged  # by the paper's stopping rule, not the epoch limit
    learned_error = _relative_test_error(model, test_pts, test_y)
    # The same network trained as long on fixed random placements (the baseline protocol).
    random_errors = []
    for seed in range(3):
        chosen = np.random.default_rng(seed).choice(PLANTED_N, 3, replace=False)
        mask = torch.zeros(PLANTED_N)
        mask[torch.from_numpy(chosen)] = 1.0
        torch.manual_seed(seed)
        baseline = _Regressor()
        fixed = CoLearner(baseline, _mse, CoLearningConfig(budget=3, finetune_epochs=30), mask)
        while not fixed.done:
            fixed.epoch(_batches(pts, y, generator=fixed.generator))
        random_errors.append(_relative_test_error(baseline, test_pts, test_y))
    # Learned explains the target almost entirely; random placements miss most of it.
    assert learned_error < 0.05
    assert learned_error < 0.2 * min(random_errors)


def test_resumed_co_learning_ends_with_the_numbers_of_an_uninterrupted_one():
    pts, y = _planted(2, 300)
    cfg = CoLearningConfig(
        budget=3, w_s=1.0, lr=1e-3, logit_lr=0.05, warmup_epochs=2,
        max_sparsify_epochs=6, finetune_epochs=3, seed=4,
    )  # fmt: skip

    def fresh():
        torch.manual_seed(0)
        return CoLearner(_Regressor(), _mse, cfg)

    whole = fresh()
    while not whole.done:
        whole.epoch(_batches(pts, y, 50, whole.generator))
    part = fresh()
    for _ in range(5):  # stop inside phase 1 ...
        part.epoch(_batches(pts, y, 50, part.generator))
    state = part.state_dict()
    torch.manual_seed(123)  # ... lose the process (its RNG state) ...
    resumed = fresh()
    resumed.load_state_dict(state)  # ... and continue from the checkpoint
    while not resumed.done:
        resumed.epoch(_batches(pts, y, 50, resumed.generator))
    a, b = whole.result(), resumed.result()
    assert a.placement.indices == b.placement.indices
    np.testing.assert_array_equal(a.theta, b.theta)
    np.testing.assert_array_equal(a.loss, b.loss)
    np.testing.assert_array_equal(a.phase, b.phase)


def test_round_to_budget_is_exact():
    theta = torch.tensor([0.9, 0.6, 0.4, 0.2, 0.7, 0.1])
    mask, padded = round_to_budget(theta, 4)  # 3 round up; the next most probable is added
    assert mask.tolist() == [1, 1, 1, 0, 1, 0] and padded == 1
    mask, padded = round_to_budget(theta, 2)  # 3 round up; the 2 most probable are kept
    assert mask.tolist() == [1, 0, 0, 0, 1, 0] and padded == 0


def test_greedy_round_keeps_the_rounded_and_adds_the_best_scoring():
    theta = torch.tensor([0.9, 0.45, 0.4, 0.2, 0.7, 0.1, 0.05])
    # A planted score: candidates 3 and 6 lower the error most, 6 a little more than 3.
    gain = torch.tensor([0.0, 0.1, 0.1, 1.0, 0.0, 0.2, 1.5])
    calls = []

    def score(mask):
        calls.append(mask.clone())
        assert set(mask.unique().tolist()) <= {0.0, 1.0}
        return float(10.0 - (gain * mask).sum())

    mask, padded = greedy_round(theta, 4, score)
    assert padded == 2
    assert mask.tolist() == [1, 0, 0, 1, 1, 0, 1]  # 0 and 4 kept; 6 then 3 added
    assert len(calls) == 5 + 4  # every unselected candidate scored at each step
    # A pool of the 3 most probable unselected ones cannot reach candidate 6: first 3 is
    # added from (1, 2, 3), then 5 from (1, 2, 5).
    mask, _ = greedy_round(theta, 4, score, pool=3)
    assert mask.tolist() == [1, 0, 0, 1, 1, 1, 0]
    # Enough rounded on: nothing is scored, the tau most probable are kept.
    calls.clear()
    mask, padded = greedy_round(theta, 1, score)
    assert mask.tolist() == [1, 0, 0, 0, 0, 0, 0] and padded == 0 and not calls


def test_greedy_rounding_needs_a_score_and_ends_with_exactly_tau():
    torch.manual_seed(0)
    cfg = CoLearningConfig(
        budget=4,
        w_s=5.0,
        lr=1e-2,
        logit_lr=0.2,
        max_sparsify_epochs=500,
        finetune_epochs=0,
        rounding="greedy",
    )
    with pytest.raises(ValueError, match="score"):
        CoLearner(_Only(20, prefer=[]), _loss, cfg)
    model = _Only(20, prefer=[])
    planted = 13

    def score(mask):  # the network "reads best" with candidate 13 on
        return float(-mask[planted])

    learner = CoLearner(model, _loss, cfg, score=score)
    while not learner.done:
        learner.epoch(range(2))
    res = learner.result()
    assert len(res.placement.indices) == 4 and res.padded > 0
    assert planted in res.placement.indices
    with pytest.raises(ValueError, match="rounding"):
        CoLearningConfig(budget=2, rounding="best")


def test_weight_decay_shrinks_the_network_weights_but_never_the_selection_logits():
    """AdamW at ``weight_decay`` on the task network; the logits (the placement) keep Adam's
    plain update; 0 keeps plain Adam, so runs without decay keep their numbers."""
    pts, y = _planted(0, 64)

    def trained(weight_decay: float):
        torch.manual_seed(0)
        model = _Regressor()
        cfg = CoLearningConfig(budget=3, warmup_epochs=3, seed=0, weight_decay=weight_decay)
        learner = CoLearner(model, _mse, cfg)
        for _ in range(3):  # warm-up: the logits are frozen, the network trains
            learner.epoch(_batches(pts, y, 16, learner.generator))
        return model, learner

    plain, plain_learner = trained(0.0)
    decayed, decayed_learner = trained(0.5)
    assert type(plain_learner.opt) is torch.optim.Adam
    assert type(decayed_learner.opt) is torch.optim.AdamW
    groups = decayed_learner.opt.param_groups
    assert groups[0]["weight_decay"] == 0.5 and groups[1]["weight_decay"] == 0.0
    assert all(decayed.select.logits.detach() == plain.select.logits.detach())

    def norm(model) -> float:  # squared norm of the network's weights, logits left out
        named = model.named_parameters()
        return sum(float(p.detach().norm() ** 2) for n, p in named if "logits" not in n)

    assert norm(decayed) < norm(plain)
