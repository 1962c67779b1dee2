"""Differentiable MLS-MPM simulator (2D and 3D) on NVIDIA Warp.

The static `Model` (grid, dt, boundaries, per-particle materials) is separate from the dynamic
`State` (x, v, C, H = F - I; `State.F` gives F) and the per-step `Control` (actuation per scene and actuator group);
`step(model, state_in, control, state_out)` advances one step. Gradients flow through
`CheckpointedRollout` (Warp tapes over recomputed segments) and the PyTorch bridge in
`softsense.sim.torch_bridge`.

Importing this package makes Warp quiet (no banner, module-load lines or missing-CUDA-driver
warning) unless ``SOFTSENSE_VERBOSE=1``; see `softsense.sim.warp_config`.
"""

from .warp_config import configure as _configure_warp

_configure_warp()

from .builder import ModelBuilder  # noqa: E402
from .errors import NonFiniteStateError, ParticleOutOfDomainError, SimulationError  # noqa: E402
from .model import FIXED_COROTATED, NEO_HOOKEAN, Model  # noqa: E402
from .solver import Grid, as_actuation, rollout, step, zero_actuation  # noqa: E402
from .state import Control, State, make_state  # noqa: E402

__all__ = [
    "FIXED_COROTATED",
    "NEO_HOOKEAN",
    "Control",
    "Grid",
    "Model",
    "ModelBuilder",
    "NonFiniteStateError",
    "ParticleOutOfDomainError",
    "SimulationError",
    "State",
    "as_actuation",
    "make_state",
    "rollout",
    "step",
    "zero_actuation",
]
