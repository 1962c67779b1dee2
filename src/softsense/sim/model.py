"""The static description of a scene: grid, time step, boundaries and per-particle materials.

A `Model` never changes during a rollout (the dynamic data lives in `State` and `Control`). It is
built from NumPy arrays by `ModelBuilder` (see ``builder.py``), which validates every value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .types import numpy_dtype, vec_type

#: Material ids.
FIXED_COROTATED = 0
NEO_HOOKEAN = 1
MATERIALS = {"fixed_corotated": FIXED_COROTATED, "neo_hookean": NEO_HOOKEAN}

#: Courant number used for the elastic time-step bound ``dt <= CFL * dx / c_max``. Explicit
#: MLS-MPM with quadratic B-splines is stable well below 1; 0.4 leaves margin for large
#: deformation and active stress (measured: the demo scenes stay stable at 0.4).
CFL = 0.4


@dataclass
class Model:
    """Static scene data shared by every step.

    Grid and time (all SI): ``res`` grid nodes per axis with spacing ``dx`` (m), the domain is
    ``[0, res*dx]^dim``; time step ``dt`` (s); ``gravity`` (m/s^2, axis 1 is up).

    Boundaries: ``bound`` nodes at each face are frictionless walls; the ground plane is at
    ``ground_height`` (m) with Coulomb coefficient ``friction`` (``math.inf`` = sticky).

    Per-particle arrays, each of shape (P,): ``mass`` (kg), ``vol`` (m^dim), ``E`` Young's
    modulus (Pa), ``nu`` Poisson ratio, ``material`` id (int32), ``group`` actuator group (int32,
    -1 passive), ``fiber`` unit fiber direction in material space (vec(dim)), ``fixed`` clamped
    flag (int32), ``scene`` index of the batched scene the particle belongs to (int32).

    Batching: ``num_scenes`` independent copies share one launch; each has its own block of
    ``res**dim`` grid nodes, so they never interact.

    ``min_node_mass`` (kg): grid nodes with less mass are treated as empty. A particle exactly
    half-way between nodes gives its outermost nodes weights ~eps^2 per axis, so in 3D a node can
    hold 1e-25 of a particle's mass; its velocity mv/m is harmless forward, but the adjoint
    (mv/m^2) overflows float32. The builder sets it to 1e-9 of the lightest particle's mass.
    """

    dim: int
    res: int
    dx: float
    dt: float
    gravity: tuple[float, ...]
    scalar: object
    device: str
    num_scenes: int
    num_groups: int
    actuation_strength: float
    bound: int
    ground_height: float
    friction: float
    mass: wp.array
    vol: wp.array
    E: wp.array
    nu: wp.array
    material: wp.array
    group: wp.array
    fiber: wp.array
    fixed: wp.array
    scene: wp.array
    min_node_mass: float = 0.0
    meta: dict = field(default_factory=dict)

    @property
    def num_particles(self) -> int:
        return self.mass.shape[0]

    @property
    def inv_dx(self) -> float:
        return 1.0 / self.dx

    @property
    def domain_size(self) -> float:
        """Edge length of the cubic domain (m)."""
        return self.res * self.dx

    @property
    def nodes_per_scene(self) -> int:
        return self.res**self.dim

    @property
    def sticky(self) -> bool:
        return math.isinf(self.friction)

    @property
    def precision(self) -> str:
        return "float64" if self.scalar == wp.float64 else "float32"

    def gravity_vec(self):
        """Gravity as a Warp vector of the model's type."""
        return vec_type(self.dim, self.scalar)(*self.gravity)

    def max_stable_dt(self) -> float:
        """Largest allowed dt (s): ``CFL * dx / c_max`` from the stiffest, lightest particle."""
        return max_stable_dt(
            self.dx, self.E.numpy(), self.nu.numpy(), self.mass.numpy(), self.vol.numpy()
        )

    def requires_grad(self, *names: str) -> None:
        """Enable gradients of per-particle parameters, e.g. ``model.requires_grad("E")``."""
        for name in names:
            arr = getattr(self, name)
            arr.requires_grad = True

    def numpy_scalar(self) -> np.dtype:
        return numpy_dtype(self.scalar)


def wave_speed(E: np.ndarray, nu: np.ndarray, density: np.ndarray) -> np.ndarray:
    """Dilatational (P-) wave speed sqrt((lambda + 2 mu) / rho) in m/s, per particle."""
    E, nu, density = (np.asarray(a, np.float64) for a in (E, nu, density))
    mu = E / (2.0 * (1.0 + nu))
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    return np.sqrt((lam + 2.0 * mu) / density)


def max_stable_dt(
    dx: float, E: np.ndarray, nu: np.ndarray, mass: np.ndarray, vol: np.ndarray
) -> float:
    """CFL-style bound ``CFL * dx / c_max`` (s) for the stiffest material in the scene."""
    c = wave_speed(E, nu, np.asarray(mass, np.float64) / np.asarray(vol, np.float64))
    return float(CFL * dx / np.max(c))
