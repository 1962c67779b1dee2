"""The task registry: each learning task answers for itself, and a new task is one class plus
its registry entry (issue 16, item 1)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from softsense.experiments import GridConfig, RunConfig, plan_runs
from softsense.experiments.tasks import (
    DEFAULT_TASK,
    TASKS,
    GraspShapeTask,
    GraspStiffnessTask,
    LearningTask,
    ProprioceptionTask,
    get_task,
    make_task,
    task_of_problem,
)
from softsense.experiments.validation import validate_grid

SRC = Path(__file__).resolve().parents[1] / "src" / "softsense"

#: Today's per-task defaults (config.TASK_DEFAULTS before the tasks held them).
PROPRIOCEPTION_DEFAULTS = {
    "epochs": 150,
    "max_sparsify_epochs": 200,
    "w_s": 1.0,
    "batch_size": 16,
    "lr": 1e-3,
    "reading_scale": "channel",
    "augment_noise": 0.5,
}
TACTILE_DEFAULTS = {
    "epochs": 60,
    "max_sparsify_epochs": 100,
    "w_s": 0.01,
    "batch_size": 8,
    "lr": 5e-4,
    "reading_scale": "sensor",
    "augment_noise": 0.0,
}


def test_the_registry_lists_exactly_the_three_tasks():
    assert list(TASKS) == ["proprioception", "grasp-shape", "grasp-stiffness"]
    assert [type(t) for t in TASKS.values()] == [
        ProprioceptionTask,
        GraspShapeTask,
        GraspStiffnessTask,
    ]
    assert all(isinstance(t, LearningTask) and TASKS[t.name] is t for t in TASKS.values())
    assert DEFAULT_TASK == "proprioception" and RunConfig.task == DEFAULT_TASK
    assert make_task is get_task and get_task("grasp-shape") is TASKS["grasp-shape"]
    with pytest.raises(ValueError, match="unknown task 'juggling'; choose one of proprioception"):
        get_task("juggling")


@pytest.mark.parametrize(
    "name, kind, robot, profile_module, defaults, metrics, exportable",
    [
        ("proprioception", "motion", None, "motion", PROPRIOCEPTION_DEFAULTS,
         ("test_position_rmse_mm", "test_velocity_rmse_mm_s", "test_position_error",
          "test_velocity_error", "test_body_position_rmse_mm"), True),
        ("grasp-shape", "grasp-shape", "gripper2d", "grasp", TACTILE_DEFAULTS, ("confusion",),
         False),
        ("grasp-stiffness", "grasp-stiffness", "gripper2d", "grasp", TACTILE_DEFAULTS,
         ("test_log10_E_rmse",), False),
    ],
)  # fmt: skip
def test_each_task_answers_as_the_scattered_checks_did(
    name, kind, robot, profile_module, defaults, metrics, exportable
):
    from softsense.data import grasp, motion

    task = TASKS[name]
    assert (task.dataset_kind, task.robot, task.exportable) == (kind, robot, exportable)
    assert task.defaults == defaults and task.metrics == metrics
    profiles = {"motion": motion, "grasp": grasp}[profile_module].PROFILES
    assert task.profiles() is profiles
    assert task.candidates("smoke") == profiles["smoke"].candidates
    with pytest.raises(ValueError, match="unknown profile 'huge'; choose one of smoke"):
        task.candidates("huge")
    if robot is None:  # filed under each robot, a motion store per robot
        assert task.problems(["arm2d", "biped2d"]) == [("arm2d", "arm2d"), ("biped2d", "biped2d")]
        assert task.dataset_file("arm2d", "quick") == "arm2d-motion-quick.zarr"
        assert task.dataset_robot("arm2d") == "arm2d"
        assert task.body() is None  # the report draws the library robot named after the problem
    else:  # filed under the task on gripper2d, whatever the grid's robots
        assert task.problems(["arm2d", "biped2d"]) == [("gripper2d", name)]
        assert task.dataset_file(name, "quick") == f"{name}-quick.zarr"
        assert task.dataset_robot("gripper2d") is None  # the grasp kinds build their own
    assert RunConfig(robot=robot or "arm2d", method="random", budget=3, seed=0, data="",
                     task=name).problem == (name if robot else "arm2d")  # fmt: skip


def test_the_grasp_tasks_draw_the_gripper_as_their_datasets_build_it():
    from softsense.data.grasp import GRIPPER_PARAMS
    from softsense.robots import make_robot

    body = TASKS["grasp-shape"].body()
    np.testing.assert_array_equal(body, make_robot("gripper2d", **GRIPPER_PARAMS).x)
    assert not np.array_equal(body, make_robot("gripper2d").x)  # not the library default


def test_which_settings_apply_to_each_task():
    run = {"frame_stride": 3, "reading_scale": "sensor", "noise": 0.01}
    assert TASKS["proprioception"].settings(run) == {"noise": 0.01}
    assert TASKS["proprioception"].settings({"reading_scale": "channel"}) == {
        "reading_scale": "channel"
    }
    assert TASKS["proprioception"].settings({"reading_scale": "bogus"}) == {
        "reading_scale": "bogus"
    }
    for name in ("grasp-shape", "grasp-stiffness"):
        assert TASKS[name].settings(run) == run and TASKS[name].settings(run) is not run
    base = dict(robot="arm2d", method="random", budget=3, seed=0, data="")
    with pytest.raises(ValueError, match="frame_stride subsamples the frames of a grasp"):
        RunConfig(**base, frame_stride=2)
    with pytest.raises(ValueError, match="reading_scale='sensor' is implemented for the tactile"):
        RunConfig(**base, reading_scale="sensor")
    with pytest.raises(ValueError, match="reading_scale must be one of"):
        RunConfig(**base, reading_scale="bogus")
    tactile = RunConfig(**(base | {"robot": "gripper2d"}), task="grasp-shape", frame_stride=2)
    assert (tactile.frame_stride, tactile.reading_scale) == (2, "sensor")


@pytest.mark.parametrize("name", list(TASKS))
def test_a_run_takes_its_task_defaults_for_what_it_leaves_unset(name):
    cfg = RunConfig(robot="gripper2d", method="random", budget=3, seed=0, data="", task=name)
    assert {k: getattr(cfg, k) for k in TASKS[name].defaults} == TASKS[name].defaults
    mine = RunConfig(
        robot="gripper2d", method="random", budget=3, seed=0, data="", task=name, epochs=2, lr=0.5
    )
    assert (mine.epochs, mine.lr, mine.batch_size) == (2, 0.5, TASKS[name].defaults["batch_size"])


def test_the_report_finds_the_task_of_a_problem():
    assert task_of_problem("grasp-shape") is TASKS["grasp-shape"]
    assert task_of_problem("grasp-stiffness") is TASKS["grasp-stiffness"]
    assert task_of_problem("arm2d") is TASKS["proprioception"]
    assert task_of_problem("proprioception") is TASKS["proprioception"]  # a robot of that name
    assert task_of_problem("arm2d", "grasp-stiffness") is TASKS["grasp-stiffness"]  # recorded
    assert task_of_problem("grasp-shape", "juggling") is TASKS["grasp-shape"]  # unknown: by name


def test_only_an_exportable_task_exports(tmp_path):
    from softsense.experiments.export import RunFolderError, load_observer
    from softsense.experiments.layout import write_json

    for name in ("done", "model.pt", "placement.json", "normalization.npz"):
        (tmp_path / name).write_bytes(b"")
    write_json(tmp_path / "model.json", {"task": "grasp-shape"})
    with pytest.raises(RunFolderError, match="'grasp-shape' run; only proprioception runs can be"):
        load_observer(tmp_path)
    write_json(tmp_path / "model.json", {"task": "juggling"})
    with pytest.raises(RunFolderError, match="'juggling' run; only proprioception runs"):
        load_observer(tmp_path)


def test_importing_the_tasks_needs_no_torch():
    code = "import sys, softsense.experiments.tasks; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_no_task_name_checks_outside_the_task_classes():
    """Issue 16's done-criterion: no ``task ==`` / ``startswith("grasp`` outside tasks/."""
    pattern = re.compile(r'task [!=]=|startswith\("grasp')
    found = [
        f"{path.relative_to(SRC)}:{n}"
        for path in SRC.rglob("*.py")
        if "tasks" not in path.relative_to(SRC).parts
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if pattern.search(line)
    ]
    assert found == []


# ----------------------------------------------------------------------------- a fourth task


class PokeTask(LearningTask):
    """A planted task: its own name, profile, defaults and a setting it refuses."""

    name = "poke"
    dataset_kind = "grasp-shape"
    robot = "gripper2d"
    defaults = {
        "epochs": 7,
        "max_sparsify_epochs": 3,
        "w_s": 0.5,
        "batch_size": 4,
        "lr": 2e-3,
        "reading_scale": "channel",
    }

    def profiles(self) -> dict:
        return {"tiny": SimpleNamespace(candidates=12)}

    def check(self, cfg) -> None:
        if cfg.noise > 0:
            raise ValueError("poke reads noiseless sensors only")

    def settings(self, run: dict) -> dict:
        return {k: v for k, v in run.items() if k != "latent"}


@pytest.fixture
def poke(monkeypatch):
    """PokeTask registered for one test (the registry is restored after it)."""
    task = PokeTask()
    monkeypatch.setitem(TASKS, task.name, task)
    return task


def _grid(tmp_path, **change) -> GridConfig:
    grid = dict(robots=[], budgets=[3], methods=["random", "full"], seeds=2, profile="tiny",
                tasks=["poke"], out=str(tmp_path / "exp"))  # fmt: skip
    return GridConfig(**(grid | change))


def test_a_planted_task_is_validated_and_planned_by_the_grid(poke, tmp_path):
    grid = _grid(tmp_path, run={"latent": 0, "warmup_epochs": 1})  # latent 0 does not apply
    validate_grid(grid)
    runs = plan_runs(grid)
    assert len(runs) == 2 * 2  # random at tau 3 and full at its 12 candidates, 2 seeds
    assert {(r.task, r.robot, r.problem) for r in runs} == {("poke", "gripper2d", "poke")}
    assert sorted({r.budget for r in runs}) == [3, 12]
    assert {(r.epochs, r.batch_size, r.lr, r.latent, r.warmup_epochs) for r in runs} == {
        (7, 4, 2e-3, 8, 1)
    }
    assert {Path(r.data).name for r in runs} == {"poke-grasp-shape-tiny.zarr"}
    assert (
        RunConfig(robot="gripper2d", method="qr", budget=3, seed=0, data="", task="poke").w_s == 0.5
    )


def test_a_planted_task_refuses_through_the_grids_validation(poke, tmp_path):
    with pytest.raises(ValueError, match="poke reads noiseless sensors only"):
        validate_grid(_grid(tmp_path, run={"noise": 0.1}))
    with pytest.raises(ValueError, match="exceed the 12 candidate sensors of the 'tiny' poke"):
        validate_grid(_grid(tmp_path, budgets=[13]))
    with pytest.raises(ValueError, match="unknown profile 'tiny' for proprioception"):
        validate_grid(_grid(tmp_path, robots=["arm2d"], tasks=["poke", "proprioception"]))
    with pytest.raises(ValueError, match="missing: poke-tau3.json"):
        validate_grid(_grid(tmp_path, methods=["manual"], manual_dir=str(tmp_path)))
    (tmp_path / "poke-tau3.json").write_text("{}")
    validate_grid(_grid(tmp_path, methods=["manual"], manual_dir=str(tmp_path)))
    assert not (tmp_path / "exp").exists()  # validation writes nothing


def test_without_its_registry_entry_a_task_is_unknown(tmp_path):
    with pytest.raises(ValueError, match=r"unknown tasks \['poke'\]"):
        validate_grid(_grid(tmp_path))
    with pytest.raises(ValueError, match="unknown task 'poke'"):
        RunConfig(robot="gripper2d", method="qr", budget=3, seed=0, data="", task="poke")
