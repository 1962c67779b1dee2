"""One proprioception run and a small grid: files per `layout`, scores, resume, skip-finished."""

from __future__ import annotations

import json
from dataclasses import asdict, replace

import numpy as np
import pytest
import torch

from softsense.cli import main
from softsense.experiments import GridConfig, RunConfig, plan_runs
from softsense.experiments.layout import FILES, finished_runs, read_json
from softsense.experiments.tasks import make_task
from softsense.experiments.train import train_run
from softsense.placement import Placement


def _cfg(data: str, method: str = "learned", **kw) -> RunConfig:
    base = dict(epochs=4, warmup_epochs=1, max_sparsify_epochs=3, batch_size=4, logit_lr=0.05)
    base.update(kw)
    return RunConfig(robot="biped2d", method=method, budget=3, seed=0, data=data, **base)


def test_learned_run_writes_its_folder_and_scores_only_the_fixed_placement(motion_store, tmp_path):
    metrics = train_run(_cfg(motion_store), tmp_path / "run")
    folder = tmp_path / "run"
    for name in (*FILES, "theta.npy", "latent_traversal.npz", "model.pt", "model.json", "done"):
        assert (folder / name).exists(), name
    assert not (folder / "checkpoint.pt").exists()
    placement = Placement.load(folder / "placement.json")
    assert len(placement.indices) == 3 and len(placement.rest_positions) == 3
    curves = read_json(folder / "curves.json")
    phase = np.array(curves["phase"])
    assert phase[0] == 0 and (phase == 2).sum() == 4  # warm-up ... 4 fine-tuning epochs
    fixed = np.nonzero(phase == 2)[0]
    # the test split is locked: no test error per epoch, and no minimum over epochs of it
    assert set(curves) == {"train_loss", "train_error", "val_error", "phase"}
    assert "min_test_error" not in metrics
    assert metrics["best_epoch"] in fixed  # never an epoch that read more than tau sensors
    val = np.array(curves["val_error"])
    assert metrics["best_epoch"] == fixed[np.argmin(val[fixed])]
    # smoke's 2 restarts are too few to split by restart: by trajectory, and it says so
    assert metrics["split_unit"] == "trajectory" and metrics["split_train_size"] == 2
    assert len(metrics["split_val"]) == len(metrics["split_test"]) == 1
    assert len(metrics["contributions"]) == 3
    theta = np.load(folder / "theta.npy")
    assert theta.shape == (len(phase), 32)
    trav = np.load(folder / "latent_traversal.npz")
    assert trav["positions"].shape == (8, 5, 32, 2) and np.isfinite(trav["positions"]).all()


def test_interrupted_run_resumes_to_the_numbers_of_an_uninterrupted_one(motion_store, tmp_path):
    cfg = _cfg(motion_store)
    whole = train_run(cfg, tmp_path / "whole")
    assert train_run(cfg, tmp_path / "part", stop_after=3) is None  # stopped inside phase 1
    assert (tmp_path / "part" / "checkpoint.pt").exists()
    resumed = train_run(cfg, tmp_path / "part")
    for key in whole:
        if key != "wall_s":
            assert resumed[key] == whole[key], key
    assert read_json(tmp_path / "part" / "curves.json") == read_json(
        tmp_path / "whole" / "curves.json"
    )
    whole_net, part_net = (torch.load(tmp_path / r / "model.pt") for r in ("whole", "part"))
    for name, value in whole_net.items():  # the same best-validation network is kept
        torch.testing.assert_close(part_net[name], value, rtol=0, atol=0)


def test_a_run_keeps_the_network_of_its_best_validation_epoch(motion_store, tmp_path):
    # 14 epochs of one fixed placement at a high learning rate: the validation error
    # fluctuates and its best epoch (measured: 11) is not the last
    cfg = _cfg(motion_store, "random", epochs=10, lr=1e-2)
    metrics = train_run(cfg, tmp_path / "run")
    assert metrics["model_epoch"] == metrics["best_epoch"] < metrics["epochs"] - 1
    task = make_task(cfg.task)
    data = task.load_test(cfg, task.load(cfg))
    model = task.build(cfg, data, 0.0)
    model.load_state_dict(torch.load(tmp_path / "run" / "model.pt", weights_only=True))
    model.select.fix(model.select.fixed_mask.clone())
    saved = task.error(model, data.points["test"], data.targets["test"])
    assert saved == pytest.approx(metrics["test_error_at_best_val"], rel=1e-5)
    assert saved != pytest.approx(metrics["final_test_error"], rel=1e-5)


@pytest.mark.parametrize("method", ["random", "qr", "variance", "farthest_point"])
def test_fixed_placements_train_as_long_as_a_learned_run_may(motion_store, tmp_path, method):
    cfg = _cfg(motion_store, method)
    metrics = train_run(cfg, tmp_path / method)
    curves = read_json(tmp_path / method / "curves.json")
    # warm-up 1 + phase-1 cap 3 + fine-tuning 4: a learned run's most, all with the placement
    assert cfg.fixed_epochs == 8
    assert curves["phase"] == [2] * 8 and metrics["epochs"] == 8
    assert Placement.load(tmp_path / method / "placement.json").strategy == method


def test_manual_and_full_runs(motion_store, tmp_path):
    hand = tmp_path / "hand.json"
    hand.write_text(json.dumps({"indices": [1, 5, 30], "budget": 3, "strategy": "manual"}))
    train_run(_cfg(motion_store, "manual", manual=str(hand)), tmp_path / "manual")
    assert Placement.load(tmp_path / "manual" / "placement.json").indices == [1, 5, 30]
    cfg = replace(_cfg(motion_store, "full"), budget=32)
    train_run(cfg, tmp_path / "full")
    assert len(Placement.load(tmp_path / "full" / "placement.json").indices) == 32
    with pytest.raises(ValueError, match="needs a placement JSON"):
        _cfg(motion_store, "manual")
    with pytest.raises(ValueError, match="unknown method"):
        _cfg(motion_store, "oracle")


def test_plan_runs_covers_the_grid_once():
    grid = GridConfig(
        robots=["arm2d", "biped2d"], budgets=[4, 5], methods=["full", "random", "learned"],
        seeds=3, profile="quick", out="x",
    )  # fmt: skip
    runs = plan_runs(grid)
    keys = {(r.robot, r.method, r.budget, r.seed) for r in runs}
    assert len(keys) == len(runs) == 2 * (2 * 2 * 3 + 3)  # full once per robot and seed
    assert {r.budget for r in runs if r.method == "full"} == {400}
    assert runs[0].method == "learned"


def test_experiment_cli_runs_the_grid_skips_finished_runs_and_reports(tmp_path, capsys):
    args = [
        "experiment", "--robots", "biped2d", "--budgets", "3", "--methods", "learned",
        "random", "--seeds", "2", "--profile", "smoke", "--out", str(tmp_path / "exp"),
        "--epochs", "2", "--max-sparsify-epochs", "2", "--warmup-epochs", "1", "--workers", "1",
    ]  # fmt: skip
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "| biped2d | 3 |" in out and "report.md" in out
    runs = finished_runs(tmp_path / "exp")
    assert len(runs) == 4
    stamps = {p: (p / "metrics.json").stat().st_mtime_ns for p in runs}
    assert main(args) == 0  # a second invocation finds every run done
    assert {p: (p / "metrics.json").stat().st_mtime_ns for p in runs} == stamps
    assert (tmp_path / "exp" / "report.html").exists()
    assert "warning" not in capsys.readouterr().err  # every finished run matches the grid


def test_a_run_finished_after_the_grid_was_planned_is_not_trained_again(
    motion_store, tmp_path, monkeypatch
):
    from softsense.experiments import runner, train

    cfg = _cfg(motion_store, "random")
    folder = tmp_path / "run"
    metrics = train_run(cfg, folder)  # e.g. by another process, while the grid waited

    def no_training(*args, **kwargs):
        raise AssertionError("a finished run was trained again")

    monkeypatch.setattr(train, "train_run", no_training)
    assert runner._train(asdict(cfg), str(folder)) == read_json(folder / "metrics.json")
    assert read_json(folder / "metrics.json") == json.loads(json.dumps(metrics))
    (folder / "done").unlink()  # not finished: it trains
    with pytest.raises(AssertionError, match="trained again"):
        runner._train(asdict(cfg), str(folder))


def test_a_grid_warns_of_finished_runs_that_differ_from_it(tmp_path, capsys):
    """Finished runs are skipped whatever they hold, so the grid names those that differ:
    other settings, or a fixed placement trained before fixed_epochs (fewer epochs)."""
    from softsense.experiments.layout import read_json, write_json

    args = [
        "experiment", "--robots", "biped2d", "--budgets", "3", "--methods", "random", "qr",
        "--seeds", "1", "--profile", "smoke", "--out", str(tmp_path / "exp"), "--epochs", "1",
        "--max-sparsify-epochs", "1", "--warmup-epochs", "0", "--workers", "1", "--no-report",
    ]  # fmt: skip
    assert main(args) == 0
    runs = {p.parts[-3]: p for p in finished_runs(tmp_path / "exp")}
    assert "warning" not in capsys.readouterr().err
    old = read_json(runs["random"] / "metrics.json")
    assert old["epochs"] == 2  # 0 + 1 + 1
    write_json(runs["random"] / "metrics.json", {**old, "epochs": 1})  # as before the rule
    cfg = read_json(runs["qr"] / "config.json")
    write_json(runs["qr"] / "config.json", {**cfg, "lr": 0.5})
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "2 finished run(s) differ" in err
    assert "trained 1 epochs, a fixed placement now trains 2" in err
    assert "lr: stored 0.5, asked 0.001" in err
    assert read_json(runs["random"] / "metrics.json")["epochs"] == 1  # kept, not retrained


def test_noise_is_fresh_in_training_and_fixed_for_scoring(motion_store, tmp_path):
    from softsense.experiments.train import _noisy, load_task_data

    cfg = _cfg(motion_store, "random", noise=0.01)
    data = load_task_data(cfg)
    assert "test" not in data.points  # locked until the run has trained
    clean = data.points["val"]
    a, b = _noisy(clean, cfg.noise), _noisy(clean, cfg.noise)
    d = clean.shape[-1] // 3
    diff = (a - clean)[..., : 2 * d]
    assert 0.005 < float(diff.std()) < 0.015  # 1 % of the (unit) channel std
    assert torch.equal(a[..., 2 * d :], clean[..., 2 * d :])  # rest positions stay exact
    assert not torch.equal(a, b)  # fresh draws
    noisy = train_run(cfg, tmp_path / "noisy")
    clean_run = train_run(replace(cfg, noise=0.0), tmp_path / "clean")
    assert noisy["test_error_at_best_val"] != clean_run["test_error_at_best_val"]
    with pytest.raises(ValueError, match="noise must be >= 0"):
        replace(cfg, noise=-0.1)


def test_augment_noise_reaches_training_only(motion_store, tmp_path):
    from softsense.experiments.train import load_task_data, training_noise

    cfg = _cfg(motion_store, "random", noise=0.0)
    assert cfg.augment_noise == 0.5  # proprioception's default (chosen on validation)
    assert training_noise(replace(cfg, noise=0.3, augment_noise=0.4)) == pytest.approx(0.5)
    assert training_noise(replace(cfg, augment_noise=0.0)) == 0.0
    # The validation split is never augmented: with noise 0 it is the clean data.
    data = load_task_data(cfg)
    clean = load_task_data(replace(cfg, augment_noise=0.0))
    assert torch.equal(data.points["val"], clean.points["val"])
    augmented = train_run(cfg, tmp_path / "augmented")
    plain = train_run(replace(cfg, augment_noise=0.0), tmp_path / "plain")
    assert augmented["train_error"] != plain["train_error"]  # the minibatches differed
    with pytest.raises(ValueError, match="augment_noise must be >= 0"):
        replace(cfg, augment_noise=-0.1)
    grasp = RunConfig(
        robot="gripper2d", method="random", budget=3, seed=0, data="x", task="grasp-shape"
    )
    assert grasp.augment_noise == 0.0
