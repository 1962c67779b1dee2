"""Dynamic per-step data: particle `State` and per-step actuation `Control`.

The deformation gradient is stored as its displacement part ``H = F - I`` (dimensionless; 0 at
rest). In float32 a small strain increment ``dt C F ~ 1e-7`` added to ``F ~ I`` is lost to
rounding, which made slow small-amplitude vibrations of float32 runs stiffer, more damped and
stuck with a dead zone; added to ``H`` it is kept (docs/physics.md, "Precision"). `State.F`
gives ``I + H`` for readers.

No ``from __future__ import annotations`` here: Warp reads the kernel annotations at definition
time.
"""

import functools
from dataclasses import dataclass

import numpy as np
import warp as wp

from .types import mat_type, numpy_dtype, vec_type


@functools.cache
def _identity_plus_kernel(dim: int, scalar):
    mat = mat_type(dim, scalar)

    @wp.kernel(module="unique")
    def identity_plus(H: wp.array(dtype=mat), F: wp.array(dtype=mat)):
        p = wp.tid()
        F[p] = wp.identity(n=dim, dtype=scalar) + H[p]

    return identity_plus


@dataclass
class State:
    """Particle state at one step.

    Attributes:
        x: positions, shape (P,) of vec(d), metres.
        v: velocities, shape (P,) of vec(d), m/s.
        C: APIC affine velocity, shape (P,) of mat(d, d), 1/s.
        H: displacement gradient ``H = F - I`` (the deformation gradient minus the identity),
            shape (P,) of mat(d, d), dimensionless; zero at rest. This is what the simulator
            stores and differentiates (``dL/dH = dL/dF``); `F` gives ``I + H``.
        step: number of steps taken since the initial state (host-side counter, used to name
            the step in error messages).
    """

    x: wp.array
    v: wp.array
    C: wp.array
    H: wp.array
    step: int = 0

    @property
    def num_particles(self) -> int:
        return self.x.shape[0]

    @property
    def F(self) -> wp.array:
        """The deformation gradient ``I + H``, shape (P,) of mat(d, d), dimensionless: a new
        array on the state's device (a read-only copy: writing it does not change the state,
        use `set_F`; rounded to the state's precision, so in float32 a strain below ~1e-7 is
        lost in it: compute from `H` where that matters)."""
        H = self.H
        mt = H.dtype
        kernel = _identity_plus_kernel(mt._shape_[0], mt._wp_scalar_type_)
        F = wp.empty_like(H, requires_grad=False)
        wp.launch(kernel, dim=H.shape[0], inputs=[H], outputs=[F], device=H.device)
        F.is_identity_plus_H = True  # lets the sensor kernels refuse it in place of H
        return F

    def set_F(self, F: np.ndarray) -> None:
        """Set the deformation gradient from ``F`` (P, d, d), dimensionless: ``H = F - I``,
        subtracted in float64 before rounding to the state's precision."""
        H = np.asarray(F, np.float64).reshape(self.H.shape[0], *self.H.dtype._shape_)
        H = H - np.eye(H.shape[-1])
        self.H.assign(H.astype(numpy_dtype(self.H.dtype._wp_scalar_type_)))

    def arrays(self) -> tuple[wp.array, wp.array, wp.array, wp.array]:
        """The four arrays in the fixed order (x, v, C, H) used by adjoint code."""
        return (self.x, self.v, self.C, self.H)

    def numpy(self) -> dict[str, np.ndarray]:
        """Copies of the state as NumPy arrays: x, v of shape (P, d); C, H and F = I + H of
        shape (P, d, d) (F rounded to the state's precision)."""
        out = {name: a.numpy().copy() for name, a in zip("xvCH", self.arrays())}
        H = out["H"]
        out["F"] = (H + np.eye(H.shape[-1], dtype=H.dtype)).astype(H.dtype)
        return out

    def assign(self, other: "State") -> None:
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
    H: np.ndarray | None = None,
    device: str = "cpu",
    requires_grad: bool = False,
    step: int = 0,
) -> State:
    """Build a `State` from NumPy arrays.

    Args:
        x: positions (P, d) in metres. ``v`` (P, d, m/s) defaults to zero, ``C`` (P, d, d,
            1/s) to zero.
        F: deformation gradient (P, d, d), dimensionless; stored as ``H = F - I`` (subtracted
            in float64, then rounded). Default the identity (the rest configuration).
        H: the displacement gradient ``F - I`` (P, d, d) instead of ``F`` (keeps strains
            below float32's resolution of ``F``); give at most one of ``F`` and ``H``.
    """
    npdt = numpy_dtype(scalar)
    x = np.asarray(x, dtype=npdt).reshape(-1, dim)
    n = x.shape[0]
    v = np.zeros((n, dim), npdt) if v is None else np.asarray(v, npdt).reshape(n, dim)
    C = np.zeros((n, dim, dim), npdt) if C is None else np.asarray(C, npdt).reshape(n, dim, dim)
    if F is not None and H is not None:
        raise ValueError("give the deformation gradient as F or as H = F - I, not both")
    if F is not None:
        H = np.asarray(F, np.float64).reshape(n, dim, dim) - np.eye(dim)
    H = np.zeros((n, dim, dim), npdt) if H is None else np.asarray(H, npdt).reshape(n, dim, dim)
    vt, mt = vec_type(dim, scalar), mat_type(dim, scalar)
    kw = {"device": device, "requires_grad": requires_grad}
    return State(
        x=wp.array(x, dtype=vt, **kw),
        v=wp.array(v, dtype=vt, **kw),
        C=wp.array(C, dtype=mt, **kw),
        H=wp.array(H, dtype=mt, **kw),
        step=step,
    )


def empty_state_like(state: "State", requires_grad: bool | None = None) -> "State":
    """A zero-filled state with the same shapes, dtypes and device as ``state`` (so ``H = 0``:
    the rest configuration F = I)."""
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
