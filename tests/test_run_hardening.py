"""Run folders cannot run code or stop a grid, and a wrong experiment setting fails at once.

Issue 15: a checkpoint is read with ``weights_only=True`` (a pickle asking for code is refused
and nothing it asks for happens); an unreadable checkpoint in a grid is set aside and its run
retrained while the grid goes on; a damaged file of a finished run gives ``export`` a one-line
error; ``report`` works on a run folder and lists the runs it skipped; every grid setting is
checked before a file is written; long phases show progress on a terminal only.
"""

from __future__ import annotations

import io
import json
import math
import shutil
import sys
from dataclasses import asdict
from pathlib import Path

import pytest
import torch

from softsense.cli import main
from softsense.experiments import GridConfig, RunConfig, plan_runs, run_grid
from softsense.experiments.layout import finished_runs, read_json, run_dir
from softsense.experiments.train import train_run


def _cfg(data: str, method: str = "random", **kw) -> RunConfig:
    base = dict(epochs=1, warmup_epochs=0, max_sparsify_epochs=1, batch_size=4)
    base.update(kw)
    return RunConfig(robot="biped2d", method=method, budget=3, seed=0, data=data, **base)


class _Payload:
    """Pickles as "call open(marker, 'w')": what a hostile checkpoint.pt could hold."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def _write_hostile(path: Path, marker: Path) -> None:
    torch.save({"learner": _Payload(marker), "curves": {}, "elapsed": 0.0}, path)


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _metrics_without_time(metrics: dict) -> dict:
    return {k: v for k, v in json.loads(json.dumps(metrics)).items() if k != "wall_s"}


def _one_line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1, text
    return lines[0]


# ----------------------------------------------------------------------------- checkpoints


def test_a_checkpoint_asking_to_run_code_is_refused_and_nothing_runs(motion_store, tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    marker = tmp_path / "pwned"
    _write_hostile(folder / "checkpoint.pt", marker)
    with pytest.raises(ValueError) as err:
        train_run(_cfg(motion_store), folder)
    assert not marker.exists()  # the pickle's call never ran
    message = str(err.value)
    assert "\n" not in message and str(folder / "checkpoint.pt") in message
    assert "refused" in message
    assert (folder / "checkpoint.pt").exists()  # a direct call leaves the file to its owner
    assert not (folder / "done").exists()


def test_no_source_file_loads_with_weights_only_false():
    src = Path(__file__).resolve().parents[1] / "src"
    offenders = [p for p in src.rglob("*.py") if "weights_only=False" in p.read_text()]
    assert offenders == []


def test_a_checkpoint_holds_only_what_weights_only_loading_accepts(motion_store, tmp_path):
    cfg = _cfg(motion_store, "learned", epochs=2, max_sparsify_epochs=2, warmup_epochs=1)
    assert train_run(cfg, tmp_path / "run", stop_after=2) is None
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert len(state["learner"]["thetas"]) == 2
    assert all(isinstance(t, torch.Tensor) for t in state["learner"]["thetas"])


@pytest.mark.parametrize("damage", ["truncated", "empty", "hostile", "foreign"])
def test_a_bad_checkpoint_is_set_aside_and_the_run_retrained(motion_store, tmp_path, damage):
    """What a grid does (`runner._train`): one warning line naming the checkpoint, the file
    kept as checkpoint.pt.corrupt-1, and the numbers of a run trained from scratch."""
    from softsense.experiments import runner

    cfg = _cfg(motion_store)
    fresh = train_run(cfg, tmp_path / "fresh")
    folder = tmp_path / "run"
    marker = tmp_path / "pwned"
    assert train_run(cfg, folder, stop_after=1) is None
    ckpt = folder / "checkpoint.pt"
    if damage == "truncated":
        _truncate(ckpt)
    elif damage == "empty":
        ckpt.write_bytes(b"")
    elif damage == "hostile":
        _write_hostile(ckpt, marker)
    else:
        torch.save({"weights": torch.zeros(3)}, ckpt)  # readable, but not a checkpoint
    bad = ckpt.read_bytes()
    err = io.StringIO()
    real = sys.stderr
    sys.stderr = err
    try:
        metrics = runner._train(asdict(cfg), str(folder))
    finally:
        sys.stderr = real
    line = _one_line(err.getvalue())
    assert line.startswith("warning:") and str(ckpt) in line and "corrupt-1" in line
    assert (folder / "checkpoint.pt.corrupt-1").read_bytes() == bad
    assert not marker.exists()
    assert (folder / "done").exists() and not ckpt.exists()
    assert _metrics_without_time(metrics) == _metrics_without_time(fresh)
    assert read_json(folder / "curves.json") == read_json(tmp_path / "fresh" / "curves.json")


def test_a_corrupt_checkpoint_does_not_stop_the_grid(tmp_path):
    """A truncated checkpoint in one run of a grid: the grid names it, retrains that run from
    scratch and trains the others."""
    from softsense.experiments import runner

    out = tmp_path / "exp"
    grid = GridConfig(
        robots=["biped2d"],
        budgets=[3],
        methods=["random", "qr"],
        seeds=1,
        profile="smoke",
        out=str(out),
        run={"epochs": 1, "max_sparsify_epochs": 1, "warmup_epochs": 0},
    )
    runner.ensure_datasets(grid, 1, None, False)
    cfg = next(c for c in plan_runs(grid) if c.method == "random")
    folder = run_dir(out, "biped2d", "random", 3, 0)
    assert train_run(cfg, folder, stop_after=1) is None
    _truncate(folder / "checkpoint.pt")
    fresh = train_run(cfg, tmp_path / "fresh")
    err = io.StringIO()
    real = sys.stderr
    sys.stderr = err
    try:
        run_grid(grid, workers=1, progress=False)
    finally:
        sys.stderr = real
    warnings = [line for line in err.getvalue().splitlines() if "checkpoint" in line]
    assert len(warnings) == 1 and str(folder / "checkpoint.pt") in warnings[0]
    assert len(finished_runs(out)) == 2  # the run after it was trained too
    assert (folder / "checkpoint.pt.corrupt-1").exists()
    assert _metrics_without_time(read_json(folder / "metrics.json")) == _metrics_without_time(fresh)


# ----------------------------------------------------------------------------- export


@pytest.fixture(scope="module")
def finished_run(motion_store, tmp_path_factory):
    folder = run_dir(tmp_path_factory.mktemp("exp"), "biped2d", "random", 3, 0)
    train_run(_cfg(motion_store), folder)
    return folder


@pytest.mark.parametrize(
    "name, damage",
    [
        ("model.pt", "truncated"),
        ("model.pt", "hostile"),
        ("normalization.npz", "truncated"),
        ("model.json", "garbage"),
        ("placement.json", "garbage"),
    ],
)
def test_export_of_a_damaged_run_is_one_line_and_exit_2(
    finished_run, tmp_path, capsys, name, damage
):
    run = tmp_path / "runs" / "biped2d" / "random" / "tau3" / "seed0"
    shutil.copytree(finished_run, run)
    marker = tmp_path / "pwned"
    if damage == "truncated":
        _truncate(run / name)
    elif damage == "hostile":
        _write_hostile(run / name, marker)
    else:
        (run / name).write_text("{not json")
    capsys.readouterr()
    assert main(["export", str(run), "--out", str(tmp_path / "onnx")]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("softsense: error:") and str(run / name) in line
    assert not marker.exists()
    assert not (tmp_path / "onnx").exists()


def test_export_refuses_an_out_that_is_a_file(finished_run, tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("x")
    assert main(["export", str(finished_run), "--out", str(target)]) == 2
    assert "is an existing file" in _one_line(capsys.readouterr().err)
    assert target.read_text() == "x"


# ----------------------------------------------------------------------------- report


@pytest.fixture(scope="module")
def small_experiment(motion_store, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "exp"
    for method in ("random", "variance"):
        cfg = _cfg(motion_store, method)
        train_run(cfg, run_dir(out, "biped2d", method, 3, 0))
    return out


@pytest.mark.parametrize(
    "below", ["runs/biped2d/random/tau3/seed0", "runs/biped2d", "runs", "runs/biped2d/random"]
)
def test_report_works_on_a_run_folder_and_any_folder_between(
    small_experiment, tmp_path, capsys, below
):
    out = tmp_path / "exp"
    shutil.copytree(small_experiment, out)
    target = out / below
    assert main(["report", str(target)]) == 0
    text = (target / "report.md").read_text()
    assert "random" in text
    expected = 1 if below.endswith("seed0") or below.endswith("random") else 2
    assert f"- runs: {expected} finished" in text


def test_report_lists_the_runs_it_skipped_and_why(small_experiment, tmp_path, capsys):
    out = tmp_path / "exp"
    shutil.copytree(small_experiment, out)
    broken = run_dir(out, "biped2d", "variance", 3, 0)
    (broken / "metrics.json").write_text('{"min_test_error": ')
    with pytest.warns(RuntimeWarning, match="skipping run"):
        assert main(["report", str(out)]) == 0
    for name in ("report.md", "report.html"):
        text = (out / name).read_text()
        assert "Skipped runs" in text, name
        assert "runs/biped2d/variance/tau3/seed0" in text, name
        assert "metrics.json is unreadable" in text, name
    assert "1 unreadable" in (out / "report.md").read_text()


def test_no_runs_message_says_what_to_pass(tmp_path):
    from softsense.experiments.report import no_runs_message

    assert "does not exist" in no_runs_message(tmp_path / "nope")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "--out" in no_runs_message(empty) and "seed<S>" in no_runs_message(empty)
    (empty / "runs" / "biped2d" / "random" / "tau3" / "seed0").mkdir(parents=True)
    assert "none finished yet" in no_runs_message(empty)


# ----------------------------------------------------------------------------- validation


def _snapshot(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def _grid(folder: Path, **kw) -> GridConfig:
    kw.setdefault("out", str(folder))
    base = dict(
        robots=["biped2d"],
        budgets=[3],
        methods=["learned", "random"],
        seeds=1,
        profile="smoke",
        run={"epochs": 1},
    )
    base.update(kw)
    return GridConfig(**base)


def _bad_grids(tmp: Path) -> dict[str, tuple[dict, int | None, str]]:
    """name: (GridConfig overrides, workers, text the message must contain)."""
    store = tmp / "store.zarr"
    return {
        "method": (dict(methods=["learned", "bogus"]), None, "choose from learned"),
        "no methods": (dict(methods=[]), None, "non-empty list"),
        "task": (dict(tasks=["bogus"]), None, "grasp-shape"),
        "robot": (dict(robots=["nobot"]), None, "biped2d"),
        "budget 0": (dict(budgets=[0]), None, ">= 1"),
        "no budgets": (dict(budgets=[]), None, "non-empty"),
        "budget too big": (dict(budgets=[33]), None, "from 1 to 32"),
        "seeds": (dict(seeds=0), None, "seeds must be an integer >= 1"),
        "profile": (dict(profile="huge"), None, "smoke, quick, paper"),
        "workers": ({}, 0, "workers must be an integer >= 1"),
        "epochs -1": (dict(run={"epochs": -1}), None, "epochs must be an integer >= 0"),
        "epochs 0 learned": (dict(run={"epochs": 0}), None, "learned"),
        "warmup -1": (dict(run={"warmup_epochs": -1}), None, "warmup_epochs"),
        "estimator": (dict(run={"estimator": "magic"}), None, "straight_through"),
        "rounding": (dict(run={"rounding": "up"}), None, "greedy"),
        "noise": (dict(run={"noise": -0.1}), None, "noise must be >= 0"),
        "noise nan": (dict(run={"noise": math.nan}), None, "finite"),
        "lr": (dict(run={"lr": 0.0}), None, "lr must be > 0"),
        "frame_stride": (
            dict(tasks=["grasp-shape"], run={"frame_stride": 0}),
            None,
            "frame_stride must be an integer >= 1",
        ),
        "unknown setting": (dict(run={"epoch": 3}), None, "unknown run settings ['epoch']"),
        "manual without dir": (dict(methods=["manual"]), None, "--manual-dir"),
        "out is a file": (dict(out=str(tmp / "file")), None, "is an existing file"),
        "out under a file": (dict(out=str(tmp / "file" / "exp")), None, "is a file"),
        "out is a store": (dict(out=str(store)), None, "inside the data store"),
        "out in a store": (dict(out=str(store / "exp")), None, "inside the data store"),
    }


BAD_CASES = list(_bad_grids(Path("x")))


@pytest.mark.parametrize("case", BAD_CASES)
def test_a_bad_grid_fails_before_anything_is_written(tmp_path, case):
    (tmp_path / "file").write_text("x")
    (tmp_path / "store.zarr").mkdir()
    (tmp_path / "store.zarr" / "zarr.json").write_text("{}")
    overrides, workers, text = _bad_grids(tmp_path)[case]
    before = _snapshot(tmp_path)
    grid = _grid(tmp_path / "exp", **overrides)
    with pytest.raises(ValueError) as err:
        run_grid(grid, workers=workers, progress=False)
    message = str(err.value)
    assert "\n" not in message and text in message, message
    assert _snapshot(tmp_path) == before  # no grid.json, no data, no run folder


@pytest.mark.parametrize(
    "flags, text",
    [
        (["--methods", "learned", "bogus"], "methods"),
        (["--epochs", "-1"], "epochs"),
        (["--workers", "0"], "workers"),
        (["--noise", "-1"], "noise"),
    ],
)
def test_experiment_cli_rejects_a_bad_flag_at_once(tmp_path, capsys, flags, text):
    out = tmp_path / "exp"
    args = ["experiment", "--robots", "biped2d", "--budgets", "3", "--seeds", "1"]
    args += ["--profile", "smoke", "--out", str(out), *flags]
    if "--methods" not in flags:
        args += ["--methods", "random"]
    assert main(args) == 2  # whether the parser or `validate_grid` catches it
    line = _one_line(capsys.readouterr().err)
    assert "error:" in line and text in line
    assert not out.exists()  # no grid.json, no data


def test_experiment_cli_refuses_an_out_inside_a_data_store(motion_store, tmp_path, capsys):
    store = tmp_path / "copy.zarr"
    shutil.copytree(motion_store, store)
    before = _snapshot(store)
    args = ["experiment", "--robots", "biped2d", "--budgets", "3", "--methods", "random"]
    args += ["--seeds", "1", "--profile", "smoke", "--out", str(store / "exp")]
    assert main(args) == 2
    assert "inside the data store" in _one_line(capsys.readouterr().err)
    assert _snapshot(store) == before


def test_a_good_grid_and_its_runs_validate(tmp_path):
    from softsense.experiments.validation import validate_grid

    grid = _grid(tmp_path / "exp", methods=["learned", "random", "full"], budgets=[3, 32])
    validate_grid(grid, workers=2)
    assert not (tmp_path / "exp").exists()
    with pytest.raises(ValueError, match="epochs must be >= 1 for the learned method"):
        _cfg("x", "learned", epochs=0)
    assert _cfg("x", "random", epochs=0).fixed_epochs == 1  # a fixed placement may


# ----------------------------------------------------------------------------- progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_train_run_shows_its_phases_and_epochs_on_a_terminal_only(
    motion_store, tmp_path, monkeypatch
):
    cfg = _cfg(motion_store, "learned", warmup_epochs=1, max_sparsify_epochs=2)
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    shown_run = train_run(cfg, tmp_path / "a", progress=True)
    shown = term.getvalue()
    for text in ("biped2d learned tau=3 seed=0", "loading data", "building", "phase=finetune"):
        assert text in shown, text
    assert "/4" in shown  # epochs out of the most this run can train (1 + 2 + 1)
    pipe = io.StringIO()  # not a terminal: quiet
    monkeypatch.setattr(sys, "stderr", pipe)
    quiet_run = train_run(cfg, tmp_path / "b", progress=True)
    assert pipe.getvalue() == ""
    assert _metrics_without_time(shown_run) == _metrics_without_time(quiet_run)
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    train_run(_cfg(motion_store), tmp_path / "c", progress=True)
    assert "placing sensors" in term.getvalue() and "2/2" in term.getvalue()


def test_the_grid_bar_says_which_run_trains(motion_store, tmp_path, monkeypatch):
    out = tmp_path / "exp"
    grid = _grid(out, methods=["random"], run={"epochs": 1, "max_sparsify_epochs": 1})
    grid.data_dir = str(tmp_path / "data")
    (tmp_path / "data").mkdir()
    shutil.copytree(motion_store, tmp_path / "data" / "biped2d-motion-smoke.zarr")
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    run_grid(grid, workers=1, progress=True)
    shown = term.getvalue()
    assert "training runs/biped2d/random/tau3/seed0" in shown
    assert "loading data" in shown  # the run's own bar, in this process
    assert len(finished_runs(out)) == 1
