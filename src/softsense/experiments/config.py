"""Typed configuration of one training run (any task) and of an experiment grid.

Settings are typed once. `RunSettings` holds every training setting a grid shares, one
`setting` per field: its default, its one-line doc, its allowed range (`Range`) and choices,
and the help text of its ``softsense experiment`` flag (``softsense.cli.args.add_settings``
generates the flags from these fields). `RunConfig` is a run's identity (robot, method,
budget, seed, data, task, manual) followed by the fields of `RunSettings`, with the same
defaults (added by `_with_run_settings`, so no default is written twice). A `RunConfig` is
saved as ``config.json`` next to the run's results; the run is reproducible from it (dataset
+ seed). `GridConfig.run` is a `RunSettings`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

# The placement methods an experiment can compare (``learned`` is Algorithm 1): one registry,
# `softsense.placement.methods`; re-exported here for the callers of `METHODS`.
from ..placement.methods import MANUAL, METHODS, make_method
from .tasks import DEFAULT_TASK, TASKS

__all__ = [
    "METHODS",
    "READING_SCALES",
    "ROUNDINGS",
    "GridConfig",
    "Range",
    "RunConfig",
    "RunSettings",
    "run_settings",
]

#: How the network's input readings are standardised (`RunConfig.reading_scale`).
READING_SCALES = ("channel", "sensor")
#: What a motion store is split by (`RunConfig.split_unit`; the names of
#: ``softsense.data.torch_datasets.SPLIT_UNITS``, which needs torch; a test keeps them equal).
SPLIT_UNITS = ("auto", "restart", "trajectory")
#: How Algorithm 1 completes a rounding (the names of ``softsense.placement.learned.ROUNDINGS``,
#: which needs torch; a test keeps them equal).
ROUNDINGS = ("greedy", "theta")


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


@dataclass(frozen=True)
class Range:
    """The values a number setting may take: ``kind`` (int or float) from ``lo`` (excluded if
    ``lo_open``) up to ``hi`` (None: unbounded; excluded if ``hi_open``); floats must be
    finite. ``what`` says what the number is (in the message); ``optional``: None is allowed
    too (it means something of its own, e.g. ``split_seed`` None = the run's seed).
    `RunConfig` refuses a value out of range with `message`; the CLI checks the same range
    while parsing."""

    kind: type
    lo: float
    lo_open: bool = False
    hi: float | None = None
    hi_open: bool = False
    what: str = ""
    optional: bool = False

    def admits(self, value: object) -> bool:
        """Whether ``value`` is a number of this kind in range (True/False are not numbers),
        or None where the range is ``optional``."""
        if value is None and self.optional:
            return True
        if self.kind is int:
            number = _is_int(value)
        else:
            number = isinstance(value, (int, float)) and not isinstance(value, bool)
            number = number and math.isfinite(value)
        if not number:
            return False
        ok = value > self.lo if self.lo_open else value >= self.lo
        if self.hi is not None:
            ok = ok and (value < self.hi if self.hi_open else value <= self.hi)
        return ok

    def message(self, name: str, value: object) -> str:
        """One line: ``name`` must lie in the range, got ``value``."""
        if self.hi is not None:
            left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
            return f"{name} must lie in {left}{self.lo:g}, {self.hi:g}{right}, got {value}"
        if self.kind is int:
            return f"{name} must be an integer >= {self.lo}, got {value!r}"
        bound = f"> {self.lo:g}" if self.lo_open else f">= {self.lo:g}"
        return f"{name} must be {bound} and finite ({self.what}), got {value!r}"


def setting(
    default: Any,
    doc: str,
    *,
    bounds: Range | None = None,
    choices: tuple[str, ...] | None = None,
    cli_help: str | None = None,
) -> Any:
    """A `RunSettings` field: ``default`` (None: the task's default, `LearningTask.defaults`),
    ``doc`` (one line: what the setting is), ``bounds`` (numbers) or ``choices`` (names), and
    ``cli_help``, the help of its ``softsense experiment`` flag when it is not ``doc`` (may
    use argparse's ``%(default)s``)."""
    meta = {"doc": doc, "bounds": bounds, "choices": choices, "help": cli_help}
    return field(default=default, metadata=meta)


def _ints(lo: int) -> Range:
    return Range(int, lo)


def _floats(lo: float, what: str, *, lo_open: bool = False) -> Range:
    return Range(float, lo, lo_open=lo_open, what=what)


@dataclass
class RunSettings:
    """The training settings every run of a grid shares (`GridConfig.run`): every field of
    `RunConfig` but a run's identity. The fields' docs are their `setting` lines
    (``fields(RunSettings)[i].metadata["doc"]``, listed below); the measured reasons behind
    the defaults:

    - ``epochs`` counts the learned method's fine-tuning epochs once its placement is fixed
      (Algorithm 1's phase 2), not its total. Every fixed placement (all other methods)
      trains `RunConfig.fixed_epochs` = warmup + max_sparsify + epochs, the most a learned
      run can train in all, so no baseline's network trains less than Algorithm 1's.
    - warmup_epochs, max_sparsify_epochs, w_s, w_s_growth, logit_lr, estimator: Algorithm 1
      (see `softsense.placement.CoLearningConfig`). The defaults were chosen by an ablation
      on elephant2d, tau = budget = 5 (docs/results.md): with the paper's estimator every
      theta fell together and no selection emerged; the straight-through estimator with w_s
      growing 2 % per epoch separates the sensors and ends by the paper's stopping rule.
    - rounding, greedy_pool: how Algorithm 1 completes a rounding with fewer than tau
      sensors; ``greedy`` scores candidates by the phase-1 network's error (tactile: loss)
      on up to 512 frames or 64 grasps of the training split. Greedy is the default: on arm2d
      and elephant2d at tau = 5 (3 seeds) it lowered the learned test error from 0.151 to
      0.119 and from 0.408 to 0.366 against ``theta`` (docs/results.md).
    - frame_stride: a learned tactile run's phase 1 passes every frame of every grasp
      through the per-point MLP for all N candidates, so its cost falls by this factor.
    - reading_scale, with statistics of the training split: ``"channel"`` -- each channel
      (strain or strain rate along each axis) by its mean and std over every candidate, so a
      sensor where the body deforms more reads larger values; ``"sensor"`` -- each
      candidate's channels by that candidate's own mean and std over the training grasps and
      frames, as when every physical sensor is calibrated on its own (tactile tasks only;
      their default). Measured at tau = 5 on the paper grasp profile (docs/results.md):
      shape error, learned 0.061 -> 0.036, random 0.222 -> 0.189, the hand-made placement on
      the fingers' inner faces 0.053 -> 0.083 (worse); stiffness MSE, learned 0.048 ->
      0.023, random 0.076 -> 0.056. Algorithm 1 still picks sensors on or near the outer
      faces, so the gain is in how well the network reads them. The statistics are those of
      the frames the network reads (after ``frame_stride``). The placement strategies (QR,
      variance) still see the per-channel readings, where the sensors' sizes differ.
    - noise: training minibatches get fresh noise every step; the validation and test noise
      is drawn once per run (seeded), so every epoch is scored on the same readings.
    - augment_noise: noise on the training readings only (a regulariser; its draws and the
      read noise's add in variance). Proprioception's 0.5 was chosen on the validation split
      of elephant2d's heldout-large store (random tau = 5, 3 split seeds, the network alone):
      mean validation error 0.706 without, 0.694 with 0.5 (0.700 at 0.3 and at 1.0, before
      the log-variance initialisation of `ProprioceptionVAE`); every seed improved.
    - split_unit, split_seed: a motion store's trajectories are the Adam iterations of a few
      restarts, one optimiser step apart; split by trajectory, every test rollout had a
      training rollout of its own restart next to it, and copying that neighbour scored
      better than some trained networks (issue 17). A store with at least 6 restarts is
      therefore split by restart, drawn from the run's seed, so 5 seeds hold out 5 sets.
    """

    epochs: int | None = setting(
        None,
        "fine-tuning epochs of the learned method once its placement is fixed (Algorithm 1's "
        "phase 2, not its total); a fixed placement trains warmup + max_sparsify + epochs",
        bounds=_ints(0),
        cli_help="fine-tuning epochs once the learned placement is fixed (task default); every "
        "fixed placement trains warmup + max-sparsify + this many, a learned run's most",
    )
    warmup_epochs: int = setting(
        10,
        "Algorithm 1's phase 0: epochs in which only the task network trains, all sensors on",
        bounds=_ints(0),
    )
    max_sparsify_epochs: int | None = setting(
        None,
        "Algorithm 1's phase 1 gives up after this many epochs (then rounds anyway)",
        bounds=_ints(0),
        cli_help="(task default)",
    )
    w_s: float | None = setting(
        None,
        "weight of the sparsifying loss",
        bounds=_floats(0.0, "sparsity weight"),
        cli_help="sparsity weight w_s (task default)",
    )
    w_s_growth: float = setting(
        1.02,
        "w_s is multiplied by this after every phase-1 epoch (1: the paper's constant weight)",
        bounds=_floats(0.0, "growth factor of w_s per epoch", lo_open=True),
    )
    logit_lr: float = setting(
        0.01,
        "Adam learning rate of the selection logits W",
        bounds=_floats(0.0, "learning rate of the selection logits", lo_open=True),
    )
    estimator: str = setting(
        "straight_through",
        "gradient estimator of the sensor selection layer (`softsense.models.ESTIMATORS`)",
        cli_help="paper, straight_through, concrete",
    )
    init_theta: float = setting(
        0.95,
        "every candidate's selection probability at the start (sigmoid of the initial logits W)",
        bounds=Range(float, 0.0, lo_open=True, hi=1.0, hi_open=True),
    )
    batch_size: int | None = setting(
        None,
        "frames (proprioception) or grasps (tactile) per minibatch",
        bounds=_ints(1),
    )
    lr: float | None = setting(
        None,
        "Adam learning rate of the networks (paper: 1e-3)",
        bounds=_floats(0.0, "learning rate", lo_open=True),
    )
    w_r: float = setting(
        1e-4,
        "weight of the VAE's KL term (paper: 1e-4)",
        bounds=_floats(0.0, "weight of the KL term"),
    )
    latent: int = setting(8, "VAE latent size (paper: 8)", bounds=_ints(1))
    weight_decay: float = setting(
        0.0,
        "decoupled weight decay (AdamW) of the task network, never of the selection logits "
        "(0: plain Adam, the paper)",
        bounds=_floats(0.0, "weight decay per unit learning rate"),
    )
    split_seed: int | None = setting(
        None,
        "seed of the split into train/val/test (70/15/15; None: the run's seed, so every seed "
        "holds out other restarts and every method of one seed shares them: a paired design)",
        bounds=Range(int, 0, optional=True),
        cli_help="seed of the split into train/val/test (70/15/15); default: the run's seed, "
        "so every seed holds out other restarts and every method of a seed shares them",
    )
    noise: float = setting(
        0.0,
        "std of Gaussian read noise on every strain and strain-rate reading, a fraction of the "
        "channel's std (of each sensor's own with reading_scale 'sensor'; paper Table IV: 0.01)",
        bounds=_floats(0.0, "a fraction of the channel std"),
        cli_help="Gaussian read noise, fraction of each channel's std (paper Table IV: 0.01)",
    )
    rounding: str = setting(
        "greedy",
        "how Algorithm 1 completes a rounding with fewer than tau sensors: greedy or theta",
        choices=ROUNDINGS,
        cli_help="how Algorithm 1 completes a rounding with fewer than tau sensors: greedy "
        "(each added sensor is the one the phase-1 network reads best, scored on training "
        "data) or theta (the most probable); default: %(default)s",
    )
    greedy_pool: int = setting(
        0,
        "greedy rounding chooses among this many most probable unselected candidates (0: all)",
        bounds=_ints(0),
    )
    frame_stride: int = setting(
        1,
        "tactile tasks only: the LSTM reads every k-th recorded frame of a grasp (1: all, the "
        "paper)",
        bounds=_ints(1),
        cli_help="tactile tasks: the LSTM reads every k-th frame of a grasp, the last included "
        "(default %(default)s: all; a learned run's phase 1 costs k times less)",
    )
    reading_scale: str | None = setting(
        None,
        "how the readings the network reads are standardised: per channel over all sensors, "
        "or each sensor on its own (tactile only)",
        choices=READING_SCALES,
        cli_help="standardise the readings per channel over all sensors, or each sensor on its "
        "own (task default: channel for proprioception, sensor for the tactile tasks; "
        "sensor is tactile-only)",
    )
    split_unit: str = setting(
        "auto",
        "what a motion store's train/val/test split keeps apart: auto (restarts with at least "
        "6 restarts, else trajectories), restart or trajectory; grasps are split by item",
        choices=SPLIT_UNITS,
    )
    train_restarts: int = setting(
        0,
        "train on the first k training restarts of the split only (0: all; a learning curve; "
        "needs a split by restart)",
        bounds=_ints(0),
    )
    augment_noise: float | None = setting(
        None,
        "std of Gaussian noise added to the training minibatches' readings only, a fraction "
        "of the channel std: a regulariser, never on the validation or test split (task "
        "default)",
        bounds=_floats(0.0, "a fraction of the channel std"),
        cli_help="regulariser: Gaussian noise on the training readings only, fraction of "
        "each channel's std (task default: 0.5 for proprioception, 0 for the tactile tasks)",
    )


#: The `RunSettings` field names, in order (the settings a grid shares).
RUN_SETTINGS = tuple(f.name for f in fields(RunSettings))


def _with_run_settings(cls: type) -> type:
    """Append every `RunSettings` field (name, type, default, metadata) to ``cls``'s own
    fields, in order, before `dataclass` makes them: a `RunConfig` is its identity followed by
    the shared settings, with the defaults written once (in `RunSettings`), and its
    ``config.json`` keeps the order of the fields."""
    for f in fields(RunSettings):
        cls.__annotations__[f.name] = f.type
        setattr(cls, f.name, field(default=f.default, metadata=f.metadata))
    return cls


@dataclass
@_with_run_settings
class RunConfig:
    """One training run: a task on a dataset, a placement method, a budget and a seed, then
    every field of `RunSettings` (same names, defaults and docs; None = the task's default,
    `LearningTask.defaults`, filled in here).

    Attributes:
        robot: library robot name (the dataset's robot; gripper2d for the tactile tasks).
        method: one of `METHODS`.
        budget: tau, the number of sensors (ignored by ``full``, which uses all N).
        seed: seeds the network initialisation, the mask sampling, minibatch order and the
            ``random`` placement, and the train/val/test split unless ``split_seed`` is set:
            every seed holds out other restarts, every method of one seed the same ones (a
            paired design).
        data: path of the dataset store (``softsense data generate``): motion for
            proprioception, grasp-shape / grasp-stiffness for the tactile tasks.
        task: a registered task (`tasks.TASKS`: ``proprioception``, ``grasp-shape``,
            ``grasp-stiffness``); it also says which settings apply (`LearningTask.check`).
        manual: placement JSON file for ``method = "manual"``.
        epochs ... reading_scale: see `RunSettings` (``epochs`` counts fine-tuning epochs
            after the placement is fixed; `fixed_epochs` is what a fixed placement trains).
    """

    robot: str
    method: str
    budget: int = field(metadata={"bounds": _ints(1)})
    seed: int = field(metadata={"bounds": _ints(0)})
    data: str
    task: str = DEFAULT_TASK
    manual: str | None = None

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"unknown task {self.task!r}; choose from {', '.join(TASKS)}")
        task = TASKS[self.task]
        for key, value in task.defaults.items():  # None = the task's default
            if getattr(self, key) is None:
                setattr(self, key, value)
        if self.augment_noise is None:  # a task that does not choose one trains on clean data
            self.augment_noise = 0.0
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; choose from {', '.join(METHODS)}")
        if self.method == MANUAL and not self.manual:
            raise ValueError("method 'manual' needs a placement JSON file (manual=...)")
        _check_numbers(self)
        _check_choices(self)
        fine_tunes = make_method(self.method, self.manual).fine_tunes
        if fine_tunes and self.epochs < 1:
            raise ValueError(
                f"epochs must be >= 1 for the {self.method} method (it is scored on its "
                f"fine-tuning epochs), got {self.epochs}"
            )
        if not fine_tunes and self.fixed_epochs < 1:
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

    def settings(self) -> RunSettings:
        """The run's `RunSettings` (task defaults filled in)."""
        return RunSettings(**{name: getattr(self, name) for name in RUN_SETTINGS})


@dataclass
class GridConfig:
    """An experiment grid: every task x robot x budget x method x seed (``full`` once per
    problem and seed). The ``proprioception`` task runs on every robot of ``robots``; the
    tactile tasks (``grasp-shape``, ``grasp-stiffness``) on gripper2d. ``profile`` picks the
    dataset profile; datasets live in ``data_dir`` (default ``OUT/data``) and are generated
    there when missing. ``run`` holds the training settings shared by every run (a
    `RunSettings`; None values take the task's defaults). A plain dict of `RunSettings`
    fields (a Python caller, an old ``grid.json``) is converted; a dict with unknown keys
    is kept as given, and `validate_grid` (the first step of `run_grid`) refuses it."""

    robots: list[str]
    budgets: list[int]
    methods: list[str]
    seeds: int
    profile: str = "quick"
    out: str = "experiment"
    data_dir: str | None = None
    manual_dir: str | None = None
    run: RunSettings = field(default_factory=RunSettings)
    tasks: list[str] = field(default_factory=lambda: [DEFAULT_TASK])

    def __post_init__(self) -> None:
        if isinstance(self.run, dict) and set(self.run) <= set(RUN_SETTINGS):
            self.run = RunSettings(**self.run)


def run_settings(run: RunSettings | dict) -> RunSettings:
    """``run`` as a `RunSettings`; ValueError (one line) for a dict with keys that are not
    `RunSettings` fields, or for anything else. Values are checked by `RunConfig`."""
    if isinstance(run, RunSettings):
        return run
    if not isinstance(run, dict):
        raise ValueError(f"run must be a RunSettings (or a dict of its fields), got {run!r}")
    unknown = [k for k in run if k not in RUN_SETTINGS]
    if unknown:
        raise ValueError(f"unknown run settings {unknown}; choose from {', '.join(RUN_SETTINGS)}")
    return RunSettings(**run)


# ----------------------------------------------------------------------------- validation


def _check_numbers(cfg: RunConfig) -> None:
    """ValueError naming the first `RunConfig` number out of its `Range` (or not a number):
    bounded intervals (init_theta) first, then integers, then floats, each in field order."""
    ranged = [(f.name, f.metadata["bounds"]) for f in fields(cfg) if f.metadata.get("bounds")]
    order = sorted(ranged, key=lambda nb: (nb[1].hi is None, nb[1].kind is not int))
    for name, bounds in order:
        value = getattr(cfg, name)
        if not bounds.admits(value):
            raise ValueError(bounds.message(name, value))


def _check_choices(cfg: RunConfig) -> None:
    """ValueError for an unknown estimator or rounding (imported here: they live with the
    models and placement, which need torch), an unknown split_unit, or train_restarts with a
    split by trajectory."""
    from ..models import ESTIMATORS
    from ..placement.learned import ROUNDINGS

    if cfg.estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {', '.join(ESTIMATORS)}, got {cfg.estimator!r}")
    if cfg.rounding not in ROUNDINGS:
        raise ValueError(f"rounding must be one of {', '.join(ROUNDINGS)}, got {cfg.rounding!r}")
    if cfg.split_unit not in SPLIT_UNITS:
        raise ValueError(
            f"split_unit must be one of {', '.join(SPLIT_UNITS)}, got {cfg.split_unit!r}"
        )
    if cfg.train_restarts and cfg.split_unit == "trajectory":
        raise ValueError(
            "train_restarts needs a split by restart; use split_unit 'auto' or 'restart' with it"
        )
