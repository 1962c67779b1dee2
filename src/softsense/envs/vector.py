"""`SoftWalkerVectorEnv`: N soft walkers as batched scenes of one simulation.

``gymnasium.make_vec("softsense/SoftWalker-v0", num_envs=N)`` builds it (the registration's
``vector_entry_point``): the N robots are copies in one `Model` (``finalize(num_scenes=N)``),
so one kernel launch steps them all and they never touch. Sub-environment ``i`` means what a
`SoftWalkerEnv` means (`softsense.envs.core`), and with ``reset(seed=s)`` it draws its reset
noise as a `SoftWalkerEnv` reset with seed ``s + i`` does (as `gymnasium.vector.SyncVectorEnv`
seeds its copies), so it walks the same episode for the same actions.

Autoreset is Gymnasium's default, next-step: after a sub-environment ends (terminated, or
truncated at ``max_episode_steps``), the next `step` ignores its action, puts it back at rest
and returns its first observation with reward 0 and neither flag set. All scenes step together,
so that scene is simulated through the interval with zero action and then overwritten.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .config import make_config
from .core import WalkerCore


class SoftWalkerVectorEnv(VectorEnv):
    """``num_envs`` walkers in one batched simulation.

    Args:
        num_envs: N, the batched scenes (>= 1).
        robot: as `SoftWalkerEnv`.
        max_episode_steps: control steps after which a sub-environment is truncated (None:
            never; `gymnasium.make_vec` passes the registration's 33).
        render_mode: None or ``"rgb_array"`` (`render` returns one frame per scene).
        settings: the fields of `softsense.envs.config.WalkerConfig`.

    ``step`` returns ``(obs (N, k) float32, reward (N,), terminated (N,), truncated (N,),
    info)``; ``info`` holds ``progress``, ``cost``, ``fall``, ``out_of_domain`` (N,) and
    ``com`` (N, d), ``tilt_deg`` (N,), each with its ``_name`` mask (all True), as Gymnasium's vector infos.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 33,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        robot: str = "biped2d",
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        **settings,
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool)
            or not isinstance(max_episode_steps, int)
            or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be None or an integer >= 1, got {max_episode_steps!r}"
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.num_envs, self.render_mode = num_envs, render_mode
        self.max_episode_steps = max_episode_steps
        self.config = make_config(robot, settings)
        self.core = WalkerCore(self.config, num_scenes=num_envs)
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.core.control_dt}
        self.single_observation_space = spaces.Box(
            -np.inf, np.inf, (self.core.observation_size,), np.float32
        )
        self.single_action_space = spaces.Box(-1.0, 1.0, (self.core.scenes.groups,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.sensors = self.core.sensors
        self._rngs: list[np.random.Generator] | None = None
        self._elapsed = np.zeros(num_envs, np.int64)
        self._autoreset = np.zeros(num_envs, bool)

    @property
    def control_dt(self) -> float:
        """Simulated seconds per `step`."""
        return self.core.control_dt

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Every scene (or those of ``options["reset_mask"]``, (N,) bool) back to rest.
        ``seed``: an int s seeds scene i with s + i, a list one seed per scene; None keeps
        the generators (seeded from the OS on the first reset)."""
        super().reset(seed=seed if isinstance(seed, int) else None)
        seeds = self._seeds(seed)
        if seeds is not None or self._rngs is None:
            seeds = seeds or [None] * self.num_envs
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        mask = np.ones(self.num_envs, bool)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], bool).reshape(self.num_envs)
        obs = self._reset_scenes(mask)
        self._autoreset[mask] = False
        return obs, {}

    def step(self, actions):
        """One control interval of every scene (see the module docstring for autoreset)."""
        a = np.asarray(actions, np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions must have shape {self.action_space.shape}, got {a.shape}")
        again = self._autoreset.copy()
        a = np.where(again[:, None], 0.0, a)
        t = self.core.step(a)
        self._elapsed += 1
        terminated = t.terminated & ~again
        truncated = np.zeros(self.num_envs, bool)
        if self.max_episode_steps is not None:
            truncated = (self._elapsed >= self.max_episode_steps) & ~terminated & ~again
        reward = np.where(again, 0.0, t.reward)
        obs = t.observation
        if again.any():
            obs = self._reset_scenes(again)
        self._autoreset = terminated | truncated
        info = {}
        parts = {"tilt_deg": "tilt"}
        for name in ("progress", "cost", "fall", "out_of_domain", "com", "tilt_deg"):
            value = getattr(t, parts.get(name, name)).copy()
            value[again] = 0
            info[name], info[f"_{name}"] = value, ~again
        return obs, reward, terminated, truncated, info

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One (H, W, 3) uint8 frame per scene with ``render_mode="rgb_array"``, else None."""
        if self.render_mode is None:
            return None
        return tuple(self.core.frame(i) for i in range(self.num_envs))

    def _reset_scenes(self, mask: np.ndarray) -> np.ndarray:
        velocity = np.zeros((self.num_envs, self.core.scenes.dim))
        for i in np.flatnonzero(mask):
            velocity[i] = self.core.draw_velocity(self._rngs[i])
        self._elapsed[mask] = 0
        return self.core.reset(mask, velocity)

    def _seeds(self, seed) -> list[int] | None:
        if seed is None:
            return None
        if isinstance(seed, int) and not isinstance(seed, bool):
            return [seed + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed must be an int or {self.num_envs} seeds, got {len(seeds)}")
        return seeds
