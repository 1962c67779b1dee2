"""Disturbance scenarios for walking robots: named, seeded changes of the training conditions.

A `Scenario` says what changes against the conditions the controllers were trained in (flat
ground, the builder's friction 0.5, gravity straight down, the robot alone, the experiment's
horizon): the ground's ``friction``, a ``slope``, a ``push`` (a velocity change of the whole
body at one moment), a ``payload`` (a dense passive block on the robot's back) and the
horizon. `Scenario.realise` draws its random parts (the push's time within a window of the
horizon and its size within +-20 %) from ``numpy.random.default_rng((seed, <name's CRC32>))``,
so a scenario and a seed are one exact configuration, a `Realised`; a scenario with nothing
random (``nominal``, the friction, slope, payload and long ones) realises to the same
configuration for every seed (``seed`` None). `build` turns a robot and a `Realised` into the
scene ``(model, state, steps, disturbance)``; the rollouts (`closed_loop_rollout`,
`open_loop_rollout`) apply the `Disturbance`. `SCENARIOS` is the suite of ``softsense control
--scenarios``; domain randomisation draws from the same API.

Conventions:

- **Slope** by gravity: the ground stays the plane y = ``model.ground_height`` and gravity is
  tilted, ``g = |g| (-sin a, -cos a[, 0])`` with ``|g|`` = 9.8 m/s^2 unchanged, so for a
  positive angle a the robot walks uphill towards +x (gravity pulls it back along the ground).
- **Push**: ``dv`` (m/s) is added to the velocity of every particle of the scene (the robot
  and any payload) at the start of the control interval that contains the push time (see
  `Disturbance`): a uniform velocity change, so no strain and no strain rate change at that
  instant, and the momentum changes by the scene's mass times ``dv``.
- **Payload**: particles of a stiffer, denser passive material on the robot's lattice,
  resting on its top face and appended *after* the robot's particles, so indices 0..P-1 (and
  every sensor index) stay the robot's; the time step stays the robot's (the block's wave
  speed is below twice the robot's, so the default dt, half the CFL bound, remains stable).

Importing this module imports neither Warp nor the robot library (the CLI lists the suite).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, replace

import numpy as np

#: The ground's Coulomb friction of training: `softsense.sim.ModelBuilder`'s default.
TRAINING_FRICTION = 0.5
#: |g| (m/s^2): the builder's default gravity, kept by every slope.
GRAVITY = 9.8
#: The horizon of a scenario that does not set its own: ``softsense control``'s ``--seconds``.
DEFAULT_SECONDS = 0.5


@dataclass(frozen=True)
class Push:
    """A push: at ``time_s`` (s from the start) the velocity change ``dv`` (m/s, (x, y, z);
    the z component only for a 3D robot) is added to every particle."""

    time_s: float
    dv: tuple[float, float, float]


@dataclass(frozen=True)
class Payload:
    """A block resting on the middle of the robot's top face.

    ``size`` (m): its extent along x, y and z (z only for 3D robots); ``density``
    (kg/m^3), ``E`` (Pa) and ``nu``: its material (fixed corotated). The defaults are 4x the
    library robots' density and 8x their E (a wave speed sqrt(2) times theirs): on biped2d the
    block (20 x 10 particles) weighs 12.2 kg per m of depth, 27 % of the robot's 44.4."""

    size: tuple[float, float, float] = (0.08, 0.04, 0.08)
    density: float = 4000.0
    E: float = 4.0e5
    nu: float = 0.3


@dataclass(frozen=True)
class Realised:
    """One exact configuration of a scenario: what `build` simulates.

    ``seed``: the seed it was drawn with (None: the scenario has nothing random).
    ``friction``: the ground's Coulomb coefficient. ``slope_deg``: the ground's slope
    (degrees, positive: uphill towards +x). ``push``: a `Push` or None. ``payload``: a
    `Payload` or None. ``seconds``: the horizon (s). ``shift_x``: where the robot starts
    relative to the centred default (m, rounded to whole grid cells so the particles sit on
    the grid as in training; the long walk starts further back to stay clear of the wall)."""

    name: str
    seed: int | None
    friction: float = TRAINING_FRICTION
    slope_deg: float = 0.0
    push: Push | None = None
    payload: Payload | None = None
    seconds: float = DEFAULT_SECONDS
    shift_x: float = 0.0


@dataclass(frozen=True)
class Scenario:
    """A named change of the training conditions; `realise` draws one configuration.

    ``push_dv``: the push's nominal velocity change (m/s, (x, y, z)) or None; it is scaled by
    a factor drawn from [1 - ``push_jitter``, 1 + ``push_jitter``] and applied at a time drawn
    uniformly from ``push_window`` (fractions of the horizon). ``seconds``: the horizon (s;
    None: the experiment's). ``dims``: the robot dimensions it applies to (a sideways push
    needs a third axis). The other fields are as in `Realised`; the scenarios that carry the
    robot further than the trained walk start further back (``shift_x``) to stay clear of the
    domain's wall (in the trained 0.5 s walk, centred, biped2d's front comes close to it)."""

    name: str
    description: str
    friction: float = TRAINING_FRICTION
    slope_deg: float = 0.0
    push_dv: tuple[float, float, float] | None = None
    push_window: tuple[float, float] = (0.3, 0.7)
    push_jitter: float = 0.2
    payload: Payload | None = None
    seconds: float | None = None
    shift_x: float = 0.0
    dims: tuple[int, ...] = (2, 3)

    @property
    def random(self) -> bool:
        """Whether `realise` draws anything (only a push is random)."""
        return self.push_dv is not None

    def realise(self, seed: int, seconds: float = DEFAULT_SECONDS) -> Realised:
        """The configuration of ``seed``; ``seconds``: the experiment's horizon (s), used when
        the scenario has none of its own. The draws come from ``numpy.random.default_rng((seed,
        crc32(name)))``: the same seed gives the same configuration, other seeds others."""
        horizon = float(self.seconds if self.seconds is not None else seconds)
        if not horizon > 0:
            raise ValueError(f"scenario {self.name}: the horizon must be > 0 s, got {horizon}")
        push = None
        if self.random:
            rng = np.random.default_rng((int(seed), zlib.crc32(self.name.encode())))
            lo, hi = self.push_window
            time_s = float(rng.uniform(lo, hi)) * horizon
            scale = float(rng.uniform(1 - self.push_jitter, 1 + self.push_jitter))
            push = Push(time_s, tuple(scale * float(c) for c in self.push_dv))
        return Realised(
            name=self.name,
            seed=int(seed) if self.random else None,
            friction=self.friction,
            slope_deg=self.slope_deg,
            push=push,
            payload=self.payload,
            seconds=horizon,
            shift_x=self.shift_x,
        )


#: The suite of ``softsense control --scenarios``, by name (walking robots; biped2d first).
SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("nominal", "the training conditions: flat ground, friction 0.5, no push"),
        Scenario(
            "push-back",
            "pushed back: -0.5 m/s (+-20 %) on the whole body at 30-70 % of the walk",
            push_dv=(-0.5, 0.0, 0.0),
        ),
        Scenario(
            "push-forward",
            "pushed on: +0.5 m/s (+-20 %) on the whole body at 30-70 % (start 0.15 m back)",
            push_dv=(0.5, 0.0, 0.0),
            shift_x=-0.15,
        ),
        Scenario(
            "push-lateral",
            "pushed sideways: 0.5 m/s (+-20 %) along z at 30-70 % of the walk (3D)",
            push_dv=(0.0, 0.0, 0.5),
            dims=(3,),
        ),
        Scenario("friction-0.2", "slippery ground: friction 0.2 instead of 0.5", friction=0.2),
        Scenario("friction-1.0", "grippy ground: friction 1.0 instead of 0.5", friction=1.0),
        Scenario("slope-up-5", "uphill: gravity tilted 5 degrees, against +x", slope_deg=5.0),
        Scenario(
            "slope-down-5",
            "downhill: gravity tilted 5 degrees, along +x (start 0.15 m back)",
            slope_deg=-5.0,
            shift_x=-0.15,
        ),
        Scenario(
            "payload",
            "a dense passive block (4000 kg/m^3, 8 x 4 cm) resting on the back",
            payload=Payload(),
        ),
        Scenario(
            "long-2s",
            "the training conditions for 2 s (starting 0.28 m further back)",
            seconds=2.0,
            shift_x=-0.28,
        ),
    )
}


def scenario_names(dim: int | None = None) -> list[str]:
    """Names of `SCENARIOS` in suite order (only those for a ``dim``-D robot when given)."""
    return [n for n, s in SCENARIOS.items() if dim is None or dim in s.dims]


def parse_names(text: str) -> list[str]:
    """Scenario names from ``"all"`` or a comma-separated list (order kept, repeats dropped);
    a one-line ValueError names an unknown one and lists the suite."""
    parts = [p.strip() for p in str(text).split(",") if p.strip()]
    if not parts:
        raise ValueError(f"no scenario given; choose 'all' or from {', '.join(SCENARIOS)}")
    if "all" in parts:
        return ["all"]
    unknown = [p for p in parts if p not in SCENARIOS]
    if unknown:
        raise ValueError(
            f"unknown scenario {unknown[0]!r}; choose 'all' or from {', '.join(SCENARIOS)}"
        )
    return list(dict.fromkeys(parts))


#: Scenarios no controller or dataset is trained in: ``long-2s`` changes only the horizon, which
#: a training run sets itself (its truncation windows, its data's rollout length); it stays
#: the evaluation's test of walking on past the trained horizon.
EVALUATION_ONLY = ("long-2s",)


def training_scenarios(names: list[str] | str, dim: int) -> list[Scenario]:
    """The scenarios of `select` (``names``, ``"all"``: every scenario for a ``dim``-D robot)
    that a controller is trained in: ``"all"`` leaves out `EVALUATION_ONLY`, and naming one of
    them is a one-line ValueError (as is an unknown name or one for another dimension)."""
    chosen = select(names, dim)
    text = names if isinstance(names, str) else ",".join(names)
    if parse_names(text) == ["all"]:
        return [s for s in chosen if s.name not in EVALUATION_ONLY]
    for s in chosen:
        if s.name in EVALUATION_ONLY:
            raise ValueError(
                f"scenario {s.name!r} only changes the horizon and is not trained in; "
                "set the training horizon with --seconds and choose other scenarios"
            )
    return chosen


def select(names: list[str] | str, dim: int) -> list[Scenario]:
    """The scenarios called ``names`` (a list, or text for `parse_names`; ``"all"``: every
    scenario for a ``dim``-D robot); a one-line ValueError for an unknown name or one that
    does not apply to a ``dim``-D robot."""
    names = parse_names(names) if isinstance(names, str) else parse_names(",".join(names))
    if names == ["all"]:
        return [SCENARIOS[n] for n in scenario_names(dim)]
    for n in names:
        if dim not in SCENARIOS[n].dims:
            raise ValueError(f"scenario {n!r} needs a {SCENARIOS[n].dims[0]}D robot, not {dim}D")
    return [SCENARIOS[n] for n in names]


@dataclass(frozen=True)
class Disturbance:
    """What the rollouts apply during a walk: the push ``dv`` (m/s, (d,)) at simulation step
    ``step`` (the step whose interval [step dt, (step + 1) dt) holds the push time).

    Rounding: a rollout controlled every ``interval`` steps applies it at the *start* of the
    control interval that contains that step, i.e. after `push_interval` intervals (step
    ``interval * (step // interval)``), up to one interval (30 ms by default) before the push
    time. The controller's reading at that boundary is unaffected either way: the readings
    are strain and strain rate (from F and C), which a uniform velocity change leaves alone;
    the next reading sees the push through the body's motion."""

    step: int
    dv: tuple[float, ...]

    def push_interval(self, interval: int) -> int:
        """The index k of the control interval at whose start the push is applied."""
        return self.step // max(int(interval), 1)


def gravity_of(slope_deg: float, dim: int) -> tuple[float, ...] | None:
    """Gravity (m/s^2, (dim,)) of a ground sloped by ``slope_deg`` degrees (positive: uphill
    towards +x): ``GRAVITY (-sin a, -cos a[, 0])``; None (the builder's own default, exactly
    ``(0, -9.8[, 0])``) for a flat ground."""
    if slope_deg == 0:
        return None
    a = math.radians(slope_deg)
    return (-GRAVITY * math.sin(a), -GRAVITY * math.cos(a)) + (0.0,) * (dim - 2)


def payload_particles(robot, payload: Payload):
    """A passive `Robot` (the block) in ``robot``'s own frame: on its lattice, centred over its
    footprint (x, and z in 3D), its lowest row one lattice spacing above the robot's highest
    particle (the block rests on the top face)."""
    from ..robots.builder import Material, RobotBuilder
    from ..robots.shapes import Box

    d, h = robot.dim, robot.spacing
    size = np.asarray(payload.size[:d], float)
    if size.shape != (d,) or not np.all(size >= h):
        raise ValueError(f"payload size must be >= the lattice spacing {h} m per axis, got {size}")
    material = Material(payload.E, payload.nu, payload.density, str(robot.material_model[0]))
    block = RobotBuilder("payload", d, h, material).add(Box(np.zeros(d), size)).build()
    lo, hi = robot.x.min(axis=0), robot.x.max(axis=0)
    target = (lo + hi) / 2 - np.ptp(block.x, axis=0) / 2  # lowest corner, centred over the body
    target[1] = hi[1] + h  # the lowest row one spacing above the robot's top row
    # Whole lattice spacings: both lattices have a particle at spacing / 2 from their corner.
    offset = np.round((target - block.x.min(axis=0)) / h) * h
    return block.translated(offset)


def with_payload(robot, payload: Payload):
    """``robot`` and the block of `payload_particles` as one robot: the robot's particles
    first (indices 0..P-1 unchanged), the block's after, passive and unclamped."""
    if len(np.unique(robot.material_model)) > 1:
        # `Robot.add_to` adds one material model at a time: the robot's order would change.
        raise ValueError(f"a payload needs a robot of one material model; {robot.name} has more")
    block = payload_particles(robot, payload)
    cat = np.concatenate
    return replace(
        robot,
        x=cat([robot.x, block.x]),
        group=cat([robot.group, np.full(block.num_particles, -1, robot.group.dtype)]),
        fiber=cat([robot.fiber, block.fiber]),
        E=cat([robot.E, block.E]),
        nu=cat([robot.nu, block.nu]),
        density=cat([robot.density, block.density]),
        material_model=cat([robot.material_model, block.material_model]),
        clamped=cat([robot.clamped, np.zeros(block.num_particles, bool)]),
    )


def disturbance_of(realised: Realised, dt: float, dim: int) -> Disturbance | None:
    """The `Disturbance` of ``realised`` in a scene of time step ``dt`` (s) for a ``dim``-D
    robot: its push at step ``floor(time_s / dt)``, or None without a push. Raises ValueError
    for a push along z on a 2D robot."""
    if realised.push is None:
        return None
    dv = tuple(float(c) for c in realised.push.dv)
    if dim == 2 and dv[2] != 0:
        raise ValueError(f"scenario {realised.name} pushes along z; a 2D robot has no z axis")
    return Disturbance(int(math.floor(realised.push.time_s / dt)), dv[:dim])


def build(
    robot,
    realised: Realised,
    precision: str = "float32",
    res: int | None = None,
    device: str | None = None,
):
    """The scene of ``realised`` for ``robot``: ``(model, state, steps, disturbance)``.

    ``steps``: round(seconds / dt); ``disturbance``: a `Disturbance` for a push, else None
    (`disturbance_of`). Particles 0..P-1 are the robot's, in its own order (as in
    ``robot.finalize()``); a payload's follow. The time step is the robot's own, so control
    intervals keep their length in steps. ``res``: the grid (default: the robot's, as in
    `Robot.to_builder`); ``device``: Warp's (default: Warp's default). Raises ValueError for a
    sideways push on a 2D robot."""
    d = robot.dim
    if realised.push is not None and d == 2 and realised.push.dv[2] != 0:
        raise ValueError(f"scenario {realised.name} pushes along z; {robot.name} is 2D")
    body = robot
    if realised.shift_x:
        cells = 1.0 / (res if res is not None else int(round(1.0 / (2 * robot.spacing))))
        shift = np.zeros(d)
        shift[0] = round(realised.shift_x / cells) * cells
        body = body.translated(shift)
    kwargs = {"friction": float(realised.friction)}
    gravity = gravity_of(realised.slope_deg, d)
    if gravity is not None:
        kwargs["gravity"] = gravity
    if realised.payload is not None:
        # The robot's own time step (a payload stiffer than the robot would shorten it).
        nominal, _ = body.finalize(res, precision=precision, device=device, **kwargs)
        kwargs["dt"] = nominal.dt
        body = with_payload(body, realised.payload)
    model, state = body.finalize(res, precision=precision, device=device, **kwargs)
    steps = int(round(realised.seconds / model.dt))
    return model, state, steps, disturbance_of(realised, model.dt, d)
