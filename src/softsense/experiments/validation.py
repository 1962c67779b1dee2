"""Checks of a whole experiment grid before any work starts (`validate_grid`), and of the
folders it writes (`check_output_folder`). A run's own settings are checked by `RunConfig`
itself (`config`); here the grid's lists, budgets against the profiles' candidates, every
task x method combination, the manual placement files and the output folders. Every failure is
a ValueError of one line: what is wrong and what is allowed. Nothing here writes a file."""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path

from ..placement.methods import FULL, MANUAL, METHODS
from .config import GridConfig, RunConfig, _is_int, run_settings
from .tasks import TASKS

__all__ = ["check_output_folder", "validate_grid"]


def _names(what: str, values: object, allowed) -> list:
    """``values`` as a list, or ValueError unless it is a non-empty list of ``allowed``."""
    if isinstance(values, str) or not isinstance(values, (list, tuple)) or not values:
        raise ValueError(f"{what} must be a non-empty list of {', '.join(allowed)}, got {values!r}")
    unknown = [v for v in values if v not in allowed]
    if unknown:
        raise ValueError(f"unknown {what} {unknown}; choose from {', '.join(allowed)}")
    return list(values)


def _zarr_store_at_or_above(path: Path) -> Path | None:
    """The nearest folder at or above ``path`` that is a Zarr store (``zarr.json``, or
    ``.zgroup`` / ``.zarray`` of Zarr 2), or None."""
    for folder in (path, *path.parents):
        if any((folder / f).is_file() for f in ("zarr.json", ".zgroup", ".zarray")):
            return folder
    return None


def check_output_folder(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a Path, or ValueError unless it is a folder softsense may write into or
    create: not an existing file, not inside (or equal to) a Zarr store, and under an
    existing, writable folder. Creates nothing."""
    p = Path(path).expanduser()
    full = Path(os.path.abspath(p))
    if p.exists() and not p.is_dir():
        raise ValueError(f"{what} {p} is an existing file, not a folder; pass a folder")
    store = _zarr_store_at_or_above(full)
    if store is not None:
        raise ValueError(
            f"{what} {p} lies inside the data store {store}; pass a folder outside any store"
        )
    parent = full
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{what} {p} cannot be created: {parent} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{what} {p} cannot be created: {parent} is not writable")
    return p


def validate_grid(grid: GridConfig, workers: int | None = None) -> None:
    """Check every setting of ``grid`` (and the worker count) before any work starts; raises
    ValueError (one line: what is wrong and what is allowed) and touches no file.

    Checks: tasks, methods and (for proprioception) robots are known names -- or, for a
    robot not in the library, that its finished store is there (`user_robot_store`); budgets are
    integers >= 1 and at most the profile's candidates; seeds >= 1; the profile exists for
    every task; ``workers`` >= 1 when given; ``run`` is a `RunSettings` (or a dict of only its
    fields), each valid for every task and method of the grid (epochs, estimator, rounding,
    noise, frame_stride, ...; see `RunConfig`); ``manual`` has its placement files; ``out``
    and ``data_dir`` are folders that can be written (see `check_output_folder`).
    """
    tasks = _names("tasks", grid.tasks, tuple(TASKS))
    methods = _names("methods", grid.methods, METHODS)
    if any(TASKS[t].robot is None for t in tasks):  # tasks that run on every grid robot
        _check_robots(grid, [TASKS[t] for t in tasks if TASKS[t].robot is None])
    budgets = grid.budgets
    if not isinstance(budgets, (list, tuple)) or not budgets:
        raise ValueError(f"budgets must be a non-empty list of integers >= 1, got {budgets!r}")
    bad = [b for b in budgets if not _is_int(b) or b < 1]
    if bad:
        raise ValueError(f"budgets must be integers >= 1 (sensors per run), got {bad}")
    if not _is_int(grid.seeds) or grid.seeds < 1:
        raise ValueError(f"seeds must be an integer >= 1 (seeds 0..N-1), got {grid.seeds!r}")
    if workers is not None and (not _is_int(workers) or workers < 1):
        raise ValueError(f"workers must be an integer >= 1 (processes), got {workers!r}")
    for task in tasks:
        profiles = TASKS[task].profiles()
        if grid.profile not in profiles:
            raise ValueError(
                f"unknown profile {grid.profile!r} for {task}; choose from {', '.join(profiles)}"
            )
        candidates = profiles[grid.profile].candidates
        too_many = [b for b in budgets if b > candidates]
        if too_many and any(m != FULL for m in methods):
            raise ValueError(
                f"budgets {too_many} exceed the {candidates} candidate sensors of the "
                f"{grid.profile!r} {task} profile; choose budgets from 1 to {candidates}"
            )
    shared = asdict(run_settings(grid.run))
    for task in tasks:
        robot = TASKS[task].robot or grid.robots[0]
        for method in methods:
            RunConfig(  # validates in __post_init__
                robot=robot,
                method=method,
                budget=max(budgets),
                seed=grid.seeds - 1,
                data="",
                task=task,
                manual="manual.json" if method == MANUAL else None,
                **TASKS[task].settings(shared),
            )
    if MANUAL in methods:
        _check_manual(grid, tasks)
    check_output_folder(grid.out, "out (--out)")
    if grid.data_dir:
        check_output_folder(grid.data_dir, "data_dir (--data-dir)")


def user_robot_store(grid: GridConfig, task, robot: str) -> Path:
    """Where the grid reads the store of ``robot`` for ``task`` (as `runner.dataset_path`:
    ``data_dir``, default ``OUT/data``, then `LearningTask.dataset_file`)."""
    base = Path(grid.data_dir) if grid.data_dir else Path(grid.out) / "data"
    return base / task.dataset_file(task.problem(robot), grid.profile)


def _check_robots(grid: GridConfig, tasks: list) -> None:
    """Every robot of ``grid.robots`` is a library robot, or a user robot (a spec, a mesh, a
    script's `Robot`) whose finished store the grid finds (`user_robot_store`): a motion
    store of that robot (``settings["robot"]``) and the grid's profile, every item done. The
    grid never generates a user robot's data: it cannot rebuild the robot from its name."""
    from ..robots import ROBOTS

    robots = grid.robots
    if isinstance(robots, str) or not isinstance(robots, (list, tuple)) or not robots:
        raise ValueError(
            f"robots must be a non-empty list of library robots ({', '.join(ROBOTS)}) or of "
            f"user robots with a store in --data-dir, got {robots!r}"
        )
    for robot in robots:
        if robot in ROBOTS:
            continue
        for task in tasks:
            _check_user_store(grid, task, robot, user_robot_store(grid, task, robot))


def _check_user_store(grid: GridConfig, task, robot: object, path: Path) -> None:
    """ValueError (one line) unless ``path`` holds the finished store of user robot
    ``robot`` for ``task`` at the grid's profile."""
    from ..robots import ROBOTS

    make = (
        f"softsense data generate {task.dataset_kind} --robot SPEC_OR_MESH --profile "
        f"{grid.profile} --out {path}"
    )
    if not isinstance(robot, str) or not (path.is_dir()):
        raise ValueError(
            f"unknown robot {robot!r}: not a library robot ({', '.join(ROBOTS)}) and no store "
            f"{path} of it; make one first ({make}, with the robot named {robot!r}) or pass "
            "--data-dir"
        )
    from ..data.store import open_dataset  # Zarr only when a user robot is named

    try:
        store = open_dataset(path)
    except ValueError as err:
        raise ValueError(f"robot {robot!r}: {err}") from None
    settings = store.settings if isinstance(store.settings, dict) else {}
    profile = settings.get("profile", {})
    problems = []
    if store.kind != task.dataset_kind:
        problems.append(f"it holds {store.kind} data, not {task.dataset_kind}")
    if settings.get("robot") != robot:
        problems.append(f"it holds robot {settings.get('robot')!r}, not {robot!r}")
    if isinstance(profile, dict) and profile.get("name") != grid.profile:
        problems.append(f"its profile is {profile.get('name')!r}, not {grid.profile!r}")
    if problems:
        raise ValueError(
            f"store {path} of robot {robot!r}: {'; '.join(problems)}; make it with the robot "
            f"named {robot!r} ({make}) or pass the --data-dir that holds it"
        )
    done = store.done_mask()
    if not done.all():
        raise ValueError(
            f"store {path} of robot {robot!r} is unfinished ({int(done.sum())} of {store.items} "
            f"items): finish it with the command that made it ({make})"
        )


def _check_manual(grid: GridConfig, tasks: list[str]) -> None:
    """Method ``manual`` needs ``manual_dir`` with one ``<problem>-tau<budget>.json`` per
    problem and budget."""
    if not grid.manual_dir:
        raise ValueError(
            "method 'manual' needs --manual-dir, a folder of placement JSON files named "
            "<robot or task>-tau<budget>.json (e.g. written with softsense pick)"
        )
    folder = Path(grid.manual_dir)
    if not folder.is_dir():
        raise ValueError(f"manual_dir (--manual-dir) {folder} is not a folder")
    fixed = [TASKS[t] for t in tasks if TASKS[t].robot is not None]
    problems = list(grid.robots) if len(fixed) < len(tasks) else []  # robot-named problems
    problems += [task.problem(task.robot) for task in fixed]
    missing = [
        f"{p}-tau{b}.json"
        for p in problems
        for b in grid.budgets
        if not (folder / f"{p}-tau{b}.json").is_file()
    ]
    if missing:
        raise ValueError(
            f"method 'manual' needs placement files in {folder} that are missing: "
            f"{', '.join(missing)}"
        )
