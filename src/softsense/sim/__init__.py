"""Differentiable MLS-MPM simulator (2D and 3D) on NVIDIA Warp.

The static `Model` (grid, dt, boundaries, per-particle materials) is separate from the dynamic
`State` (x, v, C, F) and the per-step `Control` (actuation per scene and actuator group);
`step(model, state_in, control, state_out)` advances one step. Gradients flow through
`CheckpointedRollout` (Warp tapes over recomputed segments) and the PyTorch bridge in
`softsense.sim.torch_bridge`.
"""

from .builder import ModelBuilder
from .errors import NonFiniteStateError, ParticleOutOfDomainError, SimulationError
from .model import FIXED_COROTATED, NEO_HOOKEAN, Model
from .solver import Grid, as_actuation, rollout, step, zero_actuation
from .state import Control, State, make_state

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
