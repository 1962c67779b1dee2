"""Gymnasium environments of the soft walkers (issue 20, item 3).

``import softsense.envs`` registers

- ``softsense/SoftWalker-v0``: biped2d (4 actuator groups, 2D);
- ``softsense/SoftQuadruped-v0``: quadruped3d (8 actuator groups, 3D);

each with ``max_episode_steps`` = `EPISODE_STEPS` (33 control steps of 0.03 s: about 1 s of
simulated time), so ``gymnasium.make("softsense/SoftWalker-v0")`` builds a `SoftWalkerEnv`
and ``gymnasium.make_vec("softsense/SoftWalker-v0", num_envs=8)`` a `SoftWalkerVectorEnv`
(the scenes batched in one simulation). The entry points are strings, so registering imports
neither Warp nor the robots and builds nothing; see docs/envs.md.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from ..lazy import lazy_exports

#: Control steps per episode of the registered environments (0.99 s at 0.03 s).
EPISODE_STEPS = 33
#: Registered id -> the robot it holds.
ENV_IDS = {
    "softsense/SoftWalker-v0": "biped2d",
    "softsense/SoftQuadruped-v0": "quadruped3d",
}

for _id, _robot in ENV_IDS.items():
    if _id not in registry:  # importing twice (a reload) must not register twice
        register(
            id=_id,
            entry_point="softsense.envs.walker:SoftWalkerEnv",
            vector_entry_point="softsense.envs.vector:SoftWalkerVectorEnv",
            max_episode_steps=EPISODE_STEPS,
            kwargs={"robot": _robot},
        )

#: Public name -> the submodule that defines it.
_EXPORTS = {
    "SoftWalkerEnv": "walker",
    "SoftWalkerVectorEnv": "vector",
    "WalkerConfig": "config",
    "WALKERS": "config",
}

__all__ = sorted([*_EXPORTS, "ENV_IDS", "EPISODE_STEPS"])


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
