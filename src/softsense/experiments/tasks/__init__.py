"""The learning tasks an experiment run can train, one class each, and their registry.

`TASKS` maps a task's name to its `LearningTask`: everything the rest of softsense knows of a
task is asked of it there -- its dataset kind, profiles and robot (`runner` generates and
files a grid's runs with them), its default settings and which settings apply (`config`),
how it loads its data, builds, trains, scores and finishes a network (`train.train_run` is
one loop for all of them), its report section (`report`) and whether it exports (`export`).

- ``proprioception`` (`proprioception.ProprioceptionTask`): motion stores of any robot.
- ``grasp-shape``, ``grasp-stiffness`` (`grasp.GraspShapeTask`, `grasp.GraspStiffnessTask`):
  grasp stores of gripper2d.

A new task is one module with a `LearningTask` subclass plus its line in `TASKS` (or a
`register_task` call). Importing this package imports neither torch nor the simulator.
"""

from __future__ import annotations

from .base import LearningTask, TaskData
from .grasp import GraspShapeTask, GraspStiffnessTask, GraspTask
from .proprioception import TRAVERSAL_VALUES, ProprioceptionTask, latent_traversal

__all__ = [
    "DEFAULT_TASK",
    "TASKS",
    "TRAVERSAL_VALUES",
    "GraspShapeTask",
    "GraspStiffnessTask",
    "GraspTask",
    "LearningTask",
    "ProprioceptionTask",
    "TaskData",
    "get_task",
    "latent_traversal",
    "make_task",
    "per_sensor_scaled",
    "register_task",
    "task_of_problem",
]

#: Every task by name, in the order they are listed.
TASKS: dict[str, LearningTask] = {
    task.name: task for task in (ProprioceptionTask(), GraspShapeTask(), GraspStiffnessTask())
}
#: The task of a run or grid that names none (and of run folders written before tasks).
DEFAULT_TASK = ProprioceptionTask.name


def register_task(task: LearningTask) -> LearningTask:
    """Add ``task`` to `TASKS` under its name (replacing a task of that name); returns it."""
    if not task.name:
        raise ValueError(f"{type(task).__name__} has no name")
    TASKS[task.name] = task
    return task


def get_task(name: str) -> LearningTask:
    """The registered task ``name``; ValueError naming the tasks when there is none."""
    try:
        return TASKS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown task {name!r}; choose one of {', '.join(TASKS)}") from None


#: The name `train` and older callers use.
make_task = get_task


def task_of_problem(problem: str, recorded: str | None = None) -> LearningTask:
    """The task whose runs are filed under ``problem``: ``recorded`` (the ``task`` of a run's
    ``config.json``) when it is registered, else the fixed-robot task named ``problem``, else
    the task that names its problems after their robots (`DEFAULT_TASK`)."""
    if recorded in TASKS:
        return TASKS[recorded]
    task = TASKS.get(problem)
    if task is not None and task.robot is not None:
        return task
    return TASKS[DEFAULT_TASK]


def __getattr__(name: str):
    """``per_sensor_scaled`` (imports torch) on first use."""
    if name == "per_sensor_scaled":
        from .tensors import per_sensor_scaled

        return per_sensor_scaled
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
