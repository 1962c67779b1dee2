"""S copies of a walking robot in one batched simulation, stepped forward only.

The cheapest forward path of `softsense.sim`: the three kernels of a step recorded once and
replayed (`StepReplay`, as `softsense.sim.rollout` does), on two ping-pong states that live as
long as the environment, with the actuation of a control interval written once into one
(S, G) array and the error slots read once per interval. No tape, no checkpoints, no torch:
the differentiable paths (`CheckpointedRollout`, the torch bridge) allocate their buffers and
record the adjoint launches, which an environment never uses.

Batched scenes (``num_scenes = S``, `ModelBuilder.finalize`) share one launch and never
interact: particle ``k`` of scene ``s`` is ``s * P + k``.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..robots import Robot
from ..sensing import as_index_array, launch_sensor_readings
from ..sim.kernels_common import NO_ERROR
from ..sim.solver import Grid, StepReplay
from ..sim.state import empty_state_like
from .config import DEFAULT_DOMAIN


def default_origin(robot: Robot, scene_kwargs: dict, start_x: float | None) -> np.ndarray:
    """Where the robot's frame goes (m): its rearmost particle ``start_x`` (None: a quarter
    of the domain) from the domain's x = 0 face, standing on the ground, centred across (3D).
    The grid and ground settings are read from ``scene_kwargs`` (with its ``domain_size``) as
    `Robot.to_builder` and `ModelBuilder` default them."""
    size = float(scene_kwargs["domain_size"])
    start_x = size / 4 if start_x is None else start_x
    res = scene_kwargs.get("res") or int(round(size / (2 * robot.spacing)))
    ground = scene_kwargs.get("ground_height")
    if ground is None:
        ground = int(scene_kwargs.get("bound", 3)) * size / res
    lo, span = robot.x.min(axis=0), np.ptp(robot.x, axis=0)
    origin = size / 2 - lo - span / 2
    origin[0] = start_x - lo[0]
    origin[1] = float(ground) - lo[1]
    return origin


class WalkerScenes:
    """The simulation of S copies of ``robot``: build, hold an action for n steps, read.

    Attributes: ``model`` (the batched `Model`), ``P`` particles per scene, ``S`` scenes,
    ``dim``, ``groups`` (G), ``mass`` (P,) kg, ``rest`` (P, d) rest positions (m),
    ``clamped`` (P,) bool.
    """

    def __init__(
        self,
        robot: Robot,
        num_scenes: int,
        scene_kwargs: dict,
        start_x: float | None,
        precision: str = "float32",
        device: str | None = None,
    ) -> None:
        kwargs = dict(scene_kwargs)
        kwargs.setdefault("domain_size", DEFAULT_DOMAIN[robot.dim])
        origin = kwargs.pop("origin", None)
        if origin is None:
            origin = default_origin(robot, kwargs, start_x)
        builder = robot.to_builder(kwargs.pop("res", None), origin=origin, **kwargs)
        self.model, state0 = builder.finalize(
            precision=precision, device=device, num_scenes=num_scenes
        )
        m = self.model
        self.S, self.dim, self.groups = num_scenes, m.dim, max(m.num_groups, 1)
        self.P = m.num_particles // num_scenes
        self.mass = m.mass.numpy()[: self.P].astype(np.float64)
        self.rest = state0.x.numpy()[: self.P].astype(np.float64)
        self.clamped = m.fixed.numpy()[: self.P] != 0
        self._npdt = m.numpy_scalar()
        self._states = (empty_state_like(state0), empty_state_like(state0))
        self._states[0].assign(state0)
        self._grid = Grid.allocate(m)
        self._act = wp.zeros((num_scenes, self.groups), dtype=m.scalar, device=m.device)
        self._replay = StepReplay(m, *self._states, self._grid, self._act)
        self._current = 0  # which of the two states holds the present

    @property
    def state(self):
        """The present `State` (one of two buffers: copy what you keep)."""
        return self._states[self._current]

    def advance(self, actions: np.ndarray, steps: int) -> np.ndarray:
        """Hold ``actions`` (S, G) for ``steps`` steps; returns the (S,) bool scenes whose
        particles the solver found off the grid or non-finite (its error slots, read and
        cleared once: the particle a slot names gives its scene)."""
        self._act.assign(np.asarray(actions, self._npdt).reshape(self.S, self.groups))
        for _ in range(steps):
            self._replay.step(self._current, self._act, 0)
            self._current = 1 - self._current
        keys = self._grid.err.numpy()
        failed = np.zeros(self.S, bool)
        if np.any(keys != NO_ERROR):
            for key in keys[keys != NO_ERROR]:  # err_offset 0: a key is a particle index
                failed[min(int(key) // self.P, self.S - 1)] = True
            self._grid.err.assign(np.full(2, NO_ERROR, np.int32))
        return failed

    def positions(self) -> np.ndarray:
        """(S, P, d) float64 particle positions (m), a copy."""
        return self.state.x.numpy().reshape(self.S, self.P, self.dim).astype(np.float64)

    def com(self, x: np.ndarray) -> np.ndarray:
        """(S, d) centre of mass (m) of positions ``x`` (S, P, d)."""
        return np.einsum("p,spd->sd", self.mass, x) / self.mass.sum()

    def reader(self, sensors: np.ndarray) -> SensorRows:
        """A reader of the particles ``sensors`` (tau,) of every scene."""
        return SensorRows(self, sensors)

    def out_of_domain(self, x: np.ndarray, margin: float) -> np.ndarray:
        """(S,) bool: a particle of the scene within ``margin`` cells of a side wall or the
        ceiling (the walls are ``bound`` nodes thick; the floor is the ground, where a walker
        belongs), or a non-finite position."""
        m = self.model
        lo, hi = (m.bound + margin) * m.dx, (m.res - m.bound - margin) * m.dx
        with np.errstate(invalid="ignore"):
            near = (x > hi).any(axis=(1, 2))
            sides = np.delete(np.arange(self.dim), 1)  # the floor (axis 1, low side) is ground
            near |= (x[:, :, sides] < lo).any(axis=(1, 2))
        return near | ~np.isfinite(x).all(axis=(1, 2))

    def reset(self, scenes: np.ndarray, velocity: np.ndarray) -> None:
        """Put the scenes ``scenes`` (S,) bool back at rest (x = rest, C = 0, H = 0) with a
        rigid velocity ``velocity`` (S, d) m/s (rows of other scenes are ignored)."""
        rows = np.asarray(scenes, bool)
        state = self.state
        x, v, C, H = (a.numpy().copy() for a in state.arrays())
        shaped = [a.reshape(self.S, self.P, *a.shape[1:]) for a in (x, v, C, H)]
        shaped[0][rows] = self.rest.astype(self._npdt)
        shaped[1][rows] = np.asarray(velocity, self._npdt)[rows][:, None, :]
        shaped[2][rows] = 0
        shaped[3][rows] = 0
        for array, values in zip(state.arrays(), (x, v, C, H)):
            array.assign(values)


class SensorRows:
    """The strain-sensor readings of the same tau particles in every scene: the Warp kernel
    of the datasets (`softsense.sensing.launch_sensor_readings`, on the state's H = F - I and
    C), into one preallocated (S tau, 2 d) array."""

    def __init__(self, scenes: WalkerScenes, sensors: np.ndarray) -> None:
        self.scenes = scenes
        self.tau = len(sensors)
        rows = (np.arange(scenes.S)[:, None] * scenes.P + np.asarray(sensors)[None]).reshape(-1)
        m = scenes.model
        self._idx = as_index_array(rows, m.num_particles, m.device)
        self._out = wp.zeros((len(rows), 2 * m.dim), dtype=m.scalar, device=m.device)

    def read(self) -> np.ndarray:
        """(S, tau, 2 d) float32 readings of the present state: per sensor the diagonal Green
        strain (dimensionless), then its rate (1/s)."""
        state = self.scenes.state
        launch_sensor_readings(state.H, state.C, self._out, self._idx)
        out = np.array(self._out.numpy(), np.float32)
        return out.reshape(self.scenes.S, self.tau, -1)
