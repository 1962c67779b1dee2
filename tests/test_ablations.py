"""The ablations of Algorithm 1 as placement methods (issue 17, item 4): ``learned_theta``,
``greedy_only`` and ``learned_retrain`` -- exactly tau sensors, what each one is (theta
rounding; random masks and greedy selection with W untouched; Algorithm 1's placement on the
fresh network, trained as a fixed placement), resume, settings checks and the CLI's list."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from torch import nn

from softsense.cli import main
from softsense.experiments import RunConfig
from softsense.experiments.layout import read_json
from softsense.experiments.train import train_run
from softsense.models import SparseSensorSelection
from softsense.placement import CoLearner, CoLearningConfig, Placement
from softsense.placement.ablations import RandomMaskLearner, RetrainLearner, random_mask
from softsense.placement.methods import (
    ABLATIONS,
    GREEDY_ONLY,
    LEARNED,
    LEARNED_RETRAIN,
    LEARNED_THETA,
    METHODS,
    make_method,
)

TAU = 3


def _cfg(data: str, method: str, **kw) -> RunConfig:
    # Measured on the smoke biped: phase 1 runs its 6 epochs and rounds no sensor on, so all
    # tau are added -- greedily ([6, 7, 25]) or by theta ([11, 12, 13]): the rounding matters.
    base = dict(
        epochs=2, warmup_epochs=1, max_sparsify_epochs=6, batch_size=4, logit_lr=0.3, w_s=5.0
    )
    base.update(kw)
    return RunConfig(robot="biped2d", method=method, budget=TAU, seed=0, data=data, **base)


@pytest.fixture(scope="module")
def runs(motion_store, tmp_path_factory):
    """Finished runs of the smoke setting: name -> (metrics, placement, curves, folder)."""
    root = tmp_path_factory.mktemp("runs")
    out = {}

    def run(name: str, cfg: RunConfig):
        metrics = train_run(cfg, root / name)
        placement = Placement.load(root / name / "placement.json")
        out[name] = (metrics, placement, read_json(root / name / "curves.json"), root / name)

    for method in (LEARNED, *ABLATIONS):
        run(method, _cfg(motion_store, method))
    run("learned-theta-rounding", _cfg(motion_store, LEARNED, rounding="theta"))
    manual = root / "learned-placement.json"
    shutil.copy(root / LEARNED / "placement.json", manual)
    run("manual-of-learned", _cfg(motion_store, "manual", manual=str(manual)))
    return out


def _same_numbers(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for key in a:
        if key != "wall_s":
            assert a[key] == b[key], key


@pytest.mark.parametrize("method", [LEARNED, *ABLATIONS])
def test_every_learned_like_method_ends_with_exactly_tau_and_counts_what_phase1_placed(
    runs, motion_store, method
):
    metrics, placement, curves, _ = runs[method]
    assert len(placement.indices) == len(set(placement.indices)) == TAU
    assert placement.strategy == method
    assert metrics["phase1_rounded"] + metrics["padded"] == TAU
    cfg = _cfg(motion_store, method)
    phase = np.asarray(curves["phase"])
    if method == GREEDY_ONLY:  # greedy chose every sensor, after the phase 0 + 1 budget
        assert metrics["phase1_rounded"] == 0 and metrics["padded"] == TAU
        assert metrics["random_mask_epochs"] == 1 + 6
        assert metrics["epochs"] == cfg.fixed_epochs  # a fixed placement's length
        assert (phase == 0).sum() == 7 and (phase == 2).sum() == cfg.epochs
        assert "random masks" in placement.settings["training"]
    elif method == LEARNED_RETRAIN:  # Algorithm 1 to its rounding, then the fixed rule
        assert metrics["retrain_epochs"] == cfg.fixed_epochs
        assert (phase == 2).sum() == cfg.fixed_epochs
        assert metrics["epochs"] == 1 + metrics["phase1_epochs"] + cfg.fixed_epochs
        assert metrics["best_epoch"] >= 1 + metrics["phase1_epochs"]  # only retraining scored
        assert placement.settings["retrain_epochs"] == cfg.fixed_epochs
        assert placement.settings["algorithm1"]["finetune_epochs"] == cfg.epochs
    else:
        assert (phase == 2).sum() == cfg.epochs
        assert placement.settings["rounding"] == ("theta" if method == LEARNED_THETA else "greedy")


def test_learned_theta_is_learned_with_theta_rounding(runs):
    metrics, placement, curves, folder = runs[LEARNED_THETA]
    ref_metrics, ref_placement, ref_curves, ref_folder = runs["learned-theta-rounding"]
    assert placement.indices == ref_placement.indices
    _same_numbers(metrics, ref_metrics)
    assert curves == ref_curves
    np.testing.assert_array_equal(np.load(folder / "theta.npy"), np.load(ref_folder / "theta.npy"))
    # the run asked for greedy rounding, and greedy would have chosen other sensors here
    assert _cfg("x", LEARNED_THETA).rounding == "greedy"
    assert metrics["padded"] == TAU and runs[LEARNED][1].indices != placement.indices


def test_learned_retrain_keeps_learneds_placement_and_trains_it_as_a_fixed_placement(runs):
    metrics, placement, curves, _ = runs[LEARNED_RETRAIN]
    learned_metrics, learned_placement, learned_curves, _ = runs[LEARNED]
    assert placement.indices == learned_placement.indices
    for key in ("converged", "phase1_epochs", "phase1_rounded", "padded"):
        assert metrics[key] == learned_metrics[key], key
    k = 1 + metrics["phase1_epochs"]  # Algorithm 1's epochs: the same training as learned's
    assert curves["train_loss"][:k] == learned_curves["train_loss"][:k]
    # The retraining is the fresh network trained on that placement as a manual file would
    # be: the same numbers epoch for epoch, and the same headline.
    manual_metrics, _, manual_curves, _ = runs["manual-of-learned"]
    assert set(curves) == set(manual_curves)
    for key in set(curves) - {"phase"}:
        assert curves[key][k:] == manual_curves[key], key
    shifted = {"best_epoch", "model_epoch", "epochs"}  # counted from the run's first epoch
    common = (set(metrics) & set(manual_metrics)) - shifted - {"wall_s"}
    assert {"test_error_at_best_val", "best_val_error", "contributions"} <= common
    for key in common:
        assert metrics[key] == manual_metrics[key], key
    for key in shifted:
        assert metrics[key] == manual_metrics[key] + k, key


# ----------------------------------------------------------------------------- learners


class _Net(nn.Module):
    """A reader of a (B, N) signal through a selection layer: y = w . (x * mask) + b."""

    def __init__(self, n: int, seed: int = 0) -> None:
        super().__init__()
        torch.manual_seed(seed)
        self.select = SparseSensorSelection(n, "straight_through", init_logit=3.0)
        self.read = nn.Linear(n, 1)

    def forward(self, x, mask=None):
        m = self.select() if mask is None else mask
        return self.read(x * m).squeeze(-1)


def _data(n: int = 12, frames: int = 64):
    g = torch.Generator().manual_seed(5)
    x = torch.randn(frames, n, generator=g)
    return x, x[:, 2] - 2 * x[:, 7] + x[:, 9]


def _loss(model, batch):
    x, y = batch
    return ((model(x) - y) ** 2).mean()


def _batches(learner, x, y, size=16):
    perm = torch.randperm(len(x), generator=learner.generator)
    return [(x[perm[i : i + size]], y[perm[i : i + size]]) for i in range(0, len(x), size)]


def _score(model, x, y):
    def score(mask):
        model.eval()
        with torch.no_grad():
            return float(((model(x, mask) - y) ** 2).mean())

    return score


_CONFIG = CoLearningConfig(
    budget=TAU, lr=5e-2, logit_lr=0.1, w_s=2.0, warmup_epochs=2, max_sparsify_epochs=5,
    finetune_epochs=3, seed=3, rounding="greedy",
)  # fmt: skip


def _learner(method: str, seed: int = 0):
    x, y = _data()
    model = _Net(12, seed)
    learner = make_method(method).learner(model, _loss, _CONFIG, None, 3, _score(model, x, y))
    return learner, x, y


def _finish(learner, x, y, until=None) -> list[str]:
    phases = []
    while not learner.done and (until is None or learner.phase != until):
        phases.append(learner.phase)
        learner.epoch(_batches(learner, x, y))
    return phases


def test_greedy_only_trains_no_logits_reads_random_masks_and_selects_greedily():
    x, y = _data()
    model = _Net(12)
    initial_logits = model.select.logits.detach().clone()
    masks = []

    def recording_loss(model, batch):
        masks.append((model.select.fixed, model.select.fixed_mask.clone()))
        return _loss(model, batch)

    learner = make_method(GREEDY_ONLY).learner(
        model, recording_loss, _CONFIG, None, 3, _score(model, x, y)
    )
    assert isinstance(learner, RandomMaskLearner)
    phases = _finish(learner, x, y)
    assert phases == ["warmup"] * 7 + ["finetune"] * 3  # the phase 0 + 1 budget, then phase 2
    random = [m for fixed, m in masks[: 7 * 4]]
    assert all(fixed for fixed, _ in masks)  # every minibatch read a hard mask
    assert all(int(m.sum()) >= TAU for m in random)
    assert len({tuple(m.tolist()) for m in random}) >= 2  # fresh ones, not one mask
    assert torch.equal(model.select.logits.detach(), initial_logits)  # W never trained
    placement = learner.placement()
    assert len(placement.indices) == TAU
    # y reads candidates 2, 7 and 9: the greedy selection from the empty set finds them
    assert placement.indices == [2, 7, 9]
    assert learner.phase1_rounded == 0 and learner.padded == TAU
    for _, m in masks[7 * 4 :]:  # fine-tuning reads the selection
        assert torch.equal(m, model.select.fixed_mask)


def test_random_masks_have_sizes_from_tau_to_n_more_of_them_small():
    g = torch.Generator().manual_seed(0)
    sizes = np.array([int(random_mask(400, 5, g).sum()) for _ in range(2000)])
    assert sizes.min() >= 5 and sizes.max() <= 400
    # log-uniform on [5, 401): P(k <= 20) = log(21/5)/log(401/5) = 0.33; uniform: 0.04
    assert 0.25 < (sizes <= 20).mean() < 0.41
    assert (sizes > 200).mean() > 0.1


def test_learned_retrain_finds_learneds_placement_and_restarts_from_the_fresh_network():
    learner, x, y = _learner(LEARNED_RETRAIN)
    assert isinstance(learner, RetrainLearner)
    fresh = {k: v.clone() for k, v in _Net(12).state_dict().items()}
    phases = _finish(learner, x, y, until="finetune")
    assert phases == ["warmup"] * 2 + ["sparsify"] * learner.phase1_epochs
    # the network now is the fresh one, the generator and the optimiser start over
    state = learner.model.state_dict()
    for name, value in fresh.items():
        if name not in ("select.fixed_mask", "select._extra_state"):  # the placement (fixed)
            assert torch.equal(state[name], value), name
    assert torch.equal(learner.generator.get_state(), torch.Generator().manual_seed(3).get_state())
    assert not learner.opt.state
    # ... and the placement is the one Algorithm 1 (learned, same seed) fixes
    plain, x, y = _learner(LEARNED)
    assert isinstance(plain, CoLearner) and not isinstance(plain, RetrainLearner)
    _finish(plain, x, y, until="finetune")
    assert learner.placement().indices == plain.placement().indices
    assert learner.phase1_epochs == plain.phase1_epochs and learner.padded == plain.padded
    assert _finish(learner, x, y) == ["finetune"] * _CONFIG.max_epochs  # the fixed rule


@pytest.mark.parametrize("method", ABLATIONS)
@pytest.mark.parametrize("stop", [1, 5, 9])  # in phase 0, in phase 1 / random masks, later
def test_a_learner_resumed_from_its_state_dict_ends_as_an_uninterrupted_one(method, stop):
    whole, x, y = _learner(method)
    _finish(whole, x, y)
    part, x, y = _learner(method)
    for _ in range(stop):
        if not part.done:
            part.epoch(_batches(part, x, y))
    state = part.state_dict()
    resumed, x, y = _learner(method, seed=1)  # another network: all must come from the state
    resumed.load_state_dict(state)
    _finish(resumed, x, y)
    assert whole.placement().indices == resumed.placement().indices
    assert whole.losses == resumed.losses and whole.phases == resumed.phases
    np.testing.assert_array_equal(np.stack(whole.thetas), np.stack(resumed.thetas))
    for name, value in whole.model.state_dict().items():
        assert torch.equal(resumed.model.state_dict()[name], value), name


# ----------------------------------------------------------------------------- runs, config


@pytest.mark.parametrize(
    ("method", "stop"),
    [
        (LEARNED_THETA, 3),
        (GREEDY_ONLY, 3),
        (GREEDY_ONLY, 8),
        (LEARNED_RETRAIN, 3),
        (LEARNED_RETRAIN, 7),
    ],
)
def test_an_interrupted_run_resumes_to_the_numbers_of_an_uninterrupted_one(
    runs, motion_store, tmp_path, method, stop
):
    whole_metrics, whole_placement, whole_curves, whole_folder = runs[method]
    cfg = _cfg(motion_store, method)
    assert train_run(cfg, tmp_path / "part", stop_after=stop) is None
    assert (tmp_path / "part" / "checkpoint.pt").exists()
    _same_numbers(train_run(cfg, tmp_path / "part"), whole_metrics)
    assert read_json(tmp_path / "part" / "curves.json") == whole_curves
    assert Placement.load(tmp_path / "part" / "placement.json").indices == whole_placement.indices
    net, whole_net = (torch.load(f / "model.pt") for f in (tmp_path / "part", whole_folder))
    for name, value in whole_net.items():
        torch.testing.assert_close(net[name], value, rtol=0, atol=0)


def test_every_method_that_fine_tunes_needs_epochs(motion_store):
    for method in (LEARNED, LEARNED_THETA, GREEDY_ONLY):
        assert make_method(method).fine_tunes
        with pytest.raises(ValueError, match=f"epochs must be >= 1 for the {method} method"):
            _cfg(motion_store, method, epochs=0)
    # scored on a fixed placement's training: warmup + max_sparsify + epochs is enough
    for method in (LEARNED_RETRAIN, "random"):
        assert not make_method(method).fine_tunes
        assert _cfg(motion_store, method, epochs=0).fixed_epochs == 7


def test_the_registry_and_experiment_help_list_the_ablations(capsys):
    assert set(ABLATIONS) <= set(METHODS)
    for name in ABLATIONS:
        assert make_method(name).name == name and make_method(name).budget(3, 10) == 3
    assert [make_method(m).fixed_length for m in (LEARNED, *ABLATIONS, "qr")] == [
        False, False, True, False, True,
    ]  # fmt: skip
    assert main(["experiment", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    for name in ABLATIONS:
        assert name in out, name
