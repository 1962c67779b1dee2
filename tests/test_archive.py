"""The archive of run metrics (runs.csv + grid.json) and the tables made from it (issue 17):
byte-identical archives and Markdown, one definition of improvement, notes and errors."""

from __future__ import annotations

import contextlib
import csv
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from softsense.cli import main
from softsense.experiments import archive as archive_mod
from softsense.experiments.archive import load_source, read_archive, write_archive
from softsense.experiments.layout import run_dir, write_json
from softsense.experiments.report import tables_markdown, write_report
from softsense.experiments.stats import compare, gap_closed, load_runs

TAU = 4
N = 40


def fake_run(
    out: Path,
    problem: str,
    method: str,
    tau: int,
    seed: int,
    value: float,
    *,
    references: bool = True,
    split_unit: str | None = "restart",
    epochs: int = 10,
    done: bool = True,
    task: str = "proprioception",
    train_restarts: int | None = None,
    **extra,
) -> Path:
    """A run folder with hand-written config.json / placement.json / metrics.json
    (``train_restarts``: the setting in config.json, left out when None)."""
    path = run_dir(out, problem, method, tau, seed)
    path.mkdir(parents=True)
    write_json(
        path / "config.json",
        {
            "robot": problem,
            "method": method,
            "budget": tau,
            "seed": seed,
            "data": str(out.resolve() / "data" / f"{problem}-smoke.zarr"),
            "task": task,
            "manual": None,
            "epochs": epochs,
            "split_seed": None,
            "noise": 0.0,
            "rounding": "greedy",
        }
        | ({} if train_restarts is None else {"train_restarts": train_restarts}),
    )
    write_json(path / "placement.json", {"indices": list(range(min(tau, N))), "budget": tau})
    metrics = {
        "task": task,
        "test_error_at_best_val": value,
        "best_val_error": value * 0.9,
        "best_epoch": epochs - 1,
        "final_test_error": value * 1.01,
        "test_position_rmse_mm": 10 * value,
        "test_velocity_rmse_mm_s": 100 * value,
        "contributions": [value] * tau,
        "test_split": [3, 7],
        "epochs": epochs,
        "wall_s": 1.5,
    }
    if split_unit is not None:
        metrics["split_unit"] = split_unit
    if references:
        metrics["references"] = {
            "mean": {"test_error": 0.9 + 0.01 * seed, "val_error": 0.8},
            "nn1_tau": {"test_error": value * 1.2, "val_error": value, "position_rmse_mm": 1 / 3},
            "ridge_tau": {"test_error": value * 1.1, "val_error": value},
            "nn1_all": {"test_error": 0.7, "val_error": 0.6},
        }
    metrics.update(extra)
    write_json(path / "metrics.json", metrics)
    if done:
        (path / "done").write_text("")
    return path


#: Planted headline errors (problem -> method -> [seed 0, 1, 2]), floats with long reprs.
VALUES = {
    "arm2d": {
        "learned": [0.5 / 3, 0.52, 0.49],
        "random": [1.0, 1.1, 0.95 + 1e-13],
        "qr": [0.8, 0.85, 0.78],
        "full": [0.3, 0.31, 0.29],
    },
    "biped2d": {
        "learned": [0.6, 0.62, 0.59],
        "random": [0.9, 0.97, 0.92],
        "full": [0.4, 0.41, 0.42],
    },
}


@pytest.fixture()
def experiment(tmp_path) -> Path:
    """2 problems x methods x 3 seeds (full at tau N), one unfinished run, one finished run
    without metrics.json, and a grid.json with paths as `run_grid` writes it."""
    out = tmp_path / "exp"
    for problem, by_method in VALUES.items():
        for method, values in by_method.items():
            for seed, v in enumerate(values):
                fake_run(out, problem, method, N if method == "full" else TAU, seed, v)
    fake_run(out, "arm2d", "learned", TAU, 9, 100.0, done=False)
    broken = fake_run(out, "biped2d", "qr", TAU, 0, 0.7)
    (broken / "metrics.json").unlink()
    write_json(
        out / "grid.json",
        {"robots": ["arm2d", "biped2d"], "budgets": [TAU], "seeds": 3, "profile": "smoke",
         "out": str(out.resolve()), "data_dir": str(tmp_path / "data"), "manual_dir": None},
    )  # fmt: skip
    return out


@pytest.fixture()
def fixed_commit(monkeypatch):
    """The git commit is the one thing of grid.json that is not the runs' (a commit landing
    between two writes would change it): fixed, so the bytes compared are the runs'."""
    monkeypatch.setattr(archive_mod, "_git_commit", lambda: "0" * 40)


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_archive_is_byte_identical_when_regenerated(experiment, tmp_path, fixed_commit):
    with pytest.warns(RuntimeWarning, match="skipping run"):
        first = _files(write_archive(experiment, tmp_path / "a"))
    with pytest.warns(RuntimeWarning, match="skipping run"):
        again = _files(write_archive(experiment, tmp_path / "b"))
    assert set(first) == {"runs.csv", "grid.json"}  # no models, datasets or arrays
    assert first == again
    # No path of this machine in either file; the dataset is named by its file name.
    text = first["runs.csv"].decode() + first["grid.json"].decode()
    assert str(tmp_path) not in text and str(tmp_path.resolve()) not in text
    rows = list(csv.DictReader(first["runs.csv"].decode().splitlines()))
    assert len(rows) == 3 * 4 + 3 * 3  # finished, readable runs only
    assert [(r["problem"], r["method"], r["seed"]) for r in rows[:4]] == [
        ("arm2d", "learned", "0"),
        ("arm2d", "learned", "1"),
        ("arm2d", "learned", "2"),
        ("arm2d", "random", "0"),
    ]  # sorted by problem, method in table order, tau, seed
    assert rows[0]["data"] == "arm2d-smoke.zarr"
    # repr precision: the planted floats read back exactly; references flattened; lists out.
    assert float(rows[0]["test_error_at_best_val"]) == 0.5 / 3
    assert rows[0]["test_error_at_best_val"] == repr(0.5 / 3)
    assert float(rows[0]["ref_nn1_tau_test_error"]) == (0.5 / 3) * 1.2
    assert float(rows[0]["ref_nn1_tau_position_rmse_mm"]) == 1 / 3
    assert "contributions" not in rows[0] and "test_split" not in rows[0]
    assert rows[0]["config.epochs"] == "10" and rows[0]["config.split_seed"] == ""
    meta = json.loads(first["grid.json"])
    assert meta["shared_config"] == {"noise": 0.0, "rounding": "greedy"}
    assert meta["grid"] == {"robots": ["arm2d", "biped2d"], "budgets": [TAU], "seeds": 3,
                            "profile": "smoke"}  # fmt: skip
    assert meta["unfinished"] == 1 and meta["runs"] == len(rows)
    assert meta["skipped"] == [
        {"run": "runs/biped2d/qr/tau4/seed0", "reason": "metrics.json is missing"}
    ]
    assert meta["run_wall_s_total"] == pytest.approx(1.5 * len(rows))
    assert meta["columns"]["test_error_at_best_val"] == "float"
    assert meta["columns"]["best_epoch"] == "int" and meta["columns"]["split_unit"] == "str"


def test_archive_reads_back_the_records_of_the_run_folders(experiment, tmp_path):
    with pytest.warns(RuntimeWarning):
        folders = load_runs(experiment)
        dest = write_archive(experiment, tmp_path / "arch")
    got = read_archive(dest).records
    assert [(r.robot, r.method, r.tau, r.seed) for r in got] == [
        (r.robot, r.method, r.tau, r.seed) for r in folders
    ]
    for a, b in zip(got, folders):
        for key in ("test_error_at_best_val", "best_epoch", "ref_ridge_tau_test_error"):
            assert a.metric(key) == b.metric(key)
        assert a.text("split_unit") == b.text("split_unit") == "restart"
        assert a.config["task"] == "proprioception" and a.config["noise"] == 0.0


def test_markdown_from_the_archive_equals_markdown_from_the_run_folders(
    experiment, tmp_path, capsys
):
    dest = tmp_path / "results" / "grid"
    with pytest.warns(RuntimeWarning, match="skipping run"):
        assert main(["report", str(experiment), "--archive", str(dest)]) == 0
    assert "archive:" in capsys.readouterr().out
    assert not (experiment / "report.md").exists()  # --archive alone writes no report
    outputs = []
    for source in (experiment, dest, experiment, dest):
        with pytest.warns() if source == experiment else _no_warning():
            assert main(["report", str(source), "--format", "markdown"]) == 0
        outputs.append(capsys.readouterr().out)
    assert outputs[0] == outputs[1] == outputs[2] == outputs[3]
    md = outputs[0]
    assert "- runs: 21 finished, 1 unfinished (ignored), 1 unreadable" in md
    assert "## Table I: test_error_at_best_val" in md
    assert "| robot | tau | learned | random | qr | full (all candidates) |" in md
    assert "1-NN, own sensors" in md and "ridge, own sensors" in md and "mean, no sensors" in md
    assert "## Velocity RMSE (mm/s)" in md and "## Position RMSE (mm, world frame)" in md
    assert "body frame" not in md  # no run recorded test_body_position_rmse_mm
    assert "- `runs/biped2d/qr/tau4/seed0`: metrics.json is missing" in md
    assert "![" not in md and str(tmp_path) not in md
    # The paper metric is gone from these runs: no table of it.
    assert "min_test_error" not in md


@contextlib.contextmanager
def _no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


def test_improvement_is_the_ratio_of_the_paired_means(tmp_path):
    """learned [1, 2] vs random [2, 4] -> 50 %; learned [1, 3] vs random [2, 4] -> (3 - 2) / 3
    = 33.3 %, where the mean of per-pair ratios would say (1/2 + 1/4) / 2 = 37.5 %."""
    out = tmp_path / "exp"
    for problem, learned in (("arm2d", [1.0, 2.0]), ("biped2d", [1.0, 3.0])):
        for (tau, seed), lv, rv in zip([(4, 0), (5, 0)], learned, [2.0, 4.0]):
            fake_run(out, problem, "learned", tau, seed, lv)
            fake_run(out, problem, "random", tau, seed, rv)
        fake_run(out, problem, "learned", 6, 0, 0.01)  # no random to pair with: left out
    pooled = {c.robot: c for c in compare(load_runs(out), pooled=True)}
    assert pooled["arm2d"].improvement == pytest.approx(0.5)
    assert pooled["arm2d"].n == 2 and pooled["arm2d"].pairs == ((4, 0), (5, 0))
    biped = pooled["biped2d"]
    assert biped.improvement == pytest.approx(1 / 3)
    assert biped.improvement != pytest.approx(np.mean([1 - 1 / 2, 1 - 3 / 4]))
    assert (biped.reference_mean, biped.baseline_mean) == (2.0, 3.0)
    md = tables_markdown(load_source(out))
    table3 = md.split("## Table III: all budgets pooled", 1)[1].split("\n## ", 1)[0]
    assert "| biped2d | random | 2 | 2 | 3 | +33.3 % |" in table3
    assert "| arm2d | random | 2 | 1.5 | 3 | +50.0 % |" in table3
    assert "37.5" not in md


def test_gap_closed_uses_the_paired_means(tmp_path):
    """random [2, 4], learned [1, 3], full [0.5, 1] (seeds 0, 1): (3 - 2) / (3 - 0.75) = 0.444,
    where the mean of per-seed gaps would be (1/1.5 + 1/3) / 2 = 0.5."""
    out = tmp_path / "exp"
    for seed, (lv, rv, fv) in enumerate([(1.0, 2.0, 0.5), (3.0, 4.0, 1.0)]):
        fake_run(out, "arm2d", "learned", TAU, seed, lv)
        fake_run(out, "arm2d", "random", TAU, seed, rv)
        fake_run(out, "arm2d", "full", N, seed, fv)
    fake_run(out, "arm2d", "learned", TAU, 2, 0.01)  # seed 2 has no random or full
    for pooled in (False, True):
        gaps = {g.method: g for g in gap_closed(load_runs(out), pooled=pooled)}
        assert gaps["learned"].value == pytest.approx(1 / 2.25)
        assert gaps["learned"].n == 2 and gaps["learned"].full_mean == pytest.approx(0.75)
        assert gaps["random"].value == 0.0
    assert "| arm2d | 0.444 | 0 |" in tables_markdown(load_source(out))


def test_trajectory_split_gets_a_note_under_the_tables(tmp_path):
    note = "split by trajectory: test motions are neighbours of training motions"
    out = tmp_path / "exp"
    for seed in (0, 1):
        fake_run(out, "arm2d", "learned", TAU, seed, 0.5, split_unit="trajectory")
        fake_run(out, "arm2d", "random", TAU, seed, 1.0, split_unit="trajectory")
        fake_run(out, "biped2d", "random", TAU, seed, 1.0)
    md = tables_markdown(load_source(out))
    table1 = md.split("## Table I:", 1)[1].split("\n## ", 1)[0]
    assert f"> **Note:** {note} (4 of 6 runs: arm2d)." in table1
    clean = tmp_path / "clean"
    fake_run(clean, "arm2d", "learned", TAU, 0, 0.5)
    assert note not in tables_markdown(load_source(clean))


def test_paper_metric_table_only_when_every_run_has_it(tmp_path):
    out = tmp_path / "exp"
    fake_run(out, "arm2d", "learned", TAU, 0, 0.5, min_test_error=0.4)
    fake_run(out, "arm2d", "random", TAU, 0, 1.0, min_test_error=0.9)
    assert "## Table I (paper metric): min_test_error" in tables_markdown(load_source(out))
    fake_run(out, "arm2d", "random", TAU, 1, 1.0)  # a new run: the test split read once
    assert "min_test_error" not in tables_markdown(load_source(out))


def test_a_run_missing_metrics_is_listed_not_crashing(tmp_path, capsys, fixed_commit):
    out = tmp_path / "exp"
    fake_run(out, "arm2d", "learned", TAU, 0, 0.5)
    fake_run(out, "arm2d", "random", TAU, 0, 1.0, test_error_at_best_val=None)  # no headline
    (fake_run(out, "arm2d", "qr", TAU, 0, 0.8) / "metrics.json").unlink()
    with pytest.warns(RuntimeWarning, match="skipping run"):
        assert main(["report", str(out), "--format", "markdown"]) == 0
    md = capsys.readouterr().out
    assert "- `runs/arm2d/qr/tau4/seed0`: metrics.json is missing" in md
    lacking = "_1 finished run(s) recorded no `test_error_at_best_val`: "
    lacking += "`runs/arm2d/random/tau4/seed0`._"
    assert lacking in md and "| arm2d | 4 | **0.5 ± 0** |" in md
    with pytest.warns(RuntimeWarning, match="skipping run"):
        dest = write_archive(out, tmp_path / "arch")
    assert tables_markdown(load_source(dest)) == md


def test_report_of_an_archive_writes_tables_and_no_figures(experiment, tmp_path, capsys):
    with pytest.warns(RuntimeWarning):
        dest = write_archive(experiment, tmp_path / "arch")
    assert main(["report", str(dest)]) == 0
    md = (dest / "report.md").read_text()
    assert "## Table III: all budgets pooled" in md and "no figures" in md
    assert "![" not in md and not (dest / "report_files").exists()
    assert (dest / "report.html").read_text().startswith("<!DOCTYPE html>")
    # The folder report still draws figures from the run folders.
    with pytest.warns(RuntimeWarning):
        md = write_report(experiment).read_text()
    assert "arm2d_tau4_convergence.png" in md


def _error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("softsense: error: ") and err.count("\n") == 1, err
    return err


def test_report_errors_are_one_line(experiment, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    err = _error(capsys, ["report", str(empty), "--format", "markdown"])
    assert "runs.csv" in err and "--out" in err  # what was expected
    with pytest.warns(RuntimeWarning):
        dest = write_archive(experiment, tmp_path / "arch")
    err = _error(capsys, ["report", str(dest), "--archive", str(tmp_path / "again")])
    assert "is an archive already" in err
    with pytest.warns(RuntimeWarning, match="skipping run"):
        err = _error(capsys, ["report", str(experiment), "--archive", str(experiment)])
    assert "holds run folders" in err
    (dest / "grid.json").unlink()
    assert "no grid.json" in _error(capsys, ["report", str(dest), "--format", "markdown"])
    (dest / "runs.csv").write_text("problem,tau\narm2d,4\n")
    write_json(dest / "grid.json", {"columns": {}})
    assert "lacks the column(s)" in _error(capsys, ["report", str(dest)])


def test_an_archive_of_a_480_run_grid_is_small(tmp_path, fixed_commit):
    """6 robots x 3 budgets x 5 methods x 5 seeds + full x 5 seeds x 6: 480 runs, every
    metric a float with a full repr, as a real grid's are."""
    from dataclasses import asdict

    from softsense.experiments.config import RunConfig

    out = tmp_path / "exp"
    rng = np.random.default_rng(0)
    robots = ["arm2d", "biped2d", "elephant2d", "arm3d", "quadruped3d", "hexapod3d"]
    methods = ["learned", "random", "qr", "variance", "farthest_point"]
    cells = [(r, m, t, s) for r in robots for m in methods for t in (4, 5, 6) for s in range(5)]
    cells += [(r, "full", 400, s) for r in robots for s in range(5)]
    assert len(cells) == 480
    for robot, method, tau, seed in cells:
        path = run_dir(out, robot, method, tau, seed)
        path.mkdir(parents=True)
        cfg = asdict(RunConfig(robot=robot, method=method, budget=tau, seed=seed,
                               data=str(tmp_path / f"{robot}-heldout.zarr")))  # fmt: skip
        write_json(path / "config.json", cfg)
        write_json(path / "placement.json", {"indices": list(range(tau))})
        v = rng.random(40)
        refs = {n: {k: float(x) for k, x in zip(
                    ("test_error", "val_error", "position_rmse_mm", "velocity_rmse_mm_s",
                     "position_error", "velocity_error", "body_position_rmse_mm"), v[i * 7:])}
                for i, n in enumerate(("mean", "nn1_tau", "nn1_all", "ridge_tau"))}  # fmt: skip
        metrics = {f"metric_{k}": float(x) for k, x in enumerate(v[28:40])}
        metrics.update({"references": refs, "split_unit": "restart", "best_epoch": 17})
        write_json(path / "metrics.json", metrics)
        (path / "done").write_text("")
    dest = write_archive(out, tmp_path / "arch")
    size = sum(len(b) for b in _files(dest).values())
    assert size < 500_000, size  # well under 1 MB (40 floats of 17 digits a row: ~410 kB)
    assert str(tmp_path) not in (dest / "runs.csv").read_text()
    assert len(read_archive(dest).records) == 480


def test_run_grid_leaves_an_archive(tmp_path, monkeypatch):
    """`run_grid` writes OUT/archive/ when the grid ends (training replaced by a fake that
    writes the run folders: the archive is what is tested here)."""
    from softsense.experiments import GridConfig, runner

    def fake_pool(workers, fn, todo):
        for folder, (cfg, _, _) in todo.items():
            path = Path(folder)
            path.mkdir(parents=True, exist_ok=True)
            write_json(path / "config.json", cfg)
            write_json(path / "placement.json", {"indices": []})
            write_json(path / "metrics.json", {"test_error_at_best_val": 0.25 + cfg["seed"]})
            (path / "done").write_text("")
            yield folder, {"test_error_at_best_val": 0.25}

    monkeypatch.setattr(runner, "ensure_datasets", lambda *a, **k: None)
    monkeypatch.setattr(runner, "pool_results", fake_pool)
    grid = GridConfig(robots=["arm2d"], budgets=[3], methods=["random"], seeds=2,
                      profile="smoke", out=str(tmp_path / "exp"))  # fmt: skip
    runner.run_grid(grid, workers=1, progress=False)
    records = read_archive(tmp_path / "exp" / "archive").records
    assert [(r.robot, r.method, r.tau, r.seed) for r in records] == [
        ("arm2d", "random", 3, 0),
        ("arm2d", "random", 3, 1),
    ]
    assert [r.metric("test_error_at_best_val") for r in records] == [0.25, 1.25]
    meta = json.loads((tmp_path / "exp" / "archive" / "grid.json").read_text())
    assert meta["grid"]["methods"] == ["random"] and "out" not in meta["grid"]


def test_a_run_records_the_commit_of_the_code_that_trained_it(motion_store, tmp_path):
    """``metrics.json["code_commit"]`` is the git commit of the softsense source (here a git
    checkout: ``git rev-parse HEAD`` of the package's folder), and the archive keeps it per
    run, so a table over runs of several sessions can say which code trained which run."""
    import subprocess

    import softsense
    from softsense.experiments.layout import code_commit
    from softsense.experiments.train import train_run

    from .run_helpers import tiny_run

    git = subprocess.run(
        ["git", "rev-parse", "HEAD"],
        cwd=Path(softsense.__file__).parent,
        capture_output=True,
        text=True,
        check=False,
    )
    head = git.stdout.strip() if git.returncode == 0 else None  # None: not a git checkout
    assert code_commit() == head and (head is None or len(head) == 40)
    out = tmp_path / "grid"
    metrics = train_run(tiny_run(motion_store, "random"), run_dir(out, "biped2d", "random", 3, 0))
    assert metrics["code_commit"] == head
    dest = write_archive(out, tmp_path / "results" / "one")
    (row,) = csv.DictReader((dest / "runs.csv").open())
    assert row.get("code_commit", "") == (head or "")


def test_the_report_has_a_validation_table_of_best_val_error(experiment, capsys):
    """Choices are made on validation (issue 17), so the report prints best_val_error per
    method like Table I: each cell the mean over the seeds of the runs' own values."""
    with pytest.warns(RuntimeWarning):
        assert main(["report", str(experiment), "--format", "markdown", "--section", "Valid"]) == 0
    md = capsys.readouterr().out
    assert md.startswith("## Validation error at the best epoch (the split choices are made on)")
    row = next(line for line in md.splitlines() if line.startswith("| arm2d | 4 |"))
    learned = float(row.split("|")[3].strip(" *").split(" ± ")[0])
    assert learned == pytest.approx(0.9 * np.mean(VALUES["arm2d"]["learned"]), rel=1e-2)
    random_cell = float(row.split("|")[4].strip(" *").split(" ± ")[0])
    assert random_cell == pytest.approx(0.9 * np.mean(VALUES["arm2d"]["random"]), rel=1e-2)
