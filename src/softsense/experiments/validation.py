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

    Checks: tasks, methods and (for proprioception) robots are known names; budgets are
    integers >= 1 and at most the profile's candidates; seeds >= 1; the profile exists for
    every task; ``workers`` >= 1 when given; ``run`` is a `RunSettings` (or a dict of only its
    fields), each valid for every task and method of the grid (epochs, estimator, rounding,
    noise, frame_stride, ...; see `RunConfig`); ``manual`` has its placement files; ``out``
    and ``data_dir`` are folders that can be written (see `check_output_folder`).
    """
    tasks = _names("tasks", grid.tasks, tuple(TASKS))
    methods = _names("methods", grid.methods, METHODS)
    if any(TASKS[t].robot is None for t in tasks):  # tasks that run on every grid robot
        from ..robots import ROBOTS

        _names("robots", grid.robots, tuple(ROBOTS))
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
