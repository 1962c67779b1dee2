"""A saved network keeps its placement (the selection's fixed flag is in its state dict), and
`load_run_model` gives a finished run's network as the run scored it (issue 18, item 4)."""

from __future__ import annotations

import io
import json
import shutil

import numpy as np
import pytest
import torch

from softsense.data import open_dataset
from softsense.experiments import RunConfig, load_run_model
from softsense.experiments.export import load_observer
from softsense.experiments.run_model import RunFolderError
from softsense.experiments.tasks import make_task
from softsense.experiments.train import train_run
from softsense.models import ProprioceptionVAE, drawing_from, seeded

FLAG = "psfe.select._extra_state"


def _net(seed: int) -> ProprioceptionVAE:
    with drawing_from(seeded(seed)):
        return ProprioceptionVAE(12, 5, 2, latent=4, encoder_hidden=(8,), features=8)


def _fixed_net() -> tuple[ProprioceptionVAE, torch.Tensor]:
    """A network whose selection is fixed to 3 sensors that ``round(theta)`` would not pick:
    theta is 0.95 everywhere, so the rounded mask is every candidate."""
    net = _net(0)
    mask = torch.zeros(12)
    mask[[2, 7, 9]] = 1.0
    net.select.fix(mask)
    return net.eval(), mask


def _saved(state: dict) -> dict:
    """``state`` through torch.save and torch.load(weights_only=True), as model.pt is."""
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


def _points(frames: int = 6) -> torch.Tensor:
    return torch.randn(frames, 12, 6, generator=torch.Generator().manual_seed(1))


def test_a_fixed_selection_survives_save_and_weights_only_load():
    net, mask = _fixed_net()
    fresh = _net(1)  # other weights, not fixed
    fresh.load_state_dict(_saved(net.state_dict()))
    fresh.eval()
    assert fresh.select.fixed and not fresh.select.logits.requires_grad
    assert fresh.select.selected().tolist() == [2, 7, 9]
    torch.testing.assert_close(fresh.select.fixed_mask, mask)
    with torch.no_grad():
        torch.testing.assert_close(fresh(_points())[0], net(_points())[0], rtol=0, atol=0)


def test_an_unfixed_state_loads_unfixed_and_trainable():
    net, _ = _fixed_net()
    net.load_state_dict(_saved(_net(1).state_dict()))  # a fresh, never fixed layer's state
    assert not net.select.fixed and net.select.logits.requires_grad
    assert net.select.selected().tolist() == list(range(12))  # round(theta): all on


def test_an_old_state_dict_without_the_flag_still_loads():
    net, _ = _fixed_net()
    old = {k: v for k, v in _saved(net.state_dict()).items() if not k.endswith("_extra_state")}
    assert FLAG in net.state_dict() and FLAG not in old
    fresh = _net(1)
    fresh.load_state_dict(old)  # strict: the missing flag is inferred, not an error
    assert fresh.select.fixed and fresh.select.selected().tolist() == [2, 7, 9]
    unfixed = {k: v for k, v in _net(2).state_dict().items() if not k.endswith("_extra_state")}
    fresh.load_state_dict(unfixed)  # zero fixed_mask: written by a layer never fixed
    assert not fresh.select.fixed and fresh.select.logits.requires_grad


# ----------------------------------------------------------------------------- a finished run


def _cfg(data: str) -> RunConfig:
    return RunConfig(
        robot="biped2d", method="learned", budget=3, seed=0, data=data, epochs=4,
        warmup_epochs=1, max_sparsify_epochs=3, batch_size=4, logit_lr=0.05,
    )  # fmt: skip


@pytest.fixture(scope="module")
def finished(motion_store, tmp_path_factory):
    folder = tmp_path_factory.mktemp("run") / "seed0"
    cfg = _cfg(motion_store)
    return cfg, folder, train_run(cfg, folder)


@pytest.fixture(scope="module")
def test_split(finished):
    """The run's test split as `_finish` scored it, and the raw (frames, N, 2 d) readings of
    the same frames, in the same order."""
    cfg, _, _ = finished
    task = make_task(cfg.task)
    data = task.load_test(cfg, task.load(cfg))
    raw = np.asarray(open_dataset(cfg.data).load("readings"), np.float32)
    raw = raw[data.split.items["test"]].reshape(-1, *raw.shape[2:])
    assert len(raw) == len(data.targets["test"])
    return task, data, raw


def test_a_loaded_run_reproduces_its_recorded_test_error(finished, test_split):
    _, folder, metrics = finished
    task, data, raw = test_split
    run = load_run_model(folder)
    assert not run.network.training and run.network.select.fixed
    assert run.network.select.selected().tolist() == run.placement.indices
    want = metrics["test_error_at_best_val"]
    got = task.error(run.network, data.points["test"], data.targets["test"])
    assert got == pytest.approx(want, rel=1e-5)
    # The same error from the raw readings through `predict` (normalisation attached).
    state = run.predict(raw)
    assert state.shape == tuple(data.targets["test"].shape)
    normalised = run.target_norm(state)
    assert float(((normalised - data.targets["test"].numpy()) ** 2).mean()) == pytest.approx(
        want, rel=1e-5
    )
    # A network rebuilt by hand (model.json + load_state_dict, nothing else) is that network:
    # before the flag was stored, it selected round(theta) and missed the error.
    spec = json.loads((folder / "model.json").read_text())
    spec.pop("task")
    by_hand = ProprioceptionVAE(**spec)
    by_hand.load_state_dict(torch.load(folder / "model.pt", weights_only=True))
    got = task.error(by_hand, data.points["test"], data.targets["test"])
    assert got == pytest.approx(want, rel=1e-5)


def test_predict_reads_the_placed_sensors_alone_as_it_reads_all(finished, test_split):
    _, folder, _ = finished
    _, _, raw = test_split
    run = load_run_model(folder)
    every = run.predict(raw)
    placed = run.predict(raw[:, run.indices])
    np.testing.assert_allclose(placed, every, rtol=1e-6, atol=1e-7)
    with torch.no_grad():  # the deployed observer is built from the same pieces
        observer = load_observer(folder)(torch.from_numpy(raw[:, run.indices]))
    np.testing.assert_allclose(observer.numpy(), every, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match=r"readings must be \(frames, 32, 4\)"):
        run.predict(raw[:, :5])


def test_a_placement_that_disagrees_with_the_network_is_one_line(finished, tmp_path):
    _, folder, _ = finished
    other = tmp_path / "run"
    shutil.copytree(folder, other)
    placement = json.loads((other / "placement.json").read_text())
    chosen = placement["indices"]
    wrong = [i for i in range(32) if i not in chosen][:3]
    (other / "placement.json").write_text(json.dumps({**placement, "indices": wrong}))
    with pytest.raises(RunFolderError) as err:
        load_run_model(other)
    message = str(err.value)
    assert "\n" not in message
    assert str(other / "placement.json") in message and str(other / "model.pt") in message
    assert str(wrong) in message and str(sorted(chosen)) in message
