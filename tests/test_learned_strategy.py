"""``make_strategy("learned")``: Algorithm 1 on in-memory arrays, the baselines' interface.

The planted problem: N = 20 candidates in 2D, frames of independent Gaussian readings; the
targets (3 particles x 2 d) are tanh of the readings of sensors 2, 7 and 11 only, every other
candidate is noise. With budget 3 the only good placement is {2, 7, 11}; a random one is it
with probability 1 / C(20, 3) = 1 / 1140.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from softsense.placement import LearnedStrategy, Placement, PlacementData, make_strategy
from softsense.placement.learned_strategy import points
from softsense.sensing import Normalizer

PLANTED = (2, 7, 11)
#: Small network and few epochs: each fit takes a few seconds on one core.
SMALL = dict(epochs=10, max_sparsify_epochs=60, warmup_epochs=5, batch_size=32, hidden=(32, 32))


def planted(frames: int = 400, seed: int = 0) -> PlacementData:
    rng = np.random.default_rng(seed)
    rest = rng.uniform(0.0, 0.1, (20, 2))
    readings = rng.normal(size=(frames, 20, 4)).astype(np.float32)
    targets = np.stack([np.tanh(readings[:, s]) for s in PLANTED], axis=1)  # (frames, 3, 4)
    return PlacementData(readings, rest, "planted", targets=targets.reshape(frames, -1))


@pytest.fixture(scope="module")
def fits(tmp_path_factory):
    """Seeds 0, 1, 2 and seed 0 again, fitted in an empty working directory:
    (fitted strategies, the directory)."""
    folder = tmp_path_factory.mktemp("cwd")
    before = os.getcwd()
    os.chdir(folder)
    try:
        data = planted()
        out = []
        for seed in (0, 1, 2, 0):
            strategy = make_strategy("learned", **SMALL)
            strategy.fit(data, budget=3, seed=seed)
            out.append(strategy)
    finally:
        os.chdir(before)
    return out, folder


def test_make_strategy_learned_returns_the_class_with_its_settings():
    strategy = make_strategy("learned", epochs=7, rounding="theta")
    assert isinstance(strategy, LearnedStrategy)
    assert (strategy.epochs, strategy.rounding) == (7, "theta")
    assert strategy.settings()["epochs"] == 7 and "progress" not in strategy.settings()


def test_fit_restores_torchs_thread_count():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        make_strategy("learned", **{**SMALL, "epochs": 1, "max_sparsify_epochs": 1}).fit(
            planted(frames=40), budget=3
        )
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_learned_recovers_the_planted_sensors_for_every_seed(fits):
    # Measured: {2, 7, 11} for seeds 0, 1, 2 with greedy and with theta rounding, with and
    # without augmentation noise.
    strategies, _ = fits
    for strategy in strategies[:3]:
        p = strategy.placement_
        assert isinstance(p, Placement)
        assert p.indices == list(PLANTED) and p.budget == 3 and p.strategy == "learned"
        assert p.robot == "planted" and np.asarray(p.rest_positions).shape == (3, 2)


def test_history_and_best_epoch(fits):
    strategy = fits[0][0]
    h = strategy.history_
    assert len(h["train_loss"]) == len(h["val_error"]) == len(h["phase"])
    assert h["phase"][:5] == ["warmup"] * 5 and h["phase"][-10:] == ["finetune"] * 10
    assert "sparsify" in h["phase"]
    best = strategy.best_epoch_
    finetune = [i for i, ph in enumerate(h["phase"]) if ph == "finetune"]
    assert best == min(finetune, key=lambda i: (h["val_error"][i], i))
    assert strategy.placement_.settings["best_epoch"] == best


def test_the_fitted_model_reads_only_its_sensors(fits):
    strategy = fits[0][0]
    model = strategy.model_
    assert not model.training and model.select.fixed
    assert model.select.selected().tolist() == list(PLANTED)
    data = planted(frames=50, seed=1)
    x = points(data.readings, data.rest_positions, Normalizer.fit(data.readings))
    with torch.no_grad():
        masked = model(x)[0]
        deployed = model.deploy(x[:, list(PLANTED)])
    torch.testing.assert_close(masked, deployed, rtol=1e-5, atol=1e-6)


def test_the_same_seed_gives_the_same_placement_and_network(fits):
    strategies, _ = fits
    first, again = strategies[0], strategies[3]
    assert first.placement_ == again.placement_
    assert first.history_ == again.history_
    for k, v in first.model_.state_dict().items():
        assert torch.equal(v, again.model_.state_dict()[k]), k


def test_fit_writes_no_file(fits):
    _, folder = fits
    assert list(folder.iterdir()) == []


def test_targets_are_required_and_must_be_n_t_times_2d():
    data = planted(frames=40)
    with pytest.raises(ValueError, match="needs the training targets") as e:
        make_strategy("learned").fit(PlacementData(data.readings, data.rest_positions), 3)
    assert "\n" not in str(e.value)
    odd = PlacementData(data.readings, data.rest_positions, targets=data.targets[:, :6])
    with pytest.raises(ValueError, match=r"N_t \* 2 d values per frame .* got 6") as e:
        make_strategy("learned").fit(odd, 3)
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match=r"budget must be in \[1, N=20\]"):
        make_strategy("learned").fit(data, 21)


def test_inputs_are_those_of_a_training_run():
    """One normaliser and one points helper behind every import path: the strategy uses the
    objects the training runs' datasets and tasks use (no copy to drift apart)."""
    from softsense import sensing
    from softsense.data import torch_datasets
    from softsense.experiments.tasks import tensors
    from softsense.placement import learned_strategy
    from softsense.sensing import normalize

    assert torch_datasets.Normalizer is learned_strategy.Normalizer is sensing.Normalizer
    assert sensing.Normalizer is normalize.Normalizer
    for name in ("scaled_rest", "with_rest"):
        shared = getattr(normalize, name)
        assert getattr(tensors, name) is shared and getattr(learned_strategy, name) is shared
        assert getattr(sensing, name) is shared
    rng = np.random.default_rng(3)
    readings = rng.normal(2.0, 3.0, (30, 6, 4)).astype(np.float32)
    rest = rng.uniform(0.0, 0.2, (6, 2)).astype(np.float32)
    norm = Normalizer.fit(readings)
    x = points(readings, rest, norm)
    assert x.shape == (30, 6, 6) and x.dtype == torch.float32
    np.testing.assert_allclose(x[..., :4].numpy().reshape(-1, 4).mean(axis=0), 0, atol=1e-5)
    np.testing.assert_allclose(x[..., :4].numpy().reshape(-1, 4).std(axis=0), 1, rtol=1e-5)
    torch.testing.assert_close(x[0, :, 4:], torch.from_numpy(tensors.scaled_rest(rest)))


def test_importing_the_registry_does_not_import_torch():
    code = "import sys, softsense.placement.baselines; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def _every_method() -> list[str]:
    from softsense.placement.baselines import LAZY_STRATEGIES, STRATEGIES

    return sorted({*STRATEGIES, *LAZY_STRATEGIES})


@pytest.mark.parametrize("name", _every_method())
def test_every_method_is_one_call_on_in_memory_arrays(name, tmp_path):
    """Issue 18's interface: ``make_strategy(name, **settings).fit(data, budget, seed) ->
    Placement`` for every method, learned included, on the planted arrays (no store, no run
    folder). Every placement holds exactly the budget's sorted candidates with their rest
    positions; the two supervised methods (learned, ridge_greedy) find the planted sensors."""
    data = planted()
    budget = data.num_candidates if name == "full" else len(PLANTED)
    settings = {"learned": SMALL, "manual": {"path": tmp_path / "manual.json"}}.get(name, {})
    if name == "manual":  # what a person writes: the planted sensors, in any order
        settings["path"].write_text(
            '{"budget": 3, "indices": [11, 2, 7], "strategy": "manual"}', encoding="utf-8"
        )
    strategy = make_strategy(name, **settings)
    p = strategy.fit(data, budget, seed=1)
    assert isinstance(p, Placement) and strategy.placement_ is p
    assert p.budget == budget and p.indices == sorted(set(p.indices)) and len(p.indices) == budget
    assert p.strategy == name and p.robot == "planted"
    np.testing.assert_allclose(p.rest_positions, data.rest_positions[p.indices], rtol=1e-6)
    if name in ("learned", "ridge_greedy", "manual"):
        assert p.indices == list(PLANTED)
    assert sorted(os.listdir(tmp_path)) == (["manual.json"] if name == "manual" else [])
