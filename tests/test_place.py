"""``softsense place ROBOT --budget N --out DIR`` (issue 18, items 1 and 6): the answer's files,
the choice on validation only, resuming, refusing other settings, the CLI's checks, and a
library robot placed as ``softsense experiment`` places it.

One finished place folder (the example finger of examples/own_robot, smoke profile, tiny
epochs, one worker) is shared by the module (`placed`); a test that changes a folder works on
a copy of it.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from softsense.cli import main
from softsense.experiments.config import GridConfig, RunSettings
from softsense.experiments.layout import read_json, run_dir
from softsense.experiments.place import SETTINGS_FILE, place
from softsense.experiments.place_answer import LearnedRun, choose_run

ROOT = Path(__file__).resolve().parents[1]
FINGER = ROOT / "examples" / "own_robot" / "finger.toml"
BUDGET, SEEDS, PROFILE = 3, 2, "smoke"
EPOCHS = {"epochs": 2, "warmup_epochs": 1, "max_sparsify_epochs": 3}
FLAGS = ["--profile", PROFILE, "--seeds", str(SEEDS), "--workers", "1"]
FLAGS += ["--epochs", "2", "--warmup-epochs", "1", "--max-sparsify-epochs", "3"]
METHODS = ("learned", "random", "qr")
PNG = b"\x89PNG\r\n\x1a\n"


def place_cli(robot, out, *extra: str, budget: int = BUDGET) -> tuple[int, str, str]:
    """``softsense place ROBOT --budget N --out OUT`` with the module's flags (then ``extra``)
    in this process: (exit code, stdout, stderr)."""
    out_buf, err_buf = io.StringIO(), io.StringIO()
    argv = ["place", str(robot), "--budget", str(budget), "--out", str(out), *FLAGS, *extra]
    with contextlib.redirect_stdout(out_buf), contextlib.redirect_stderr(err_buf):
        code = main(argv)
    return code, out_buf.getvalue(), err_buf.getvalue()


def place_py(out, **changes) -> dict:
    """`place` with the module's settings, ``changes`` replacing some."""
    kwargs = dict(robot=FINGER, budget=BUDGET, profile=PROFILE, seeds=SEEDS, workers=1)
    kwargs["run"] = RunSettings(**EPOCHS)
    kwargs.update(changes)
    return place(kwargs.pop("robot"), kwargs.pop("budget"), out, progress=False, **kwargs)


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folder``: relative path -> (size, mtime in ns)."""
    return {
        p.relative_to(folder).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def grid_of(out: Path) -> Path:
    return out / "grid"


def run_folders(out: Path) -> list[Path]:
    return [run_dir(grid_of(out), "finger", m, BUDGET, s) for m in METHODS for s in range(SEEDS)]


@pytest.fixture(scope="module")
def placed(tmp_path_factory) -> tuple[Path, dict]:
    """A finished ``softsense place examples/own_robot/finger.toml`` folder and the JSON line
    the command printed."""
    out = tmp_path_factory.mktemp("place") / "finger"
    code, stdout, stderr = place_cli(FINGER, out)
    assert code == 0, stderr
    assert [line.split()[2] for line in stderr.splitlines() if "] " in line][:3] == [
        "[1/3]",
        "[2/3]",
        "[3/3]",
    ]
    return out, json.loads(stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------- outputs


def test_placement_json_holds_n_sensors_of_the_robot(placed):
    from softsense.data.store import open_dataset
    from softsense.robots import resolve_robot

    out, printed = placed
    answer = read_json(out / "placement.json")
    assert answer["robot"] == "finger" and answer["budget"] == BUDGET
    assert answer["method"] == "learned" and answer["profile"] == PROFILE
    assert len(answer["particle_indices"]) == BUDGET
    assert len(set(answer["particle_indices"])) == BUDGET
    assert len(answer["candidate_indices"]) == BUDGET == len(answer["rest_positions"])
    store = open_dataset(out / "data" / f"finger-motion-{PROFILE}.zarr")
    candidates = store.meta["candidates"]
    assert answer["particle_indices"] == [int(candidates[c]) for c in answer["candidate_indices"]]
    robot = resolve_robot(FINGER)
    np.testing.assert_allclose(
        answer["rest_positions"], robot.x[answer["particle_indices"]], rtol=0, atol=1e-6
    )
    for key in ("validation_error", "test_error"):
        assert isinstance(answer[key], float) and math.isfinite(answer[key]), key
    assert answer["split_unit"] == "trajectory"  # smoke: 2 restarts, split by trajectory
    # The command's stdout line is the same answer.
    for key in ("robot", "budget", "seed", "particle_indices", "test_error"):
        assert printed[key] == answer[key], key


def test_the_answer_is_the_learned_run_of_lowest_validation_error(placed):
    out, _ = placed
    answer = read_json(out / "placement.json")
    val = [
        read_json(run_dir(grid_of(out), "finger", "learned", BUDGET, s) / "metrics.json")[
            "best_val_error"
        ]
        for s in range(SEEDS)
    ]
    assert answer["seed"] == int(np.argmin(val))
    assert answer["validation_error"] == pytest.approx(min(val), rel=1e-12)
    chosen = run_dir(grid_of(out), "finger", "learned", BUDGET, answer["seed"])
    assert answer["candidate_indices"] == read_json(chosen / "placement.json")["indices"]


def test_picture_and_reports_are_written_and_compare_the_methods(placed):
    out, _ = placed
    assert (out / "placement.png").read_bytes()[:8] == PNG
    md = (out / "report.md").read_text(encoding="utf-8")
    html = (out / "report.html").read_text(encoding="utf-8")
    for text in (md, html):
        for method in METHODS:
            assert re.search(rf"\b{method}\b", text), method
    assert md.startswith("# softsense place: finger, tau = 3")
    assert "split by trajectory" in md  # the smoke profile says its test error is optimistic
    assert "<html" in html.lower() or "<table" in html.lower()


def test_the_observer_is_exported(placed):
    pytest.importorskip("onnxruntime")  # the export extra, as tests/test_export.py guards it
    out, _ = placed
    answer = read_json(out / "placement.json")
    assert (out / "observer" / "observer.onnx").stat().st_size > 0
    info = read_json(out / "observer" / "observer.json")
    assert info["seed"] == answer["seed"]
    assert info["inputs"][0]["sensor_indices"] == answer["candidate_indices"]


# ------------------------------------------------------------------- chosen by validation


def _run(seed: int, val, test) -> LearnedRun:
    metrics = {"best_val_error": val, "test_error_at_best_val": test}
    return LearnedRun(seed, Path(f"seed{seed}"), metrics)


def test_choose_run_reads_the_validation_error_never_the_test_error():
    runs = [_run(0, 0.5, 0.1), _run(1, 0.2, 0.9), _run(2, 0.3, 0.05)]
    assert choose_run(runs).seed == 1  # the lowest test error (seed 2) is not chosen
    assert choose_run(list(reversed(runs))).seed == 1  # nor does the order matter


def test_choose_run_takes_the_lowest_seed_on_a_tie_and_never_nan():
    assert choose_run([_run(2, 0.3, 0.1), _run(1, 0.3, 0.2), _run(3, 0.4, 0.0)]).seed == 1
    assert choose_run([_run(0, math.nan, 0.0), _run(1, 0.7, 0.9)]).seed == 1
    assert choose_run([_run(0, None, 0.0), _run(1, 0.7, 0.9)]).seed == 1  # missing
    with pytest.raises(ValueError, match="no learned run recorded a finite validation") as e:
        choose_run([_run(0, math.nan, 0.1), _run(1, math.nan, 0.2)])
    assert "\n" not in str(e.value)


# ----------------------------------------------------------------------------- resumable


def test_a_rerun_trains_nothing_and_a_lost_done_marker_is_finished(placed, tmp_path):
    source, _ = placed
    out = tmp_path / "copy"
    shutil.copytree(source, out)  # keeps the mtimes
    before = snapshot(out)
    answer = read_json(out / "placement.json")
    metrics = {f: read_json(f / "metrics.json") for f in run_folders(out)}
    assert all((f / "done").is_file() for f in metrics)

    assert place_cli(FINGER, out)[0] == 0
    after = snapshot(out)
    trained = [k for k in before if k.startswith(("grid/runs/", "data/")) and after[k] != before[k]]
    assert trained == []  # no run retrained, no data item regenerated
    assert read_json(out / "placement.json") == answer

    lost = run_dir(grid_of(out), "finger", "learned", BUDGET, 1)
    (lost / "done").unlink()
    assert place_cli(FINGER, out)[0] == 0
    assert (lost / "done").is_file()
    assert read_json(lost / "metrics.json")["best_val_error"] == pytest.approx(
        metrics[lost]["best_val_error"], rel=1e-6
    )
    again = snapshot(out)
    others = [f for f in run_folders(out) if f != lost]
    for f in others:
        key = (f / "metrics.json").relative_to(out).as_posix()
        assert again[key] == before[key], key  # only the unfinished run trained
    assert read_json(out / "placement.json") == answer


# ------------------------------------------------------------------------------ refusals


def _changes(message: str) -> list[str]:
    """The setting names a refusal lists (``name: old -> new; ...``)."""
    listed = re.search(r"made with other settings \((.*)\); rerun", message).group(1)
    return [item.split(":")[0] for item in listed.split("; ")]


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"budget": 4}, ["budget"]),
        ({"seeds": 3}, ["seeds"]),
        ({"profile": "quick"}, ["profile"]),
        ({"run": RunSettings(**{**EPOCHS, "epochs": 3})}, ["run.epochs"]),
        ({"objective": "explore"}, ["objective"]),
        ({"robot": ROOT / "examples" / "robots" / "starfish.toml"}, ["robot", "robot_fingerprint"]),
    ],
    ids=["budget", "seeds", "profile", "epochs", "objective", "robot"],
)
def test_another_setting_in_the_same_out_is_refused_and_writes_nothing(placed, change, named):
    out, _ = placed
    before = snapshot(out)
    with pytest.raises(ValueError, match="holds a placement made with other settings") as e:
        place_py(out, **change)
    message = str(e.value)
    assert "\n" not in message and "choose another --out" in message
    assert _changes(message) == named
    assert snapshot(out) == before


def test_an_edited_spec_of_the_same_name_is_another_robot(placed, tmp_path):
    out, _ = placed
    edited = tmp_path / "finger.toml"
    text = FINGER.read_text(encoding="utf-8")
    assert "E = 1.0e5" in text
    edited.write_text(text.replace("E = 1.0e5", "E = 1.2e5"), encoding="utf-8")
    before = snapshot(out)
    code, _, stderr = place_cli(edited, out)
    assert code == 2 and stderr.count("\n") == 1
    assert stderr.startswith("softsense: error: ") and _changes(stderr) == ["robot_fingerprint"]
    assert snapshot(out) == before


def test_a_changed_flag_is_refused_by_the_cli_in_one_line(placed):
    out, _ = placed
    before = snapshot(out)
    code, stdout, stderr = place_cli(FINGER, out, "--epochs", "3")
    assert code == 2 and stdout == "" and stderr.count("\n") == 1
    assert stderr.startswith("softsense: error: ")
    assert _changes(stderr) == ["run.epochs"] and "run.epochs: 2 -> 3" in stderr
    assert snapshot(out) == before


def test_a_folder_not_made_by_place_is_refused(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    code, _, stderr = place_cli(FINGER, out)
    assert code == 2 and stderr.count("\n") == 1
    assert stderr.startswith("softsense: error: ") and "not written by softsense place" in stderr
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


# ----------------------------------------------------------------------------------- CLI


def test_help_names_the_phases_and_the_outputs(capsys):
    assert main(["place", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for phrase in ("(1) motion data", "(2) an experiment grid", "(3) the answer"):
        assert phrase in text, phrase
    for name in ("placement.json", "placement.png", "report.md", "report.html", "observer/"):
        assert f"DIR/{name}" in text, name
    for flag in ("--budget", "--objective", "--spacing", "--poisson", "--density", "--clamp"):
        assert flag in text, flag


@pytest.mark.parametrize(
    ("budget", "prefix", "text"),
    [
        ("0", "softsense place: error: ", "argument --budget: expected an integer in [1,"),
        ("33", "softsense: error: ", "--budget 33 exceeds the 32 candidate sensors of finger"),
    ],
    ids=["zero", "more-than-the-candidates"],
)
def test_a_bad_budget_exits_2_in_one_line(tmp_path, budget, prefix, text):
    out = tmp_path / "out"
    code, stdout, stderr = place_cli(FINGER, out, budget=budget)
    assert code == 2 and stdout == "" and stderr.count("\n") == 1
    assert stderr.startswith(prefix) and text in stderr
    assert not out.exists()


def test_a_mesh_without_spacing_exits_2_in_one_line(tmp_path):
    import trimesh

    mesh = tmp_path / "block.stl"
    trimesh.creation.box(extents=(0.04, 0.04, 0.04)).export(mesh)
    out = tmp_path / "out"
    code, _, stderr = place_cli(mesh, out, "--groups", "2")
    assert code == 2 and stderr.count("\n") == 1
    assert stderr.startswith("softsense: error: ") and "needs spacing (--spacing)" in stderr
    assert not out.exists()


@pytest.mark.parametrize(
    ("flags", "text"),
    [
        # (the last --budget counts: 2 passes its check, the robot's is next)
        (["--spacing", "0.01", "--budget", "2"], "robot block has no actuator groups"),
        (["--spacing", "0.01", "--groups", "2", "--poisson", "0.6"], "nu must lie in (-1, 0.5)"),
        (
            ["--spacing", "0.01", "--groups", "2", "--density", "1e6"],
            "Material density = 1000000.0 kg/m^3 is out of range",
        ),
    ],
    ids=["no-groups", "poisson", "density"],
)
def test_every_mesh_flag_reaches_the_mesh(tmp_path, flags, text):
    """The mesh flags are `resolve_robot`'s options: each is read (a bad value is refused by
    the material's own check), and with valid ones the robot builds."""
    import trimesh

    mesh = tmp_path / "block.stl"
    trimesh.creation.box(extents=(0.04, 0.04, 0.04)).export(mesh)
    out = tmp_path / "out"
    code, _, stderr = place_cli(mesh, out, *flags, budget=33)
    assert code == 2 and stderr.count("\n") == 1
    assert stderr.startswith("softsense: error: ") and text in stderr, stderr
    assert not out.exists()


def test_a_small_mesh_offers_its_unclamped_particles_as_candidates(tmp_path):
    """With every mesh flag given, the mesh builds (clamped at its base), and a budget above
    its unclamped particles (fewer than the profile's 32 candidates) is refused naming them."""
    import trimesh

    from softsense.robots import resolve_robot

    mesh = tmp_path / "block.stl"
    trimesh.creation.box(extents=(0.04, 0.04, 0.04)).export(mesh)
    options = dict(spacing=0.0134, groups=2, clamp="bottom", poisson=0.35, density=1100.0)
    options.update(youngs=1e5, scale=1.0)
    robot = resolve_robot(mesh, **options)
    free = robot.num_particles - len(robot.clamped_indices)
    assert 0 < free < 32  # the clamp took the bottom layers
    flags = [f"--{key}={value}" for key, value in options.items()]
    out = tmp_path / "out"
    code, _, stderr = place_cli(mesh, out, *flags, budget=free + 1)
    assert code == 2 and stderr.count("\n") == 1
    assert stderr.startswith("softsense: error: ")
    assert f"--budget {free + 1} exceeds the {free} candidate sensors of block" in stderr
    assert not out.exists()


# ------------------------------------------------------------------------- library robot


def test_a_library_robot_is_placed_as_the_experiment_grid_places_it(tmp_path):
    """Issue 18: a library robot through place gives the placement ``softsense experiment
    --robots arm2d --methods learned --budgets 2 --seeds 1`` gives with the same settings."""
    from softsense.experiments.runner import run_grid

    # init_theta = 0.1 makes rounding leave every sensor off, so the greedy completion picks
    # the 2 sensors on the data (with the default 0.95 and a few epochs the first candidates
    # stay on whatever the data).
    run = RunSettings(**EPOCHS, init_theta=0.1)
    answer = place("arm2d", 2, tmp_path / "place", profile=PROFILE, seeds=1, run=run, workers=1)
    grid = GridConfig(
        robots=["arm2d"],
        budgets=[2],
        methods=["learned"],
        seeds=1,
        profile=PROFILE,
        out=str(tmp_path / "experiment"),
        run=run,
    )
    run_grid(grid, workers=1, progress=False)
    folder = run_dir(grid.out, "arm2d", "learned", 2, 0)
    assert answer["candidate_indices"] == read_json(folder / "placement.json")["indices"]
    assert answer["candidate_indices"] != [0, 1]  # chosen on the data, not by the order
    metrics = read_json(folder / "metrics.json")
    assert answer["validation_error"] == pytest.approx(metrics["best_val_error"], rel=1e-6)
    assert answer["problem"] == "arm2d" and read_json(tmp_path / "place" / SETTINGS_FILE)[
        "robot"
    ] == ("arm2d")
