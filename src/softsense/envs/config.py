"""The settings of a soft-walker environment, typed once and checked once.

`WalkerConfig` is what `SoftWalkerEnv` and `SoftWalkerVectorEnv` take as keyword arguments
(``gymnasium.make("softsense/SoftWalker-v0", interval_s=0.02, ...)``); every field has its
doc line here, and `WalkerConfig.check` turns a bad value into a one-line ``ValueError``
before anything is built.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from ..control.falls import FALL_TILT_DEG

#: The walking robots of the library an environment can hold (`softsense.robots.LEGGED`).
WALKERS = ("biped2d", "elephant2d", "quadruped3d", "hexapod3d")
#: What an observation is: the raw sensor readings or the ONNX observer's latent.
OBSERVATIONS = ("readings", "latent")
#: The keys of ``scene_kwargs``: `Robot.to_builder`'s placement and `ModelBuilder`'s settings.
SCENE_KEYS = (
    "res",
    "domain_size",
    "origin",
    "dt",
    "gravity",
    "bound",
    "ground_height",
    "friction",
    "actuation_strength",
    "clamp_nodes",
)
#: Edge of the cubic domain (m) per dimension when ``scene_kwargs`` gives none. 2D: 2 m (a
#: 256^2 grid at the robot's 2 particles per cell), so a walker that sprawls backwards or walks
#: 1 m forwards stays clear of the walls; it cost +12 % per control step against 1 m (biped2d,
#: zero action, 2-core box). 3D: 1 m, the robots' own default (64^3): 2 m doubled the cost of
#: a quadruped3d step (0.47 -> 1.0 s).
DEFAULT_DOMAIN = {2: 2.0, 3: 1.0}
#: tau of the default sensor choice (the closed loop of ``softsense control`` reads 20).
DEFAULT_BUDGET = 20


@dataclass
class WalkerConfig:
    """One environment's settings (SI units)."""

    #: The library robot, one of `WALKERS` (``biped2d`` for SoftWalker-v0, ``quadruped3d``
    #: for SoftQuadruped-v0).
    robot: str = "biped2d"
    #: Sensor particles, (tau,) indices into one robot's particles, in the order the
    #: observation lists them; None: ``placement`` or the default choice.
    sensors: list[int] | None = None
    #: A ``placement.json`` as ``softsense place`` writes it (its ``particle_indices`` are
    #: read); None: ``sensors`` or the default choice.
    placement: str | None = None
    #: tau of the default choice (farthest-point over the motion datasets' candidates; see
    #: `softsense.envs.sensors.default_sensors`), used when neither sensors nor placement is
    #: given.
    budget: int = DEFAULT_BUDGET
    #: ``"readings"`` (strain and strain rate of the tau sensors, flattened) or ``"latent"``
    #: (the ``observer``'s latent of those readings).
    observation: str = "readings"
    #: The ONNX observer (``observer.onnx`` of ``softsense export``) for
    #: ``observation="latent"``.
    observer: str | None = None
    #: Control interval (s): an action is held for round(interval_s / dt) simulation steps
    #: (0.03 s, as ``softsense control``).
    interval_s: float = 0.03
    #: Weight of the actuation cost (m): the reward is the progress (m) minus
    #: ``actuation_cost * mean(u^2)`` per control step, u the actuation applied.
    actuation_cost: float = 1e-3
    #: The actuation applied is u = ``action_scale`` a, the action a clipped to [-1, 1]: 1
    #: gives the whole range of the muscles' active stress; 0.5 keeps a policy within half of
    #: it (uniformly random full-range actions tip biped2d over in some episodes, at half
    #: range they do not; docs/envs.md).
    action_scale: float = 1.0
    #: A fall: the body's up axis tilted more than this many degrees from vertical (the best
    #: rigid rotation from rest, `softsense.control.falls.tilt_degrees`); by default the
    #: threshold the disturbance suite of ``softsense control --scenarios`` counts a fall by.
    fall_tilt_deg: float = FALL_TILT_DEG
    #: Out of domain: a particle within this many grid cells of a wall (the side walls and
    #: the ceiling; the floor is the ground).
    wall_margin: float = 3.0
    #: Standard deviation (m/s) of the random rigid velocity given to the body at reset,
    #: per axis, drawn from the env's ``np_random``; 0 makes every reset the same.
    reset_noise: float = 0.02
    #: Where the robot's rearmost particle starts (m from the domain's x = 0 face); None: a
    #: quarter of the domain, which leaves room to sprawl backwards and to walk towards +x.
    #: Ignored when ``scene_kwargs`` gives an ``origin``.
    start_x: float | None = None
    #: Passed to the robot's builder (`SCENE_KEYS`: friction, gravity, dt, res, domain_size,
    #: origin, ...), e.g. a disturbance scenario's ground friction or tilted gravity. The
    #: domain defaults to `DEFAULT_DOMAIN` (the grid spacing stays the robot's default).
    scene_kwargs: dict = field(default_factory=dict)
    #: Passed to the robot's factory (e.g. ``{"E": 3e4}`` for a softer biped2d).
    robot_kwargs: dict = field(default_factory=dict)
    #: ``"float32"`` or ``"float64"``.
    precision: str = "float32"
    #: Warp device (``"cpu"``, ``"cuda:0"``); None: CUDA when present, as the simulator.
    device: str | None = None
    #: Edge of the square ``render()`` image (pixels).
    render_size: int = 256

    def check(self) -> WalkerConfig:
        """Raise a one-line ``ValueError`` naming the first bad field; return ``self``."""
        if self.robot not in WALKERS:
            raise ValueError(f"robot must be a walking robot, one of {WALKERS}; got {self.robot!r}")
        if self.sensors is not None and self.placement is not None:
            raise ValueError("give the sensors as sensors= or as placement=, not both")
        if isinstance(self.budget, bool) or not isinstance(self.budget, int) or self.budget < 1:
            raise ValueError(f"budget (tau) must be an integer >= 1, got {self.budget!r}")
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {self.observation!r}")
        if self.observation == "latent" and self.observer is None:
            raise ValueError("observation='latent' needs observer= an ONNX file (softsense export)")
        if self.observation != "latent" and self.observer is not None:
            raise ValueError("observer= is read only with observation='latent'")
        _positive("interval_s", self.interval_s, "s")
        _at_least_zero("actuation_cost", self.actuation_cost, "m")
        if not (_number(self.action_scale) and 0 < self.action_scale <= 1):
            raise ValueError(f"action_scale must lie in (0, 1], got {self.action_scale!r}")
        _at_least_zero("reset_noise", self.reset_noise, "m/s")
        _at_least_zero("wall_margin", self.wall_margin, "cells")
        if self.start_x is not None:
            _at_least_zero("start_x", self.start_x, "m")
        if not (_number(self.fall_tilt_deg) and 0 < self.fall_tilt_deg < 180):
            raise ValueError(
                f"fall_tilt_deg must lie in (0, 180) degrees, got {self.fall_tilt_deg!r}"
            )
        for name in ("scene_kwargs", "robot_kwargs"):
            if not isinstance(getattr(self, name), dict):
                raise ValueError(f"{name} must be a dict, got {type(getattr(self, name)).__name__}")
        unknown = sorted(set(self.scene_kwargs) - set(SCENE_KEYS))
        if unknown:
            raise ValueError(f"unknown scene_kwargs {unknown}; choose from {', '.join(SCENE_KEYS)}")
        if self.precision not in ("float32", "float64"):
            raise ValueError(f"precision must be 'float32' or 'float64', got {self.precision!r}")
        if isinstance(self.render_size, bool) or not isinstance(self.render_size, int):
            raise ValueError(f"render_size must be an integer >= 16, got {self.render_size!r}")
        if self.render_size < 16:
            raise ValueError(f"render_size must be an integer >= 16, got {self.render_size}")
        return self


def make_config(robot: str, settings: dict) -> WalkerConfig:
    """A checked `WalkerConfig` from an env's keyword arguments; an unknown keyword is a
    one-line ``ValueError`` listing the known ones."""
    known = {f.name for f in fields(WalkerConfig)}
    unknown = sorted(set(settings) - known)
    if unknown:
        raise ValueError(f"unknown settings {unknown}; choose from {', '.join(sorted(known))}")
    settings = dict(settings)
    for name in ("scene_kwargs", "robot_kwargs"):
        if settings.get(name) is None:
            settings[name] = {}
    return WalkerConfig(robot=robot, **settings).check()


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _positive(name: str, value, unit: str) -> None:
    if not (_number(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0 ({unit}), got {value!r}")


def _at_least_zero(name: str, value, unit: str) -> None:
    if not (_number(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number >= 0 ({unit}), got {value!r}")
