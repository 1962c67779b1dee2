"""Named exceptions raised when a simulation leaves the physical regime.

Both carry the step at which the problem first appeared and the index of the first offending
particle, so a failing rollout points at a place to look instead of silently producing NaN.
"""

from __future__ import annotations


class SimulationError(RuntimeError):
    """Base class for errors detected while stepping a scene.

    Attributes:
        step: index of the step (0-based, counted from the state's ``step``) that produced the
            bad value.
        particle: index of the first offending particle (global index over all batched scenes).
    """

    def __init__(self, message: str, step: int, particle: int) -> None:
        super().__init__(message)
        self.step = step
        self.particle = particle


class ParticleOutOfDomainError(SimulationError):
    """A particle's interpolation stencil left the simulation grid."""


class NonFiniteStateError(SimulationError):
    """A particle's position, velocity or affine velocity became NaN or infinite."""
