"""Deployment (issue 6): the tau-sensor observer of a finished run, and its ONNX export.

The deployed observer reads only the tau placed sensors' raw readings; it must agree with the
masked training model (all N candidates, mask from the placement) mapped back to m and m/s, and
ONNX Runtime must agree with PyTorch.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from softsense.cli import main
from softsense.data import generate, open_dataset
from softsense.experiments.config import RunConfig
from softsense.experiments.export import (
    RunFolderError,
    export,
    export_onnx,
    load_observer,
)
from softsense.experiments.train import train_run
from softsense.models import DeployedObserver, ProprioceptionVAE
from softsense.placement import Placement

ort = pytest.importorskip("onnxruntime")

BUDGET = 3


@pytest.fixture(scope="module")
def store_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "biped2d-motion-smoke.zarr"
    generate("motion", str(path), profile="smoke", robot="biped2d", workers=1, progress=False)
    return path


@pytest.fixture(scope="module")
def run(store_path, tmp_path_factory):
    folder = tmp_path_factory.mktemp("run") / "seed0"
    cfg = RunConfig(
        robot="biped2d", method="random", budget=BUDGET, seed=0, data=str(store_path), epochs=1,
        warmup_epochs=0, max_sparsify_epochs=1,
    )  # fmt: skip
    train_run(cfg, folder)
    return folder


@pytest.fixture(scope="module")
def raw_readings(store_path) -> np.ndarray:
    """(F, N, 2 d) raw (unnormalised) readings of every candidate, every stored frame."""
    readings = np.asarray(open_dataset(str(store_path)).load("readings"), np.float32)
    return readings.reshape(-1, *readings.shape[-2:])


@pytest.fixture(scope="module")
def exported(run, tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    return out, export_onnx(run, out)


def masked_model_state(run, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The training model on all N candidates with the placement's mask, independently of
    `DeployedObserver`: ``(state (F, N_t, 2 d) in m and m/s, latent mean (F, latent))``."""
    norm = np.load(run / "normalization.npz")
    spec = json.loads((run / "model.json").read_text())
    spec.pop("task", None)
    model = ProprioceptionVAE(**spec)
    model.load_state_dict(torch.load(run / "model.pt", weights_only=True))
    model.eval()
    n = raw.shape[1]
    placement = Placement.load(run / "placement.json")
    readings = ((raw - norm["reading_mean"]) / norm["reading_std"]).astype(np.float32)
    rest = np.broadcast_to(norm["rest_scaled"], (len(raw), *norm["rest_scaled"].shape))
    points = torch.from_numpy(np.concatenate([readings, rest], axis=-1).astype(np.float32))
    # A mask that requires grad takes the masked-mean path over all N points (the one that
    # trains), not the shortcut through the selected rows.
    mask = torch.from_numpy(placement.mask(n)).requires_grad_(True)
    recon, mean, _ = model(points, mask)
    recon = recon.detach().numpy() * norm["target_std"] + norm["target_mean"]
    return recon, mean.detach().numpy()


def test_observer_reads_tau_sensors_and_matches_masked_model(run, raw_readings):
    observer = load_observer(run, outputs=("state", "latent"))
    placement = Placement.load(run / "placement.json")
    assert isinstance(observer, DeployedObserver)
    assert observer.indices == placement.indices and len(observer.indices) == BUDGET
    d = observer.dim
    want_state, want_latent = masked_model_state(run, raw_readings)
    with torch.no_grad():
        state, latent = observer(torch.from_numpy(raw_readings[:, placement.indices]))
    assert state.shape == (len(raw_readings), observer.num_targets, 2 * d)
    assert latent.shape == (len(raw_readings), observer.latent)
    np.testing.assert_allclose(state.numpy(), want_state, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(latent.numpy(), want_latent, rtol=1e-5, atol=1e-5)
    # Physical units: positions relative to the centre of mass average ~0 over particles and
    # lie within the robot's size, not in normalised units.
    rest = np.asarray(json.loads((run / "placement.json").read_text())["rest_positions"])
    assert np.abs(state.numpy()[..., :d]).max() < 2 * np.ptp(rest, axis=0).max() + 0.5
    # The masked model ignores the other candidates: garbage there changes nothing, and the
    # deployed observer cannot even receive it.
    garbage = raw_readings.copy()
    others = np.setdiff1d(np.arange(raw_readings.shape[1]), placement.indices)
    garbage[:, others] = 1e3 * np.random.default_rng(0).standard_normal(garbage[:, others].shape)
    np.testing.assert_allclose(masked_model_state(run, garbage)[0], want_state, rtol=1e-5)
    # A different reading on a placed sensor does change the output (the test can fail).
    moved = raw_readings[:, placement.indices].copy()
    moved[:, 0] += 10 * observer.reading_std.numpy()
    with torch.no_grad():
        assert not torch.allclose(observer(torch.from_numpy(moved))[0], state)
    # One output alone comes back as a tensor.
    with torch.no_grad():
        only = load_observer(run)(torch.from_numpy(raw_readings[:2, placement.indices]))
    assert isinstance(only, torch.Tensor)
    np.testing.assert_allclose(only.numpy(), state[:2].numpy(), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("batch", [1, 7])
def test_onnxruntime_matches_pytorch(run, exported, raw_readings, batch):
    out, info = exported
    placement = Placement.load(run / "placement.json")
    session = ort.InferenceSession(str(out / "observer.onnx"), providers=["CPUExecutionProvider"])
    (inp,) = session.get_inputs()
    assert inp.name == "readings"
    assert inp.shape[1:] == [BUDGET, 4]  # tau rows: no input slot for unselected sensors
    assert not isinstance(inp.shape[0], int)  # dynamic batch axis
    assert [o.name for o in session.get_outputs()] == ["state", "latent"]
    x = raw_readings[:batch, placement.indices]
    state, latent = session.run(None, {"readings": x})
    with torch.no_grad():
        want_state, want_latent = load_observer(run, ("state", "latent"))(torch.from_numpy(x))
    assert state.shape == tuple(want_state.shape) and latent.shape == tuple(want_latent.shape)
    np.testing.assert_allclose(state, want_state.numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(latent, want_latent.numpy(), rtol=1e-5, atol=1e-5)
    assert info["verification"]["max_abs_difference_onnxruntime_vs_torch"] < 1e-5


def test_export_writes_placement_and_description(run, exported):
    out, info = exported
    assert (out / "placement.json").read_text() == (run / "placement.json").read_text()
    desc = json.loads((out / "observer.json").read_text())
    assert desc == json.loads(json.dumps(info))
    placement = Placement.load(run / "placement.json")
    (inp,) = desc["inputs"]
    assert inp["shape"] == ["batch", BUDGET, 4]
    assert inp["channels"] == ["strain_xx", "strain_yy", "rate_xx", "rate_yy"]
    assert inp["sensor_indices"] == placement.indices
    assert inp["sensor_rest_positions_m"] == placement.rest_positions
    state = desc["outputs"][0]
    assert state["name"] == "state" and state["units"] == ["m", "m", "m/s", "m/s"]
    assert state["channels"] == ["x", "y", "vx", "vy"]
    assert desc["outputs"][1]["shape"] == ["batch", 8]
    assert desc["exporter"] in ("dynamo", "legacy")


def test_cli_export(run, tmp_path, capsys):
    out = tmp_path / "deployed"
    assert main(["export", str(run), "--format", "onnx", "--out", str(out)]) == 0
    for name in ("observer.onnx", "placement.json", "observer.json"):
        assert (out / name).is_file(), name
    assert "observer.onnx" in capsys.readouterr().out
    assert main(["export", str(run), "--format", "tflite", "--out", str(out)]) == 2
    assert "unsupported export format 'tflite'" in capsys.readouterr().err


def test_cli_export_default_out(run, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    assert main(["export", str(copy), "--format", "onnx"]) == 0
    assert (copy / "export" / "observer.onnx").is_file()


def test_unknown_format_is_a_value_error(run, tmp_path):
    with pytest.raises(ValueError, match="unsupported export format 'torchscript'"):
        export(run, "torchscript", tmp_path)


def test_non_proprioception_run_is_refused(run, tmp_path):
    other = tmp_path / "grasp"
    shutil.copytree(run, other)
    spec = json.loads((other / "model.json").read_text())
    (other / "model.json").write_text(json.dumps({**spec, "task": "grasp-shape"}))
    with pytest.raises(RunFolderError, match="'grasp-shape' run"):
        load_observer(other)


def test_missing_and_unfinished_runs(run, tmp_path, capsys):
    with pytest.raises(RunFolderError, match="does not exist"):
        load_observer(tmp_path / "nowhere")
    unfinished = tmp_path / "unfinished"
    shutil.copytree(run, unfinished)
    (unfinished / "done").unlink()
    with pytest.raises(RunFolderError, match="run not finished"):
        load_observer(unfinished)
    assert main(["export", str(unfinished)]) == 2
    assert "run not finished" in capsys.readouterr().err
    assert not (unfinished / "export").exists()
    for name in ("model.pt", "normalization.npz", "placement.json", "model.json"):
        broken = tmp_path / f"no-{name}"
        shutil.copytree(run, broken)
        (broken / name).unlink()
        with pytest.raises(RunFolderError, match=f"lacks {name}"):
            load_observer(broken)


def test_legacy_exporter_agrees(run, tmp_path, raw_readings):
    info = export_onnx(run, tmp_path, outputs=("latent",), exporter="legacy")
    assert info["exporter"] == "legacy" and [o["name"] for o in info["outputs"]] == ["latent"]
    session = ort.InferenceSession(str(tmp_path / "observer.onnx"))
    x = raw_readings[:5, info["inputs"][0]["sensor_indices"]]
    (latent,) = session.run(None, {"readings": x})
    with torch.no_grad():
        want = load_observer(run, ("latent",))(torch.from_numpy(x))
    np.testing.assert_allclose(latent, want.numpy(), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="exporter must be one of"):
        export_onnx(run, tmp_path, exporter="jit")
