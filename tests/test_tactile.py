"""Tactile tasks: the PSFE + LSTM model, shape classification and stiffness regression runs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from softsense.data import generate
from softsense.data.grasp import PROFILES
from softsense.experiments import GridConfig, RunConfig, plan_runs
from softsense.experiments.layout import read_json
from softsense.experiments.tasks import make_task
from softsense.experiments.train import train_run
from softsense.models import TactileLSTM


def test_tactile_model_deployed_equals_masked_and_reads_every_frame():
    torch.manual_seed(0)
    model = TactileLSTM(num_candidates=20, dim=2, outputs=4)
    chosen = torch.tensor([1, 4, 13])
    mask = torch.zeros(20)
    mask[chosen] = 1.0
    model.select.fix(mask)
    model.eval()
    pts = torch.randn(3, 6, 20, 6)  # 3 grasps x 6 frames
    out = model(pts)
    assert out.shape == (3, 4)
    torch.testing.assert_close(model.deploy(pts[:, :, chosen]), out, rtol=1e-5, atol=1e-6)
    later = pts.clone()
    later[:, 2, chosen] += 1.0  # an earlier frame changes the prediction: the LSTM reads it
    assert not torch.allclose(model(later), out)
    assert TactileLSTM(20, 2, outputs=1)(pts).shape == (3,)


@pytest.fixture(scope="module")
def grasp_stores(tmp_path_factory):
    base = tmp_path_factory.mktemp("grasp")
    paths = {}
    for kind in ("grasp-shape", "grasp-stiffness"):
        paths[kind] = str(base / f"{kind}.zarr")
        generate(kind, paths[kind], profile="smoke", workers=1, progress=False)
    return paths


@pytest.mark.parametrize("method", ["learned", "random"])
def test_shape_classification_run(grasp_stores, tmp_path, method):
    cfg = RunConfig(
        robot="gripper2d", method=method, budget=5, seed=0, data=grasp_stores["grasp-shape"],
        task="grasp-shape", epochs=3, warmup_epochs=1, max_sparsify_epochs=2,
    )  # fmt: skip
    assert cfg.lr == 5e-4 and cfg.batch_size == 8 and cfg.w_s == 0.01  # the paper's settings
    metrics = train_run(cfg, tmp_path / "run")
    confusion = np.array(metrics["confusion"])
    test_size = confusion.sum()
    assert confusion.shape == (4, 4) and test_size >= 1
    errors = test_size - np.trace(confusion)
    # The confusion matrix is the kept (best-validation) network's: its headline error rate.
    assert metrics["model_epoch"] == metrics["best_epoch"]
    assert metrics["test_error_at_best_val"] == pytest.approx(errors / test_size)
    pred = np.load(tmp_path / "run" / "predictions.npz")
    assert len(pred["truth"]) == test_size
    assert read_json(tmp_path / "run" / "model.json")["outputs"] == 4


def test_frame_stride_keeps_every_kth_frame_ending_with_the_last(grasp_stores):
    # per-channel scaling: its statistics do not depend on the frames kept
    base = dict(
        robot="gripper2d", method="random", budget=5, seed=0, task="grasp-shape",
        reading_scale="channel",
    )  # fmt: skip
    cfg = RunConfig(**base, data=grasp_stores["grasp-shape"])
    task = make_task(cfg.task)
    full = task.load_test(cfg, task.load(cfg))
    cfg_strided = RunConfig(**base, data=cfg.data, frame_stride=3)
    strided = task.load_test(cfg_strided, task.load(cfg_strided))
    for split in ("train", "test"):
        a, b = full.points[split], strided.points[split]
        frames = a.shape[1]
        kept = list(range(frames - 1, -1, -3))[::-1]  # ..., T - 7, T - 4, T - 1
        assert b.shape[1] == len(kept) < frames
        torch.testing.assert_close(b, a[:, kept])
    assert strided.readings_train.shape[0] == len(kept) * len(strided.points["train"])
    with pytest.raises(ValueError, match="tactile"):
        RunConfig(robot="arm2d", method="random", budget=5, seed=0, data="x", frame_stride=2)


def test_per_sensor_scaling_standardises_each_candidate_with_training_statistics(grasp_stores):
    base = dict(robot="gripper2d", method="random", budget=5, seed=0, task="grasp-stiffness")
    cfg = RunConfig(**base, data=grasp_stores["grasp-stiffness"])
    assert cfg.reading_scale == "sensor"  # the tactile tasks' default
    task = make_task(cfg.task)
    by_sensor = task.load_test(cfg, task.load(cfg))
    cfg_channel = RunConfig(**base, data=cfg.data, reading_scale="channel")
    by_channel = task.load_test(cfg_channel, task.load(cfg_channel))
    c = 4  # strain and strain rate, 2D
    train = by_sensor.points["train"][..., :c]
    torch.testing.assert_close(
        train.mean(dim=(0, 1)), torch.zeros(train.shape[2:]), atol=1e-5, rtol=0
    )
    std = train.std(dim=(0, 1))
    live = by_channel.points["train"][..., :c].std(dim=(0, 1)) > 1e-5  # channels that change
    torch.testing.assert_close(std[live], torch.ones_like(std[live]), atol=1e-4, rtol=0)
    # val and test: the same affine map as train (training statistics), not their own
    raw = {k: by_channel.points[k][..., :c] for k in ("train", "test")}
    mean, scale = raw["train"].mean(dim=(0, 1)), raw["train"].std(dim=(0, 1)).clamp_min(1e-6)
    torch.testing.assert_close(
        by_sensor.points["test"][..., :c], (raw["test"] - mean) / scale, atol=1e-4, rtol=1e-4
    )
    torch.testing.assert_close(
        by_sensor.points["test"][..., c:], by_channel.points["test"][..., c:]
    )
    # placement strategies still see per-channel readings, where the sensors' sizes differ
    np.testing.assert_array_equal(by_sensor.readings_train, by_channel.readings_train)
    with pytest.raises(ValueError, match="tactile"):
        RunConfig(
            robot="arm2d", method="random", budget=5, seed=0, data="x", reading_scale="sensor"
        )
    with pytest.raises(ValueError, match="reading_scale must be one of"):
        RunConfig(**base, data=cfg.data, reading_scale="global")
    assert RunConfig(robot="arm2d", method="random", budget=5, seed=0, data="x").reading_scale == (
        "channel"
    )


def test_stiffness_regression_run(grasp_stores, tmp_path):
    cfg = RunConfig(
        robot="gripper2d", method="qr", budget=5, seed=0, data=grasp_stores["grasp-stiffness"],
        task="grasp-stiffness", epochs=1, warmup_epochs=1, max_sparsify_epochs=1,
    )  # fmt: skip
    metrics = train_run(cfg, tmp_path / "run")
    pred = np.load(tmp_path / "run" / "predictions.npz")
    truth, guess = pred["truth_log10_E"], pred["predicted_log10_E"]
    lo, hi = PROFILES["smoke"].log10_E_range
    assert np.all((truth >= lo) & (truth <= hi))  # log10 E in the profile's range
    rmse = float(np.sqrt(np.mean((guess - truth) ** 2)))
    assert metrics["test_log10_E_rmse"] == pytest.approx(rmse, rel=1e-5)


def test_grid_with_tactile_tasks_files_them_under_the_task():
    grid = GridConfig(
        robots=["arm2d"], budgets=[5, 10], methods=["learned", "random", "full"], seeds=2,
        tasks=["proprioception", "grasp-shape", "grasp-stiffness"], profile="quick", out="x",
    )  # fmt: skip
    runs = plan_runs(grid)
    problems = {r.problem for r in runs}
    assert problems == {"arm2d", "grasp-shape", "grasp-stiffness"}
    assert all(r.robot == "gripper2d" for r in runs if r.task != "proprioception")
    assert len(runs) == 3 * (2 * 2 * 2 + 2)
    assert {r.data.split("/")[-1] for r in runs if r.task == "grasp-shape"} == {
        "grasp-shape-quick.zarr"
    }


def test_report_of_tactile_runs_shows_confusion_and_stiffness(grasp_stores, tmp_path):
    from softsense.experiments.layout import run_dir
    from softsense.experiments.report import write_report

    for task in ("grasp-shape", "grasp-stiffness"):
        for method in ("learned", "random"):
            cfg = RunConfig(
                robot="gripper2d", method=method, budget=5, seed=0, data=grasp_stores[task],
                task=task, epochs=2, warmup_epochs=1, max_sparsify_epochs=1,
            )  # fmt: skip
            train_run(cfg, run_dir(tmp_path, cfg.problem, method, 5, 0))
    md = write_report(tmp_path).read_text()
    assert "| grasp-shape | 5 |" in md and "| grasp-stiffness | 5 |" in md
    assert "grasp-shape_learned_tau5_seed0_confusion.png" in md
    assert "grasp-stiffness_random_tau5_seed0_stiffness.png" in md
    assert (tmp_path / "report_files" / "grasp-shape_learned_tau5_seed0_confusion.png").exists()
