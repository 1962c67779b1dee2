"""Typed configuration of one training run (any task) and of an experiment grid.

A `RunConfig` is saved as ``config.json`` next to the run's results; the run is reproducible
from it (dataset + seed). CLI flags of ``softsense experiment`` map onto `GridConfig`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields
from pathlib import Path

# The placement methods an experiment can compare (``learned`` is Algorithm 1): one registry,
# `softsense.placement.methods`; re-exported here for the callers of `METHODS`.
from ..placement.methods import FULL, LEARNED, MANUAL, METHODS
from .tasks import DEFAULT_TASK, TASKS

__all__ = [
    "METHODS",
    "READING_SCALES",
    "GridConfig",
    "RunConfig",
    "check_output_folder",
    "validate_grid",
]

#: How the network's input readings are standardised (`RunConfig.reading_scale`).
READING_SCALES = ("channel", "sensor")


@dataclass
class RunConfig:
    """One training run: a task on a dataset, a placement method, a budget and a seed.

    Attributes:
        robot: library robot name (the dataset's robot; gripper2d for the tactile tasks).
        method: one of `METHODS`.
        budget: tau, the number of sensors (ignored by ``full``, which uses all N).
        seed: seeds the network initialisation, the mask sampling, minibatch order and the
            ``random`` placement; the train/val/test split is fixed by ``split_seed`` so that
            every seed and method is scored on the same test trajectories (a paired design).
        data: path of the dataset store (``softsense data generate``): motion for
            proprioception, grasp-shape / grasp-stiffness for the tactile tasks.
        task: a registered task (`tasks.TASKS`: ``proprioception``, ``grasp-shape``,
            ``grasp-stiffness``); it also says which settings apply (`LearningTask.check`).
        manual: placement JSON file for ``method = "manual"``.
        epochs, max_sparsify_epochs, w_s, batch_size, lr, reading_scale: None = the task's
            default (`LearningTask.defaults`).
        epochs: the learned method's fine-tuning epochs after its placement is fixed
            (Algorithm 1's phase 2). Every fixed placement (all other methods) trains
            `fixed_epochs` = warmup + max_sparsify + epochs, the most a learned run can train
            in all, so no baseline's network trains less than Algorithm 1's.
        warmup_epochs, max_sparsify_epochs, w_s, w_s_growth, logit_lr, estimator:
            Algorithm 1 (see `softsense.placement.CoLearningConfig`). The defaults were chosen
            by an ablation on elephant2d, tau = 5 (docs/results.md): with the paper's
            estimator every theta fell together and no selection emerged; the
            straight-through estimator with w_s growing 2 % per epoch separates the sensors
            and ends by the paper's stopping rule.
        rounding, greedy_pool: how Algorithm 1 completes a rounding with fewer than tau
            sensors (`softsense.placement.CoLearningConfig`); ``greedy`` scores candidates by
            the phase-1 network's error (tactile: loss) on up to 512 frames or 64 grasps of
            the training split. Greedy is the default: on arm2d and elephant2d at tau = 5
            (3 seeds) it lowered the learned test error from 0.151 to 0.119 and from 0.408 to
            0.366 against ``theta`` (docs/results.md).
        frame_stride: tactile tasks only: the LSTM reads every ``frame_stride``-th recorded
            frame of a grasp (1: all of them, the paper). A learned tactile run's phase 1
            passes every frame of every grasp through the per-point MLP for all N candidates,
            so its cost falls by this factor.
        init_theta: every candidate's selection probability at the start (sigmoid of the
            initial logits W).
        batch_size: frames (proprioception) or grasps (tactile) per minibatch.
        lr: Adam learning rate of the networks (paper: 1e-3).
        w_r: weight of the VAE's KL term (paper: 1e-4).
        latent: VAE latent size (paper: 8).
        split_seed: seed of the split of trajectories into train/val/test (70/15/15).
        reading_scale: how the readings the network reads are standardised, with statistics of
            the training split: ``"channel"`` -- each channel (strain or strain rate along
            each axis) by its mean and std over every candidate, so a sensor where the body
            deforms more reads larger values; ``"sensor"`` -- each candidate's channels by
            that candidate's own mean and std over the training grasps and frames, as when
            every physical sensor is calibrated on its own (tactile tasks only; their
            default). Measured at tau = 5 on the paper grasp profile (docs/results.md): shape
            error, learned 0.061 -> 0.036, random 0.222 -> 0.189, the hand-made placement on
            the fingers' inner faces 0.053 -> 0.083 (worse); stiffness MSE, learned 0.048 ->
            0.023, random 0.076 -> 0.056. Algorithm 1 still picks sensors on or near the
            outer faces, so the gain is in how well the network reads them. The statistics
            are those of the frames the network reads (after ``frame_stride``). The
            placement strategies (QR, variance) still see the per-channel readings, where
            the sensors' sizes differ.
        noise: standard deviation of Gaussian read noise added to every strain and strain-rate
            reading, as a fraction of the channel's standard deviation (paper, Table IV:
            0.01; with ``reading_scale = "sensor"``, of each sensor's own std). Training
            minibatches get fresh noise every step; the validation and test noise is drawn
            once per run (seeded), so every epoch is scored on the same readings.
    """

    robot: str
    method: str
    budget: int
    seed: int
    data: str
    task: str = DEFAULT_TASK
    manual: str | None = None
    epochs: int | None = None
    warmup_epochs: int = 10
    max_sparsify_epochs: int | None = None
    w_s: float | None = None
    w_s_growth: float = 1.02
    logit_lr: float = 0.01
    estimator: str = "straight_through"
    init_theta: float = 0.95
    batch_size: int | None = None
    lr: float | None = None
    w_r: float = 1e-4
    latent: int = 8
    split_seed: int = 0
    noise: float = 0.0
    rounding: str = "greedy"
    greedy_pool: int = 0
    frame_stride: int = 1
    reading_scale: str | None = None

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"unknown task {self.task!r}; choose from {', '.join(TASKS)}")
        task = TASKS[self.task]
        for key, value in task.defaults.items():  # None = the task's default
            if getattr(self, key) is None:
                setattr(self, key, value)
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; choose from {', '.join(METHODS)}")
        if self.method == MANUAL and not self.manual:
            raise ValueError("method 'manual' needs a placement JSON file (manual=...)")
        if not 0.0 < self.init_theta < 1.0:
            raise ValueError(f"init_theta must lie in (0, 1), got {self.init_theta}")
        _check_numbers(self)
        _check_choices(self)
        if self.method == LEARNED and self.epochs < 1:
            raise ValueError(
                f"epochs must be >= 1 for the learned method (it is scored on its fine-tuning "
                f"epochs), got {self.epochs}"
            )
        if self.method != LEARNED and self.fixed_epochs < 1:
            raise ValueError(
                "a fixed placement trains warmup_epochs + max_sparsify_epochs + epochs epochs; "
                f"they add up to {self.fixed_epochs}, need >= 1"
            )
        task.check(self)  # settings that do not apply to the task (frame_stride, ...)
        if self.reading_scale not in READING_SCALES:
            raise ValueError(
                f"reading_scale must be one of {READING_SCALES}, got {self.reading_scale!r}"
            )

    @property
    def fixed_epochs(self) -> int:
        """Epochs a fixed-placement run trains: ``warmup_epochs + max_sparsify_epochs +
        epochs``, the cap of a learned run's phases 0-2. Why: a learned run's network has
        trained through phases 0 and 1 before its fine-tuning starts. With only ``epochs``
        the baselines stopped before converging: on the tactile tasks their best
        validation epoch came at 22-148 of 250, and with 60 epochs the manual shape
        placement erred at 0.17 instead of 0.05 (docs/results.md)."""
        return self.warmup_epochs + self.max_sparsify_epochs + self.epochs

    @property
    def problem(self) -> str:
        """The name a run is filed and reported under (`LearningTask.problem`): the robot for
        proprioception, the task (``grasp-shape``, ``grasp-stiffness``; robot gripper2d) for
        tactile runs."""
        return TASKS[self.task].problem(self.robot)


@dataclass
class GridConfig:
    """An experiment grid: every task x robot x budget x method x seed (``full`` once per
    problem and seed). The ``proprioception`` task runs on every robot of ``robots``; the
    tactile tasks (``grasp-shape``, ``grasp-stiffness``) on gripper2d. ``profile`` picks the
    dataset profile; datasets live in ``data_dir`` (default ``OUT/data``) and are generated
    there when missing. ``run`` holds the training settings shared by every run (fields of
    `RunConfig`; None values take the task's defaults)."""

    robots: list[str]
    budgets: list[int]
    methods: list[str]
    seeds: int
    profile: str = "quick"
    out: str = "experiment"
    data_dir: str | None = None
    manual_dir: str | None = None
    run: dict = field(default_factory=dict)
    tasks: list[str] = field(default_factory=lambda: [DEFAULT_TASK])


# ----------------------------------------------------------------------------- validation

#: Integer fields of `RunConfig` and their least allowed value.
_INT_MIN = {
    "budget": 1,
    "seed": 0,
    "epochs": 0,
    "warmup_epochs": 0,
    "max_sparsify_epochs": 0,
    "batch_size": 1,
    "latent": 1,
    "split_seed": 0,
    "greedy_pool": 0,
    "frame_stride": 1,
}
#: Float fields of `RunConfig`: (least value, whether the least value itself is allowed, what).
_FLOAT_MIN = {
    "w_s": (0.0, True, "sparsity weight"),
    "w_s_growth": (0.0, False, "growth factor of w_s per epoch"),
    "logit_lr": (0.0, False, "learning rate of the selection logits"),
    "lr": (0.0, False, "learning rate"),
    "w_r": (0.0, True, "weight of the KL term"),
    "noise": (0.0, True, "a fraction of the channel std"),
}
#: `RunConfig` fields a grid sets per run (not through `GridConfig.run`).
_PER_RUN = ("robot", "method", "budget", "seed", "data", "task", "manual")


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _check_numbers(cfg: RunConfig) -> None:
    """ValueError naming the first `RunConfig` number out of range (or not a number)."""
    for name, least in _INT_MIN.items():
        value = getattr(cfg, name)
        if not _is_int(value) or value < least:
            raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
    for name, (least, inclusive, what) in _FLOAT_MIN.items():
        value = getattr(cfg, name)
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        ok = number and math.isfinite(value) and (value >= least if inclusive else value > least)
        if not ok:
            bound = f">= {least:g}" if inclusive else f"> {least:g}"
            raise ValueError(f"{name} must be {bound} and finite ({what}), got {value!r}")


def _check_choices(cfg: RunConfig) -> None:
    """ValueError for an unknown estimator or rounding (imported here: they live with the
    models and placement, which need torch)."""
    from ..models import ESTIMATORS
    from ..placement.learned import ROUNDINGS

    if cfg.estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {', '.join(ESTIMATORS)}, got {cfg.estimator!r}")
    if cfg.rounding not in ROUNDINGS:
        raise ValueError(f"rounding must be one of {', '.join(ROUNDINGS)}, got {cfg.rounding!r}")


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
    every task; ``workers`` >= 1 when given; ``run`` holds only `RunConfig` fields a grid may
    share, each valid for every task and method of the grid (epochs, estimator, rounding,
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
    if not isinstance(grid.run, dict):
        raise ValueError(f"run must be a dict of RunConfig settings, got {grid.run!r}")
    shared = [f.name for f in fields(RunConfig) if f.name not in _PER_RUN]
    unknown = [k for k in grid.run if k not in shared]
    if unknown:
        raise ValueError(f"unknown run settings {unknown}; choose from {', '.join(shared)}")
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
                **TASKS[task].settings(grid.run),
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
