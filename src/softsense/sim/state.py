"""Dynamic per-step data: particle `State` and per-step actuation `Control`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .types import mat_type, numpy_dtype, vec_type


@dataclass
class State:
    """Particle state at one step.

    Attributes:
        x: positions, shape (P,) of vec(d), metres.
        v: velocities, shape (P,) of vec(d), m/s.
        C: APIC affine velocity, shape (P,) of mat(d, d), 1/s.
        F: deformation gradient, shape (P,) of mat(d, d), dimensionless.
        step: number of steps taken since the initial state (host-side counter, used to name
            the step in error messages).
    """

    x: wp.array
    v: wp.array
    C: wp.array
    F: wp.array
    step: int = 0

    @property
    def num_particles(self) -> int:
        return self.x.shape[0]

    def arrays(self) -> tuple[wp.array, wp.array, wp.array, wp.array]:
        """The four arrays in the fixed order (x, v, C, F) used by adjoint code."""
        return (self.x, self.v, self.C, self.F)

    def numpy(self) -> dict[str, np.ndarray]:
        """Copies of the state as NumPy arrays: x, v of shape (P, d); C, F of shape (P, d, d)."""
        return {name: a.numpy().copy() for name, a in zip("xvCF", self.arrays())}

    def assign(self, other: State) -> None:
        """Copy another state's values into this one's arrays (same shapes and dtypes)."""
        for dst, src in zip(self.arrays(), other.arrays()):
            wp.copy(dst, src)
        self.step = other.step

    def zero_grad(self) -> None:
        """Zero the adjoint arrays, where gradients are enabled."""
        for a in self.arrays():
            if a.grad is not None:
                a.grad.zero_()


def make_state(
    dim: int,
    scalar,
    x: np.ndarray,
    v: np.ndarray | None = None,
    C: np.ndarray | None = None,
    F: np.ndarray | None = None,
    *,
    device: str = "cpu",
    requires_grad: bool = False,
    step: int = 0,
) -> State:
    """Build a `State` from NumPy arrays.

    Args:
        x: positions (P, d) in metres. ``v`` defaults to zero, ``C`` to zero and ``F`` to the
            identity (the rest configuration).
    """
    npdt = numpy_dtype(scalar)
    x = np.asarray(x, dtype=npdt).reshape(-1, dim)
    n = x.shape[0]
    v = np.zeros((n, dim), npdt) if v is None else np.asarray(v, npdt).reshape(n, dim)
    C = np.zeros((n, dim, dim), npdt) if C is None else np.asarray(C, npdt).reshape(n, dim, dim)
    if F is None:
        F = np.broadcast_to(np.eye(dim, dtype=npdt), (n, dim, dim)).copy()
    F = np.asarray(F, npdt).reshape(n, dim, dim)
    vt, mt = vec_type(dim, scalar), mat_type(dim, scalar)
    kw = {"device": device, "requires_grad": requires_grad}
    return State(
        x=wp.array(x, dtype=vt, **kw),
        v=wp.array(v, dtype=vt, **kw),
        C=wp.array(C, dtype=mt, **kw),
        F=wp.array(F, dtype=mt, **kw),
        step=step,
    )


def empty_state_like(state: State, requires_grad: bool | None = None) -> State:
    """A zero-filled state with the same shapes, dtypes and device as ``state``."""
    rg = state.x.requires_grad if requires_grad is None else requires_grad
    return State(*(wp.zeros_like(a, requires_grad=rg) for a in state.arrays()), step=state.step)


@dataclass
class Control:
    """Actuation for one step.

    Attributes:
        actuation: shape (S, G) over the model's scalar type: scene ``s``, actuator group ``g``.
            Dimensionless; the active stress is ``actuation * model.actuation_strength`` (Pa).
            Positive values contract the fibers.
    """

    actuation: wp.array
