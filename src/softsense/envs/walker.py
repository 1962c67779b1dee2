"""`SoftWalkerEnv`: one soft walking robot as a Gymnasium environment.

``gymnasium.make("softsense/SoftWalker-v0")`` (biped2d) or ``"softsense/SoftQuadruped-v0"``
(quadruped3d) after ``import softsense.envs``; what an observation, a reward and a termination
are is written once in `softsense.envs.core`, the settings in `softsense.envs.config`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .config import make_config
from .core import WalkerCore

#: ``render_fps`` before an environment knows its control interval (1 / 0.03 s).
DEFAULT_FPS = 33


class SoftWalkerEnv(gym.Env):
    """A soft legged robot on flat ground, actuated per muscle group, sensed by tau strain
    sensors.

    - ``observation_space``: Box(-inf, inf, (tau 2 d,), float32), the readings of the tau
      sensors (per sensor the diagonal Green strain, then its rate in 1/s), or with
      ``observation="latent"`` Box(-inf, inf, (latent,), float32).
    - ``action_space``: Box(-1, 1, (G,), float32), the actuation of each actuator group (a
      fraction of the muscles' full active stress, times ``action_scale``, default 1), held
      for ``interval_s`` (0.03 s).
    - reward: forward progress of the centre of mass towards +x in the interval (m) minus
      ``actuation_cost * mean(u^2)`` (default 1e-3 m), u = ``action_scale`` a the actuation.
    - terminated: a fall or out of domain (`softsense.envs.core`); truncation comes from
      Gymnasium's TimeLimit (``max_episode_steps`` of the registration: 33 steps = 0.99 s).
    - ``render()``: (render_size, render_size, 3) uint8 with ``render_mode="rgb_array"``.
    - ``info``: ``progress`` (m), ``cost`` (m), ``fall``, ``out_of_domain``, ``com`` ((d,) m),
      ``tilt_deg`` (the body's tilt from upright), ``time`` (s simulated since the reset).

    Keyword arguments: the fields of `softsense.envs.config.WalkerConfig` (sensors,
    placement, budget, observation, observer, interval_s, actuation_cost, action_scale,
    fall_tilt_deg, wall_margin, reset_noise, start_x, scene_kwargs, robot_kwargs, precision,
    device, render_size); a bad one is a one-line ``ValueError``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": DEFAULT_FPS}

    def __init__(self, robot: str = "biped2d", render_mode: str | None = None, **settings) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.config = make_config(robot, settings)
        self.core = WalkerCore(self.config, num_scenes=1)
        scenes = self.core.scenes
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.core.control_dt}
        self.observation_space = spaces.Box(
            -np.inf, np.inf, (self.core.observation_size,), np.float32
        )
        self.action_space = spaces.Box(-1.0, 1.0, (scenes.groups,), np.float32)
        self.sensors = self.core.sensors
        self._time = 0.0

    @property
    def control_dt(self) -> float:
        """Simulated seconds per `step` (the interval rounded to whole simulation steps)."""
        return self.core.control_dt

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Back to rest, with a rigid velocity of std ``reset_noise`` per axis from
        ``self.np_random`` (seeded by ``seed``); returns (observation, info)."""
        super().reset(seed=seed)
        velocity = self.core.draw_velocity(self.np_random)[None]
        obs = self.core.reset(np.ones(1, bool), velocity)[0]
        self._time = 0.0
        return obs, {"com": self.core._com[0].copy(), "time": 0.0}

    def step(self, action):
        """Hold ``action`` (G,), clipped to [-1, 1], for one control interval; returns
        (observation, reward, terminated, truncated = False, info)."""
        a = np.asarray(action, np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        t = self.core.step(a[None])
        self._time += self.core.control_dt
        info = {
            "progress": float(t.progress[0]),
            "cost": float(t.cost[0]),
            "fall": bool(t.fall[0]),
            "out_of_domain": bool(t.out_of_domain[0]),
            "com": t.com[0],
            "tilt_deg": float(t.tilt[0]),
            "time": self._time,
        }
        return t.observation[0], float(t.reward[0]), bool(t.terminated[0]), False, info

    def render(self):
        """The present frame, (H, W, 3) uint8, with ``render_mode="rgb_array"``; None
        without a render mode (Gymnasium's convention)."""
        if self.render_mode is None:
            gym.logger.warn(
                "render() without a render_mode: make the env with render_mode='rgb_array'"
            )
            return None
        return self.core.frame(0)

    def positions(self) -> np.ndarray:
        """(P, d) particle positions (m) of the present state, a copy."""
        return self.core.scenes.positions()[0]

    @property
    def masses(self) -> np.ndarray:
        """(P,) particle masses (kg)."""
        return self.core.scenes.mass.copy()
