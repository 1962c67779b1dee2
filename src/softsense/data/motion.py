"""Motion (proprioception) datasets from gradient-based open-loop control optimisation.

Paper Section V-B, DiffTaichi-style controllers (`softsense.control.open_loop`): per actuator
group g, ``a_g(t) = tanh(sum_k W[g, k] sin(2 pi f t + 2 pi k / K) + b[g])`` with K sinusoid
phases of the robot's frequency f. Each *restart* draws random W, b (its own seed) and runs
backtracking Adam on a task loss through the differentiable simulator (`CheckpointedRollout`):

- free robots: walk towards +x (loss = -x of the centre of mass at the end);
- clamped robots (`softsense.control.open_loop.is_clamped`): reach a target point drawn per
  restart (loss = squared tip-to-target distance);

or any objective of the robot chosen by name (``objective``: e.g. ``explore``; recorded in the
store's settings and as ``meta["objective"]``).

A profile with ``vary=True`` (``heldout``) varies the controllers between restarts
(`draw_restart`): each restart has its own objective (cycled through
`softsense.control.open_loop.objectives`, or the one chosen objective), a frequency (the
robot's frequency times a log-uniform factor) and a scale of its random initial weights; the
store records them per item (``objective``, ``frequency_hz``, ``init_scale``) and the
objective names in ``meta["objectives"]`` (what the per-item ``objective`` indexes).

A profile with ``disturbed=True`` (``heldout-disturbed``) walks each restart in one realised
scenario of the disturbance suite (`softsense.data.disturbed`): the store records the
restart's scenario per item (``scenario``, an index into ``meta["scenarios"]``) and its
realised parameters in ``meta["restart_scenarios"]``, and holds the robot's particles only.

Every rollout of every iteration is one item of the store -- from the first, nearly random
motions to the optimised gait -- so the motions are varied. Per frame an item holds the
sensor readings of the N candidates, the positions and velocities of the same N particles
(the reconstruction targets), the centre of mass and its velocity, and the time; per item its
restart, iteration, loss and the controller parameters. The Adam state is stored too, so an
interrupted restart resumes at its next iteration and ends with the same numbers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import warp as wp

from ..control.open_loop import (
    ALIASES,
    BASIS,
    BacktrackingAdam,
    Task,
    adam_moments,
    objective_by_name,
    objective_names,
    objectives,
    pushed_loss_and_gradient,
)
from ..control.scenarios import build
from ..robots import Robot, make_robot, robot_fingerprint
from ..sensing import channel_names, choose_candidates, sensor_readings
from ..sim.adjoint import CheckpointedRollout
from .disturbed import restart_records, restart_scenario, scenario_names
from .store import DatasetStore, Field


@dataclass(frozen=True)
class MotionProfile:
    """Sizes of a motion dataset: ``restarts`` random initialisations x ``iterations`` Adam
    steps, rollouts of ``duration_s`` seconds recorded at ``frames`` frames (evenly spaced,
    the last at the end), ``candidates`` sensors/targets, Adam learning rate ``lr``, initial
    weights ~ N(0, ``init_scale``).

    ``vary``: draw each restart's controller (`draw_restart`): an objective, a frequency of
    ``frequency_factor`` (low, high) x the robot's frequency (log-uniform) and an initial
    weight scale uniform in ``init_scale_range`` (low, high), which then replaces
    ``init_scale``. With ``vary=False`` every restart has the robot's one objective and
    frequency, as the fixed-controller profiles always had, and the three ``vary`` fields are
    left out of the store's settings (`profile_settings`), so those stores are unchanged.

    ``disturbed``: run each restart in one realised scenario of the disturbance suite
    (`softsense.data.disturbed`: a third nominal, the rest cycled over pushes, friction,
    slopes and a payload); walking robots only. Left out of the settings when False.
    """

    name: str
    restarts: int
    iterations: int
    duration_s: float
    frames: int
    candidates: int = 400
    lr: float = 0.1
    init_scale: float = 0.5
    vary: bool = False
    frequency_factor: tuple[float, float] = (0.5, 2.0)
    init_scale_range: tuple[float, float] = (0.2, 1.0)
    disturbed: bool = False


#: The `MotionProfile` fields that only a ``vary`` profile records in its settings.
VARY_SETTINGS = ("vary", "frequency_factor", "init_scale_range")
#: The `MotionProfile` field that only a ``disturbed`` profile records in its settings.
DISTURBED_SETTINGS = ("disturbed",)

PROFILES = {
    "smoke": MotionProfile(
        "smoke", restarts=2, iterations=2, duration_s=0.02, frames=4, candidates=32
    ),
    "quick": MotionProfile("quick", restarts=3, iterations=6, duration_s=0.5, frames=25),
    "paper": MotionProfile("paper", restarts=8, iterations=20, duration_s=1.0, frames=50),
    # Evaluation on held-out motions (issue 17): the splits are by restart, so there must be
    # enough restarts for disjoint train / validation / test sets (18: e.g. 12 / 3 / 3), and
    # the motions must differ between restarts by more than the random start, or a network
    # trained on a few restarts cannot carry over to new ones -- hence `vary` (each restart
    # its own objective, frequency and amplitude). Only 3 Adam iterations per restart (the
    # spread comes from the restarts, and the first iterations are the most varied) and 10
    # frames per 0.5 s rollout (one every 50 ms; neighbouring frames of a rollout are nearly
    # copies) keep a robot's set near quick's size: 18 x 3 x 10 = 540 frames against
    # 3 x 6 x 25 = 450. It costs 54 rollouts against quick's 18 (about 3x its time).
    "heldout": MotionProfile(
        "heldout", restarts=18, iterations=3, duration_s=0.5, frames=10, vary=True
    ),
    # The learning curve's store (issue 17: held-out error against the number of training
    # restarts, so the data size is chosen, not guessed): heldout with 48 restarts. A
    # restart's draws and weights depend on (seed, restart) only, so restart r here is
    # restart r of heldout; 48 restarts leave up to 34 for training at 70 / 15 / 15.
    "heldout-large": MotionProfile(
        "heldout-large", restarts=48, iterations=3, duration_s=0.5, frames=10, vary=True
    ),
    # The observer's data for control under disturbances (issue 20, item 2): heldout (the same
    # controller draws per restart) with every restart walked in one realised scenario of the
    # disturbance suite (`softsense.data.disturbed`: every third restart nominal -- restart r
    # of heldout itself -- the others cycled over pushes, friction, slopes and a payload).
    "heldout-disturbed": MotionProfile(
        "heldout-disturbed",
        restarts=18,
        iterations=3,
        duration_s=0.5,
        frames=10,
        vary=True,
        disturbed=True,
    ),
}


def item_count(profile: MotionProfile) -> int:
    return profile.restarts * profile.iterations


def profile_settings(profile: MotionProfile) -> dict:
    """The profile as recorded in a store's settings and meta: every field, except that a
    profile without ``vary`` leaves out the `VARY_SETTINGS` (so the fixed-controller stores
    are the ones they always were); likewise without ``disturbed``, `DISTURBED_SETTINGS`."""
    settings = asdict(profile)
    if not profile.vary:
        for name in VARY_SETTINGS:
            settings.pop(name)
    if not profile.disturbed:
        for name in DISTURBED_SETTINGS:
            settings.pop(name)
    return settings


def chosen_objective(robot, profile: MotionProfile, objective: str | None) -> str | None:
    """The objective name a dataset records (``settings["objective"]``), or None for the
    default: ``objective`` (a name or an alias of `objective_names` (robot); a one-line
    ValueError otherwise) in its canonical spelling; None when it is None, or when a fixed
    profile is given its default objective anyway (the store is then the default one)."""
    if objective is None:
        return None
    name = objective_names(robot)[objective_by_name(robot, objective)]
    if not profile.vary and name == objectives(robot)[0]:
        return None
    return name


def restart_objectives(
    robot, profile: MotionProfile, objective: str | None = None
) -> tuple[str, ...]:
    """The objective names of a dataset's restarts, in the order `RestartDraw.objective`
    indexes: ``vary``: `objectives` (robot) cycled, or the one ``objective``; fixed: the one
    ``objective``, or the robot's default (its first objective)."""
    if objective is not None:
        return (ALIASES.get(objective, objective),)
    return objectives(robot) if profile.vary else objectives(robot)[:1]


@dataclass(frozen=True)
class RestartDraw:
    """The controller of one restart: the index ``objective`` into `restart_objectives`
    (by default `softsense.control.open_loop.objectives` (robot)), the controller's frequency
    ``frequency_hz`` (Hz) and the standard deviation ``init_scale`` of its random initial
    weights (dimensionless: the weights act inside a tanh)."""

    objective: int
    frequency_hz: float
    init_scale: float


#: The third seed word of the generator a ``vary`` restart draws its controller from
#: (``(seed, restart, VARY_STREAM)``), apart from the one of its target and weights.
VARY_STREAM = 1


def draw_restart(
    robot, profile: MotionProfile, seed: int, restart: int, objective: str | None = None
) -> RestartDraw:
    """The controller of restart ``restart`` of a dataset with base seed ``seed`` (and chosen
    objective name ``objective``, `chosen_objective`; None: the default).

    Without ``profile.vary``: objective 0, the robot's frequency and ``profile.init_scale``
    (nothing is drawn). With it: the objective cycles through `restart_objectives` with
    the restart (``restart % len(objectives)``, so every objective has as many restarts as
    possible, give or take one, and a split by restart sees each in training; with one
    chosen objective every restart has index 0); the frequency is ``robot.frequency`` times a factor log-uniform in ``profile.frequency_factor`` and the
    weight scale uniform in ``profile.init_scale_range``, both drawn from the generator
    ``(seed, restart, VARY_STREAM)``: the same for the same (seed, restart) in any worker.
    """
    if not profile.vary:
        return RestartDraw(0, float(robot.frequency), float(profile.init_scale))
    rng = np.random.default_rng([seed, restart, VARY_STREAM])
    low, high = profile.frequency_factor
    factor = float(np.exp(rng.uniform(np.log(low), np.log(high))))
    scale = float(rng.uniform(*profile.init_scale_range))
    index = restart % len(restart_objectives(robot, profile, objective))
    return RestartDraw(index, float(robot.frequency) * factor, scale)


#: The per-item fields a ``vary`` profile adds: what `draw_restart` drew for the item's restart.
VARY_FIELDS = {
    "objective": Field((), "int32"),
    "frequency_hz": Field((), "float64"),
    "init_scale": Field((), "float64"),
}
#: The per-item field a ``disturbed`` profile adds: the index of the item's restart's scenario
#: into ``meta["scenarios"]`` (`softsense.data.disturbed.scenario_names`).
DISTURBED_FIELDS = {"scenario": Field((), "int32")}


def candidate_count(robot, profile: MotionProfile) -> int:
    """N, the candidate sensors of ``robot``'s motion store: the profile's ``candidates``, or
    every unclamped particle of a robot with fewer (a small user robot)."""
    return min(profile.candidates, robot.num_particles - len(robot.clamped_indices))


def _candidates(robot, profile: MotionProfile) -> np.ndarray:
    """(N,) the candidate particles (`candidate_count` of them, seed 0, never clamped)."""
    return choose_candidates(
        robot.num_particles,
        candidate_count(robot, profile),
        seed=0,
        exclude=robot.clamped_indices,
    )


def fields(robot, profile: MotionProfile) -> dict[str, Field]:
    """The per-item fields of a motion store (a ``vary`` profile adds `VARY_FIELDS`, a
    ``disturbed`` one `DISTURBED_FIELDS`)."""
    T, N, d, G = profile.frames, candidate_count(robot, profile), robot.dim, robot.num_groups
    return {
        "readings": Field((T, N, 2 * d), "float32"),
        "target_x": Field((T, N, d), "float32"),
        "target_v": Field((T, N, d), "float32"),
        "com": Field((T, d), "float32"),
        "com_v": Field((T, d), "float32"),
        "time": Field((T,), "float32"),
        "restart": Field((), "int32"),
        "iteration": Field((), "int32"),
        "loss": Field((), "float64"),
        "weights": Field((G, BASIS + 1), "float64"),
        "adam": Field((3, G, BASIS + 1), "float64"),
        **(VARY_FIELDS if profile.vary else {}),
        **(DISTURBED_FIELDS if profile.disturbed else {}),
    }


def run_restart(
    path: str,
    robot: str | Robot,
    profile: MotionProfile,
    seed: int,
    restart: int,
    device: str | None = None,
) -> int:
    """Run (or finish) restart ``restart``, writing its items into the store at ``path``.

    ``robot``: a library robot's name (built here with `make_robot`) or the `Robot` itself
    (a user robot: it pickles, so a process pool or Ray hands it over; its
    `robot_fingerprint` must be the one the store's settings record). Item index = restart *
    iterations + iteration. Iterations already in the store are replayed (their checksums
    checked first) and the rest computed. The objective is the one the store's settings name
    (``objective``; absent: the default), so every worker optimises what the store records.
    Returns the number of items written.
    """
    import zarr

    store = DatasetStore(zarr.open_group(path, mode="r+"), path)
    objective = store.settings.get("objective")
    robot = make_robot(robot) if isinstance(robot, str) else robot
    recorded = store.settings.get("robot_fingerprint")
    if recorded is not None and robot_fingerprint(robot) != recorded:
        raise ValueError(
            f"{path} records robot {recorded}, but this worker was given {robot.name!r} "
            f"({robot_fingerprint(robot)}): pass the robot the store was made with"
        )
    P = robot.num_particles  # the robot's particles come first in every scene
    if profile.disturbed:
        scenario, realised = restart_scenario(robot, profile.duration_s, seed, restart)
        model, state, _, disturbance = build(robot, realised, device=device)
        push = None if disturbance is None else (disturbance.step, disturbance.dv)
    else:
        model, state = robot.finalize(device=device)
        push = None
    cand = _candidates(robot, profile)
    idx = wp.array(cand.astype(np.int32), dtype=wp.int32, device=model.device)
    draw = draw_restart(robot, profile, seed, restart, objective)
    rng = np.random.default_rng([seed, restart])
    name = restart_objectives(robot, profile, objective)[draw.objective]
    task = Task(robot, model, state, rng, objective=name, particles=P)
    G = robot.num_groups
    weights = rng.normal(0.0, draw.init_scale, size=(G, BASIS + 1))
    drawn = (
        {
            "objective": np.int32(draw.objective),
            "frequency_hz": np.float64(draw.frequency_hz),
            "init_scale": np.float64(draw.init_scale),
        }
        if profile.vary
        else {}
    )
    if profile.disturbed:
        drawn["scenario"] = np.int32(scenario)
    search = BacktrackingAdam(weights, profile.lr)
    first = restart * profile.iterations
    # Resume after the last of the unbroken run of good iterations from the first: only items
    # that pass their checksum are replayed, and every iteration after the first bad or missing
    # one is redone (it was computed from the state the bad one holds). Clearing their done
    # flags first keeps a kill during the redo from leaving them marked done.
    valid, _ = store.recheck(range(first, first + profile.iterations))
    good = valid[first : first + profile.iterations]
    start = profile.iterations if good.all() else int(np.argmin(good))
    store.clear_done(range(first + start, first + profile.iterations))
    for it in range(start):  # replay the decisions of the finished iterations from the store
        search.update(
            float(store["loss"][first + it]),
            np.asarray(store["weights"][first + it]),
            np.asarray(store["adam"][first + it]),
        )
    steps = int(round(profile.duration_s / model.dt))
    every = max(1, steps // profile.frames)
    steps = every * profile.frames
    frame_steps = set(range(every, steps + 1, every))
    rolls = (CheckpointedRollout(model), CheckpointedRollout(model))  # before / after a push
    mass = model.mass.numpy().astype(np.float64)[:P]  # the robot's: a payload is not stored
    w_frac = mass / mass.sum()  # centre-of-mass weights
    written = 0
    for it in range(start, profile.iterations):
        weights = search.weights
        loss, g_w, frames = pushed_loss_and_gradient(
            rolls, state, task, weights, steps, draw.frequency_hz, sorted(frame_steps), push
        )
        xs = np.stack([f.x.numpy()[:P] for f in frames])
        vs = np.stack([f.v.numpy()[:P] for f in frames])
        adam = adam_moments(search.moments, g_w)
        store.write_item(
            first + it,
            {
                "readings": np.stack([sensor_readings(f, idx).numpy() for f in frames]),
                "target_x": xs[:, cand],
                "target_v": vs[:, cand],
                "com": np.einsum("p,tpd->td", w_frac, xs),
                "com_v": np.einsum("p,tpd->td", w_frac, vs),
                "time": np.array(sorted(frame_steps), float) * model.dt,
                "restart": np.int32(restart),
                "iteration": np.int32(it),
                "loss": np.float64(loss),
                "weights": weights,
                "adam": adam,
                **drawn,
            },
        )
        written += 1
        search.update(loss, weights, adam)
    return written


#: Most particles a store's ``meta["body_rest_positions"]`` holds (an evenly strided subset
#: of a larger body): enough to draw the body, a small part of the store's attributes.
MAX_BODY_POINTS = 5000


def body_points(robot) -> np.ndarray:
    """(P',) indices of the particles that draw ``robot``'s body: all of them, or every k-th
    when there are more than `MAX_BODY_POINTS` (k = ceil(P / MAX_BODY_POINTS))."""
    P = robot.num_particles
    return np.arange(0, P, -(-P // MAX_BODY_POINTS))


def dataset_meta(
    robot,
    profile: MotionProfile,
    objective: str | None = None,
    body: bool = False,
    seed: int = 0,
) -> dict:
    """The store's meta: the robot, the candidates, the profile, the controller and, for a
    chosen objective (`chosen_objective`), ``objective``; a ``vary`` profile adds
    ``objectives``, the names its per-item ``objective`` indexes. ``body`` (user robots,
    which no library rebuilds): ``body_rest_positions``, (P', d) rest positions (m, the
    robot's frame, as the candidates') of `body_points`, and ``body_particles``, P. A
    ``disturbed`` profile adds ``scenarios`` (the names its per-item ``scenario`` indexes)
    and ``restart_scenarios`` (per restart of base seed ``seed``: its scenario's name and
    realised parameters, `softsense.data.disturbed.restart_records`)."""
    cand = _candidates(robot, profile)
    meta = {
        "robot": {
            "name": robot.name,
            "params": robot.meta,
            "dim": robot.dim,
            "groups": robot.num_groups,
            "frequency": robot.frequency,
        },
        "candidates": cand.tolist(),
        "candidate_rest_positions": robot.x[cand].round(6).tolist(),
        "channels": channel_names(robot.dim),
        "profile": profile_settings(profile),
        "controller": f"tanh(sum_k W[g,k] sin(2 pi f t + 2 pi k/{BASIS}) + b[g])",
    }
    if objective is not None:
        meta["objective"] = objective
    if body:
        meta["body_rest_positions"] = robot.x[body_points(robot)].round(6).tolist()
        meta["body_particles"] = robot.num_particles
    if profile.vary:  # what the per-item ``objective`` indexes
        meta["objectives"] = list(restart_objectives(robot, profile, objective))
    if profile.disturbed:
        meta["scenarios"] = scenario_names(robot)
        meta["restart_scenarios"] = restart_records(
            robot, profile.duration_s, seed, profile.restarts
        )
    return meta
