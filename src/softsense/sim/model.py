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

# ---------------------------------------------------------------------------------------------
# Admitted ranges. Each is a physical limit and lies well inside float32, so the same ranges
# hold for both precisions; `working_range` adds the precision's own limit for derived values.
# ---------------------------------------------------------------------------------------------

#: Young's modulus (Pa), inclusive. Above: 1e12 Pa is diamond's modulus, the stiffest solid
#: known. With nu in `NU_RANGE` the kernel's Lame parameters stay below 1667 E = 1.7e15 Pa,
#: and even a 100-fold stretch along every axis (J = 1e6 in 3D) keeps lambda (J - 1) J below
#: 1e28 Pa, under float32's 3.4e38. The product that matters in the step,
#: E dt^2 / (density dx^2), is <= CFL^2 E / (lambda + 2 mu) <= 0.16 for every E (dt follows
#: the wave speed), so no E in range makes it overflow or vanish. (Near the top, dt is ~1e-7
#: s and float32 positions cannot resolve motions slower than ~1 m/s in one step: such stiff
#: scenes stay finite but need float64 to move.) Below: 1 Pa is softer than the softest
#: hydrogels (~10 Pa); such a body cannot carry its own weight, and its stable time step is
#: so long that gravity alone moves it cells per step (checked on the scene, see
#: `MAX_GRAVITY_NUMBER`). E = 1e-300 would become 0 and E = 1e300 inf in float32.
E_RANGE = (1.0, 1.0e12)
#: Poisson ratio, inclusive; the physical range is the open interval (-1, 0.5). The margins
#: keep 1 - 2 nu >= 2e-4 and 1 + nu >= 1e-3, so |lambda| = |E nu / ((1 + nu)(1 - 2 nu))|
#: <= 1667 E and mu = E / (2 (1 + nu)) <= 500 E are finite and accurate in float32 (which
#: cannot tell 0.49999999 from 0.5, where lambda is infinite).
NU_RANGE = (-0.999, 0.4999)
#: Mass density (kg/m^3), inclusive: from below the lightest aerogels (~1 kg/m^3) to above
#: osmium (22.6e3 kg/m^3), the densest element.
DENSITY_RANGE = (0.1, 1.0e5)
#: Active stress (Pa) of an actuation value of 1, inclusive; 0 makes the actuators inert. An
#: active stress above the stiffest solid's modulus means nothing physically.
ACTUATION_STRENGTH_RANGE = (0.0, 1.0e12)
#: Largest |amplitude| of the default periodic actuation, in units of actuation_strength.
#: The simulator adds ``actuation * actuation_strength`` (Pa) to the stress along the fiber,
#: so an actuation value is the fraction of the muscle's full strength it exerts, as the
#: closed-loop controllers' values in (-1, 1) (tanh) are; the library robots use 0.5-0.6. A
#: stronger muscle is a larger actuation_strength, not an amplitude above 1. (Measured: on a
#: slab of E = 5e4 Pa with actuation_strength 2e4 Pa, amplitude 10 throws particles out of the
#: domain within 8 steps; 1 simulates. An active stress far above the body's E still deforms
#: it faster than a step resolves, and the solver then stops with a `SimulationError`.)
MAX_AMPLITUDE = 1.0
#: Largest ``|gravity| dt^2 / dx``: the cells by which gravity alone adds to a particle's
#: displacement in each step. Measured on columns and blocks of soft material standing on the
#: ground (res 32-128, passive): every scene up to 0.09 simulated 3 s; at 0.11 a 0.4 m column
#: at res 128 left the domain after 27 steps. Only very soft or heavy materials on coarse
#: grids come near it (E = 5e4 Pa, 1000 kg/m^3 at res 128 gives 5e-5).
MAX_GRAVITY_NUMBER = 0.1
#: Which grid nodes clamped particles hold still, with the lock fraction of each rule (a node
#: is held when its clamp weight is > 0 and >= fraction times its mass, see
#: ``kernels_common.grid_update_kernel``). "touch" (the default): every node of a clamped
#: particle's B-spline stencil, so the held region reaches a cell past the clamped particles'
#: face (a face on a grid line) and a clamped beam behaves 0.7-1.0 cells shorter (see
#: docs/physics.md). "inside": the nodes where clamped particles carry at least a quarter of
#: the mass (with clamped material moving with the free nodes it touches): the nodes of the
#: clamp region up to its face. A node on the face gets half its mass from the clamp, one half a
#: cell beyond it 0.16, so 0.25 holds the first and frees the second with margin; 0.5 would sit
#: on the face node's value, which then flickers as the beam bends (measured: a beam 0.9 cells
#: longer).
CLAMP_NODES = {"touch": 0.0, "inside": 0.25}


def check_range(name: str, value: float, bounds: tuple[float, float], unit: str = "") -> float:
    """``value`` as a float if it is finite and within ``bounds`` (inclusive); else raise
    ``ValueError`` with the allowed range, e.g. ``E = 1e+300 Pa is out of range: allowed
    1 <= E <= 1e+12 Pa``."""
    lo, hi = bounds
    u = f" {unit}" if unit else ""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(x) and lo <= x <= hi):
        raise ValueError(
            f"{name} = {value!r}{u} is out of range: allowed {lo:g} <= {name} <= {hi:g}{u}"
        )
    return x


def check_clamp_nodes(value: str) -> str:
    """``value`` if it is a clamp rule of `CLAMP_NODES`, else a one-line ``ValueError``."""
    if not isinstance(value, str) or value not in CLAMP_NODES:
        raise ValueError(f"clamp_nodes must be one of {sorted(CLAMP_NODES)}, got {value!r}")
    return value


def working_range(precision: str) -> tuple[float, float]:
    """``(lo, hi)``: magnitudes a derived scalar of the step (dx, dt, particle volume and mass,
    the stress-to-momentum factor ``dt vol 4 / dx^2``, ...) may take in ``precision``: the
    smallest normal number times 1e8 and the largest divided by 1e8, so that the products of
    such a value with stresses, velocities and weights in the kernels neither overflow nor
    sink below the normal range (where float32 loses all its digits)."""
    info = np.finfo(np.float64 if precision == "float64" else np.float32)
    return float(info.tiny) * 1e8, float(info.max) * 1e-8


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

    ``clamp_nodes``: which grid nodes the clamped particles hold still, ``"touch"`` (default:
    every node of their stencils) or ``"inside"`` (only the nodes of the clamp region up to its
    face); see `CLAMP_NODES`.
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
    clamp_nodes: str = "touch"

    def __post_init__(self) -> None:
        check_clamp_nodes(self.clamp_nodes)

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

    @property
    def lock_fraction(self) -> float:
        """The fraction of a node's mass the clamped particles must carry to hold it."""
        return CLAMP_NODES[self.clamp_nodes]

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
