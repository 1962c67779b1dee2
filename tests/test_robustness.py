"""Table IV's corruptions (issue 17, item 8): read noise scaled by each sensor's own training
std, one dead sensor read as its training mean, a +10 % std bias -- on planted read-outs whose
error is a known function of the readings, then in every finished run's metrics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from softsense.data import generate
from softsense.data.store import DatasetStore
from softsense.experiments import RunConfig
from softsense.experiments import robustness as robustness_module
from softsense.experiments.layout import read_json
from softsense.experiments.robustness import (
    DROPOUT_SENSORS,
    KEYS,
    NOISE_DRAWS,
    NOISE_LEVELS,
    dropout_sensors,
    robustness,
    sensor_statistics,
)
from softsense.experiments.tasks import TaskData
from softsense.experiments.tasks.base import LearningTask
from softsense.experiments.tasks.tensors import run_split
from softsense.experiments.train import train_run
from softsense.placement import Placement

from .run_helpers import tiny_run

DIM = 1  # 2 reading channels (strain, rate) and 1 rest coordinate per candidate


class ReadOut:
    """A planted network: the reading of channel 0 of ``sensor``; it records every call."""

    def __init__(self, sensor: int):
        self.sensor = sensor
        self.calls: list[tuple[torch.Tensor, torch.Tensor]] = []

    def __call__(self, points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        self.calls.append((points.clone(), None if mask is None else mask.clone()))
        return points[..., self.sensor, 0]


class PlantedTask(LearningTask):
    """Error = MSE of the read-out against the targets, or its signed mean (``signed``)."""

    name = "planted"

    def __init__(self, signed: bool = False):
        self.signed = signed

    def error(self, model, points, targets, mask=None) -> float:
        diff = (model(points, mask) - targets).double()
        return float(diff.mean() if self.signed else (diff**2).mean())


def _points(readings: np.ndarray) -> torch.Tensor:
    """(F, N, 2) readings -> (F, N, 3) points with rest coordinate n / 10 of candidate n."""
    rest = np.broadcast_to(
        np.arange(readings.shape[1])[None, :, None] / 10.0, (*readings.shape[:2], 1)
    )
    return torch.from_numpy(np.concatenate([readings, rest], axis=-1).astype(np.float32))


def _data(spread=(2.0, 20.0, 1.0), frames=4000, targets=None) -> TaskData:
    """Three candidates whose training readings have std ``spread`` (sensor 1 ten times sensor
    0's) and mean 1, 2, 3; the test readings have std 1 (the training std must be the scale).
    Targets: the test reading of sensor 0 (clean error 0), unless given."""
    rng = np.random.default_rng(0)
    scale = np.asarray(spread)[None, :, None]
    centre = np.arange(1.0, 4.0)[None, :, None]
    train = centre + scale * rng.standard_normal((frames, 3, 2))
    test = centre + rng.standard_normal((frames // 2, 3, 2))
    points = {"train": _points(train), "test": _points(test)}
    y = points["test"][:, 0, 0].clone() if targets is None else targets
    return TaskData(
        points, {"train": points["train"][:, 0, 0], "test": y}, train, None, None, DIM, None
    )


def test_read_noise_grows_with_its_level_and_zero_noise_is_the_clean_error():
    data = _data()
    task = PlantedTask()
    out = task.robustness(ReadOut(0), data, [0, 2], seed=3)
    assert list(out) == list(KEYS) and all(isinstance(v, float) for v in out.values())
    std0 = data.points["train"][:, 0, 0].double().std(unbiased=False).item()
    # the error is the noise's own variance: (level * the sensor's training std)^2
    for key, level in (("noise_1", 0.01), ("noise_5", 0.05), ("noise_10", 0.10)):
        assert out[key] == pytest.approx((level * std0) ** 2, rel=0.1), key
    assert 0 < out["noise_1"] < out["noise_5"] < out["noise_10"]
    # the same standard normals for every level: only the scale differs
    assert out["noise_10"] / out["noise_1"] == pytest.approx(100.0, rel=1e-4)
    # no noise: exactly the clean error, for a read-out whose clean error is not zero
    wrong = _data(targets=torch.linspace(-1.0, 1.0, 2000))
    clean = task.error(ReadOut(0), wrong.points["test"], wrong.targets["test"])
    none = robustness(task, ReadOut(0), wrong, [0, 2], seed=3, levels={"noise_0": 0.0})
    assert clean > 0.5 and none["noise_0"] == clean


def test_each_sensor_gets_noise_of_its_own_std():
    data = _data()  # sensor 1 spreads ten times as far as sensor 0 over the training split
    mean, std = sensor_statistics(data.points["train"], [0, 1], 2 * DIM)
    assert std[1, 0] / std[0, 0] == pytest.approx(10.0, rel=0.05)
    np.testing.assert_allclose(mean[:, 0], [1.0, 2.0], atol=0.5)
    task = PlantedTask()
    quiet = robustness(task, ReadOut(0), data, [0, 1], seed=0)["noise_10"]
    data.targets["test"] = data.points["test"][:, 1, 0].clone()
    lively = robustness(task, ReadOut(1), data, [0, 1], seed=0)["noise_10"]
    assert lively / quiet == pytest.approx(100.0, rel=0.1)  # 10x the noise std: 100x the MSE


def test_a_dropped_sensor_reads_its_training_mean_with_the_mask_unchanged():
    data = _data()
    model = ReadOut(0)
    out = PlantedTask().robustness(model, data, [0, 2], seed=0)
    m0 = data.points["train"][:, 0, 0].double().mean().item()
    assert abs(m0 - 1.0) < 0.1  # the planted training mean
    dead = ((m0 - data.points["test"][:, 0, 0].double()) ** 2).mean().item()
    # dropping sensor 0 costs `dead`; dropping sensor 2 (not read) costs nothing
    assert out["dropout_worst"] == pytest.approx(dead, rel=1e-5)
    assert out["dropout_mean"] == pytest.approx(dead / 2, rel=1e-5)
    original = data.points["test"]
    passes = model.calls[3 * NOISE_DRAWS : -1]  # after the noise passes, before the bias pass
    assert len(model.calls) == 3 * NOISE_DRAWS + 2 + 1 and len(passes) == 2
    for (points, _mask), j in zip(passes, (0, 2)):
        mean_j = data.points["train"][:, j, :2].double().mean(dim=0).numpy()  # its training mean
        np.testing.assert_allclose(points[:, j, :2].numpy(), np.tile(mean_j, (2000, 1)), rtol=1e-6)
        other = [k for k in range(3) if k != j]
        assert torch.equal(points[:, other], original[:, other])
    for points, mask in model.calls:  # the mask is the placement, never the dead sensor off
        assert mask.tolist() == [1.0, 0.0, 1.0]
        assert torch.equal(points[..., 2 * DIM :], original[..., 2 * DIM :])  # rest exact
        assert torch.equal(points[:, 1], original[:, 1])  # not a tau sensor: never touched


def test_a_bias_adds_ten_percent_of_each_sensors_std():
    data = _data()
    out = robustness(PlantedTask(signed=True), ReadOut(0), data, [0, 2], seed=0)
    std0 = data.points["train"][:, 0, 0].double().std(unbiased=False).item()
    assert out["bias_10"] == pytest.approx(0.10 * std0, rel=1e-4)  # signed: +, not -
    data.targets["test"] = data.points["test"][:, 1, 0].clone()
    lively = robustness(PlantedTask(signed=True), ReadOut(1), data, [1], seed=0)["bias_10"]
    assert lively == pytest.approx(10 * out["bias_10"], rel=0.05)


def test_the_draws_are_fixed_by_the_seed():
    data = _data(frames=400)
    task = PlantedTask()
    one = robustness(task, ReadOut(0), data, [0, 1, 2], seed=5)
    assert robustness(task, ReadOut(0), data, [0, 1, 2], seed=5) == one
    other = robustness(task, ReadOut(0), data, [0, 1, 2], seed=6)
    for key in ("noise_1", "noise_5", "noise_10"):
        assert other[key] != one[key], key
    for key in ("dropout_mean", "dropout_worst", "bias_10"):  # nothing drawn
        assert other[key] == one[key], key


def test_a_large_placement_drops_a_fixed_subset_of_twenty():
    assert dropout_sensors(5, seed=0).tolist() == [0, 1, 2, 3, 4]
    subset = dropout_sensors(400, seed=0)
    assert len(set(subset.tolist())) == DROPOUT_SENSORS and subset.max() < 400
    assert subset.tolist() == sorted(subset.tolist())
    assert subset.tolist() == dropout_sensors(400, seed=0).tolist()
    assert subset.tolist() != dropout_sensors(400, seed=1).tolist()
    # 25 sensors: 20 dropout passes, besides the noise and bias ones
    rng = np.random.default_rng(1)
    readings = rng.standard_normal((50, 25, 2))
    points = _points(readings)
    data = TaskData(
        {"train": points, "test": points}, {"train": points[:, 0, 0], "test": points[:, 0, 0]},
        readings, None, None, DIM, None,
    )  # fmt: skip
    model = ReadOut(0)
    robustness(PlantedTask(), model, data, list(range(25)), seed=0)
    assert len(model.calls) == 3 * NOISE_DRAWS + DROPOUT_SENSORS + 1


# ----------------------------------------------------------------------------- runs


@pytest.mark.parametrize("method", ["learned", "random", "full"])
def test_every_run_scores_the_six_corruptions(motion_store, tmp_path, method):
    metrics = train_run(tiny_run(motion_store, method), tmp_path / "run")
    stored = read_json(tmp_path / "run" / "metrics.json")["robustness"]
    assert stored == metrics["robustness"] and list(stored) == list(KEYS)
    for key, value in stored.items():
        assert isinstance(value, float) and np.isfinite(value) and value >= 0, key
    assert stored["dropout_worst"] >= stored["dropout_mean"]


@pytest.mark.parametrize("method", ["learned", "full"])
def test_no_corruption_scores_the_runs_headline_exactly(
    motion_store, tmp_path, monkeypatch, method
):
    """The placement mask and the restored readings are the run's: noise 0 is its headline."""
    monkeypatch.setattr(robustness_module, "NOISE_LEVELS", {"noise_0": 0.0, **NOISE_LEVELS})
    metrics = train_run(tiny_run(motion_store, method), tmp_path / "run")
    assert list(metrics["robustness"]) == ["noise_0", *KEYS]
    assert metrics["robustness"]["noise_0"] == metrics["test_error_at_best_val"]
    assert metrics["robustness"]["noise_10"] != metrics["test_error_at_best_val"]


def test_a_tactile_run_scores_the_six_corruptions_of_its_sequences(tmp_path):
    store = str(tmp_path / "grasp-stiffness.zarr")
    generate("grasp-stiffness", store, profile="smoke", workers=1, progress=False)
    cfg = RunConfig(
        robot="gripper2d", method="random", budget=5, seed=0, data=store,
        task="grasp-stiffness", epochs=1, warmup_epochs=1, max_sparsify_epochs=1, split_seed=0,
    )  # fmt: skip
    out = train_run(cfg, tmp_path / "run")["robustness"]
    assert list(out) == list(KEYS)
    assert all(np.isfinite(v) and v >= 0 for v in out.values())
    assert out["noise_10"] != out["noise_1"]  # MSE of log10 E: every corruption moves it


def test_a_corrupted_test_split_changes_the_scores_not_the_placement(
    motion_store, tmp_path, monkeypatch
):
    cfg = tiny_run(motion_store, "learned")
    clean = train_run(cfg, tmp_path / "clean")
    items = run_split(cfg).items["test"]
    original = DatasetStore.load_verified

    def load_verified(self):  # the test split's readings read ten times too large, plus 1
        fields = dict(original(self))
        readings = fields["readings"].copy()
        readings[items] = 10 * readings[items] + 1
        fields["readings"] = readings
        return fields

    monkeypatch.setattr(DatasetStore, "load_verified", load_verified)
    bad = train_run(cfg, tmp_path / "bad")
    for key in KEYS:
        assert bad["robustness"][key] != clean["robustness"][key], key
    placement = Placement.load(tmp_path / "bad" / "placement.json").indices
    assert placement == Placement.load(tmp_path / "clean" / "placement.json").indices
    assert bad["best_epoch"] == clean["best_epoch"]
    assert bad["best_val_error"] == clean["best_val_error"]
