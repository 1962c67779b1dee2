"""What a soft-walker environment computes per control step, for S scenes at once.

`WalkerCore` is shared by the single environment (S = 1, `SoftWalkerEnv`) and the vectorised
one (`SoftWalkerVectorEnv`), so both mean the same by an observation, a reward and a
termination:

- observation: the tau sensors' readings at the interval's last step (strain, then strain
  rate, per sensor: `sensor_readings`, as the datasets record a frame and
  `softsense.control.closed_loop.SensorReader` reads with ``average=False``), flattened to
  (tau 2 d,) float32; or the ONNX observer's latent of them.
- reward: the centre of mass's progress towards +x over the interval (m) minus
  ``actuation_cost * mean(u^2)`` over the G groups, u = ``action_scale`` a the actuation
  applied (a the action clipped to [-1, 1]).
- terminated: a fall (the body's up axis tilted more than ``fall_tilt_deg``, 80 degrees, from
  vertical: `tilt_deg`) or out of domain (a particle within ``wall_margin`` cells of a side
  wall or the ceiling, a non-finite state, or a particle the solver flagged).

Why a fall is a tilt and not a low centre of mass: the disturbance suite measured that
biped2d's optimised open-loop gaits crouch to 38-48 % of their start height while walking
(the soft legs splay), as low as a body lying on its side, and tilt by at most 13-18 degrees;
a 2 s walk reared to 71.5 degrees and walked on. 80 degrees is the suite's rule
(`softsense.control.falls`: `tilt_degrees`, `FALL_TILT_DEG`, one definition for both), so an
episode ends where the suite counts a fall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control.falls import tilt_degrees
from ..robots import make_robot
from ..viz.frames import label_colors, project, render_frame
from .config import WalkerConfig
from .scene import WalkerScenes
from .sensors import check_sensors, default_sensors, placement_sensors


@dataclass
class Transition:
    """One control step of S scenes: ``observation`` (S, k) float32, ``reward`` (S,),
    ``terminated`` (S,) bool, and the parts: ``progress`` (S,) m, ``cost`` (S,) m, ``fall``
    and ``out_of_domain`` (S,) bool, ``com`` (S, d) m, ``tilt`` (S,) degrees."""

    observation: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    progress: np.ndarray
    cost: np.ndarray
    fall: np.ndarray
    out_of_domain: np.ndarray
    com: np.ndarray
    tilt: np.ndarray


def tilt_deg(rest: np.ndarray, x: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """(S,) degrees between vertical and the body's up axis after the best rigid rotation
    from ``rest`` (P, d) to each scene's ``x`` (S, P, d), m: the one fall rule's tilt,
    `softsense.control.falls.tilt_degrees`, of a stack of scenes."""
    return np.atleast_1d(tilt_degrees(rest, x, mass))


class WalkerCore:
    """The scenes, the sensors, the observer and the bookkeeping of S walking episodes.

    Attributes: ``config``, ``scenes`` (`WalkerScenes`), ``sensors`` (tau,) particle indices,
    ``steps_per_action`` (simulation steps an action is held), ``control_dt`` (s),
    ``observation_size`` (k), ``observer`` (an `OnnxObserver` or None).
    """

    def __init__(self, config: WalkerConfig, num_scenes: int) -> None:
        self.config = config
        try:
            robot = make_robot(config.robot, **config.robot_kwargs)
        except TypeError as e:
            raise ValueError(f"robot_kwargs do not fit {config.robot}: {e}") from None
        self.scenes = s = WalkerScenes(
            robot, num_scenes, config.scene_kwargs, config.start_x, config.precision, config.device
        )
        if config.sensors is not None:
            self.sensors = check_sensors(config.sensors, s.P, s.clamped)
        elif config.placement is not None:
            found = placement_sensors(config.placement, config.robot)
            self.sensors = check_sensors(found, s.P, s.clamped)
        else:
            self.sensors = default_sensors(s.rest, s.clamped, config.budget)
        self.reader = s.reader(self.sensors)
        self.channels = 2 * s.dim
        self.observer = None
        if config.observation == "latent":
            from .observer import OnnxObserver

            self.observer = OnnxObserver(config.observer, len(self.sensors), self.channels)
        dt = s.model.dt
        self.steps_per_action = max(1, int(round(config.interval_s / dt)))
        self.control_dt = self.steps_per_action * dt
        self.observation_size = (
            self.observer.latent if self.observer else len(self.sensors) * self.channels
        )
        self.ground = s.model.ground_height
        self._com = np.repeat(s.com(s.rest[None]), s.S, axis=0)
        self._readings = np.zeros((s.S, len(self.sensors), self.channels), np.float32)
        self._colors = label_colors(s.model.group.numpy()[: s.P])
        uv, _ = project(s.rest)
        self._view_edge = 2.2 * float(np.max(np.ptp(uv, axis=0)))
        self._view_floor = float(uv[:, 1].min())

    def reset(self, scenes: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Put ``scenes`` (S,) bool at rest with rigid velocities ``velocity`` (S, d) m/s;
        returns the (S, k) observations of every scene (the others' unchanged)."""
        rows = np.asarray(scenes, bool)
        self.scenes.reset(rows, velocity)
        x = self.scenes.positions()
        self._com[rows] = self.scenes.com(x)[rows]
        self._readings[rows] = self.reader.read()[rows]
        return self.observe()

    def observe(self) -> np.ndarray:
        """(S, k) float32: the last finite readings, flattened, or their latent."""
        if self.observer is not None:
            return self.observer(self._readings)
        return self._readings.reshape(self.scenes.S, -1).copy()

    def step(self, actions: np.ndarray) -> Transition:
        """Hold ``actions`` (S, G), clipped to [-1, 1] and times ``action_scale``, for one
        control interval."""
        c, s = self.config, self.scenes
        a = np.clip(np.asarray(actions, np.float64).reshape(s.S, s.groups), -1.0, 1.0)
        a = c.action_scale * a  # the actuation applied (the scale is 1 unless configured)
        flagged = s.advance(a, self.steps_per_action)
        x = s.positions()
        com = s.com(x)
        readings = self.reader.read()
        readable = np.isfinite(readings).all(axis=(1, 2))
        finite = np.isfinite(com).all(axis=1)
        out = flagged | s.out_of_domain(x, c.wall_margin) | ~readable | ~finite
        # A state that blew up keeps the last finite readings and position, so the
        # observation stays in its space and the progress is what was walked before.
        self._readings[readable] = readings[readable]
        progress = np.where(finite, com[:, 0] - self._com[:, 0], 0.0)
        self._com[finite] = com[finite]
        tilt = np.zeros(s.S)
        tilt[finite] = tilt_deg(s.rest, x[finite], s.mass)
        fall = tilt > c.fall_tilt_deg
        cost = c.actuation_cost * np.mean(a**2, axis=1)
        return Transition(
            observation=self.observe(),
            reward=progress - cost,
            terminated=fall | out,
            progress=progress,
            cost=cost,
            fall=fall,
            out_of_domain=out,
            com=self._com.copy(),
            tilt=tilt,
        )

    def draw_velocity(self, rng: np.random.Generator) -> np.ndarray:
        """(d,) a reset's rigid velocity (m/s), Gaussian of std ``reset_noise`` per axis
        (nothing is drawn when it is 0, so such an env consumes no random numbers)."""
        if self.config.reset_noise == 0:
            return np.zeros(self.scenes.dim)
        return rng.normal(0.0, self.config.reset_noise, size=self.scenes.dim)

    def frame(self, scene: int) -> np.ndarray:
        """(size, size, 3) uint8 picture of scene ``scene``: the body coloured by actuator
        group, the sensors marked, the view following the centre of mass along x
        (`softsense.viz.frames.render_frame`)."""
        x = self.scenes.positions()[scene]
        if not np.isfinite(x).all():
            x = np.where(np.isfinite(x), x, 0.0)
        edge = self._view_edge
        centre = project(self._com[scene][None])[0][0, 0]
        lo = np.array([centre - edge / 2, self._view_floor - 0.2 * edge])
        return render_frame(
            x,
            self._colors,
            (lo, edge),
            size=self.config.render_size,
            ground=self.ground,
            markers=self.sensors,
        )
