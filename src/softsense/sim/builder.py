"""Assemble a `Model` and its initial `State` from particles, validating every value.

Example::

    b = ModelBuilder(dim=2, res=64)
    b.add_box((0.3, 0.1), (0.5, 0.3), E=5e4, group=0, fiber=(0, 1))
    model, state = b.finalize()
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import warp as wp

from .model import (
    ACTUATION_STRENGTH_RANGE,
    CFL,
    DENSITY_RANGE,
    E_RANGE,
    MATERIALS,
    MAX_GRAVITY_NUMBER,
    NU_RANGE,
    Model,
    check_clamp_nodes,
    check_range,
    max_stable_dt,
    wave_speed,
    working_range,
)
from .state import State, make_state
from .types import numpy_dtype, scalar_type, vec_type

DEFAULT_DENSITY = 1000.0  # kg/m^3, soft silicone rubber
DEFAULT_E = 5.0e4  # Pa
DEFAULT_NU = 0.3


def _per_particle(value, n: int, dtype, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=dtype)
    if arr.ndim == 0:
        return np.full(n, arr, dtype=dtype)
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have shape ({n},), got shape {arr.shape}")
    return arr


class ModelBuilder:
    """Collects particles and scene settings, then builds a validated `Model`.

    Args:
        dim: 2 or 3.
        res: grid nodes per axis (>= 8).
        domain_size: edge length of the cubic domain (m); ``dx = domain_size / res``.
        dt: time step (s); ``None`` picks half of the CFL bound of the stiffest material.
        gravity: acceleration (m/s^2), length ``dim``; default ``-9.8`` along axis 1.
        bound: wall thickness in grid nodes (>= 3 keeps every stencil inside the grid).
        ground_height: height of the ground plane (m); default ``bound * dx``.
        friction: Coulomb coefficient of the ground, ``>= 0``; ``math.inf`` is sticky.
        actuation_strength: active stress (Pa) produced by an actuation value of 1, in
            `ACTUATION_STRENGTH_RANGE` ([0, 1e12] Pa).
        clamp_nodes: which grid nodes clamped particles hold still: ``"touch"`` (default,
            every node of their stencils) or ``"inside"`` (only the nodes of the clamp region
            up to its face); see ``softsense.sim.model.CLAMP_NODES``.

    Every value is checked when given, and the particles and the derived step quantities in
    `finalize`: materials within `E_RANGE`, `NU_RANGE` and `DENSITY_RANGE`, the time step
    against the elastic (CFL) bound and against gravity (`MAX_GRAVITY_NUMBER`), and every
    derived scalar of the kernels within the precision's `working_range` (see
    ``softsense/sim/model.py`` for why each bound is what it is). A value out of range raises
    ``ValueError`` with the allowed range.
    """

    def __init__(
        self,
        dim: int,
        res: int = 128,
        domain_size: float = 1.0,
        dt: float | None = None,
        gravity: Sequence[float] | None = None,
        bound: int = 3,
        ground_height: float | None = None,
        friction: float = 0.5,
        actuation_strength: float = 2.0e4,
        clamp_nodes: str = "touch",
    ) -> None:
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        if int(res) < 8:
            raise ValueError(f"res (grid nodes per axis) must be >= 8, got {res}")
        if not (domain_size > 0 and math.isfinite(domain_size)):
            raise ValueError(f"domain_size must be a finite length > 0 m, got {domain_size}")
        if dt is not None and not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a finite positive time step in seconds, got {dt}")
        if int(bound) < 3:
            raise ValueError(f"bound must be >= 3 grid nodes, got {bound}")
        self.dim = dim
        self.res = int(res)
        self.dx = float(domain_size) / self.res
        self.dt = dt
        self.gravity = tuple(gravity) if gravity is not None else (0.0, -9.8) + (0.0,) * (dim - 2)
        if len(self.gravity) != dim:
            raise ValueError(f"gravity must have {dim} components, got {len(self.gravity)}")
        if not all(math.isfinite(g) for g in self.gravity):
            raise ValueError(f"gravity must be finite (m/s^2), got {self.gravity}")
        self.bound = int(bound)
        self.ground_height = self.bound * self.dx if ground_height is None else ground_height
        if not math.isfinite(self.ground_height):
            raise ValueError(f"ground_height must be finite (m), got {self.ground_height}")
        if not friction >= 0:
            raise ValueError(f"friction must be >= 0 (math.inf for sticky), got {friction}")
        self.friction = float(friction)
        self.actuation_strength = check_range(
            "actuation_strength", actuation_strength, ACTUATION_STRENGTH_RANGE, "Pa"
        )
        self.clamp_nodes = check_clamp_nodes(clamp_nodes)
        self._chunks: list[dict[str, np.ndarray]] = []

    @property
    def num_particles(self) -> int:
        return sum(len(c["x"]) for c in self._chunks)

    def add_particles(
        self,
        x: np.ndarray,
        *,
        v: Sequence[float] | np.ndarray | None = None,
        density: float | np.ndarray = DEFAULT_DENSITY,
        vol: float | np.ndarray | None = None,
        E: float | np.ndarray = DEFAULT_E,
        nu: float | np.ndarray = DEFAULT_NU,
        material: str = "fixed_corotated",
        group: int | np.ndarray = -1,
        fiber: Sequence[float] | np.ndarray | None = None,
        fixed: bool | np.ndarray = False,
    ) -> slice:
        """Add particles at positions ``x`` (P, dim) in metres; returns their index range.

        ``vol`` defaults to ``(dx/2)^dim`` (2 particles per cell per axis), mass is
        ``density * vol``. ``fiber`` (unit vector or (P, dim)) defaults to axis 1.
        """
        d = self.dim
        x = np.asarray(x, dtype=np.float64).reshape(-1, d)
        n = len(x)
        if material not in MATERIALS:
            raise ValueError(f"material must be one of {sorted(MATERIALS)}, got {material!r}")
        vol_arr = _per_particle((self.dx / 2) ** d if vol is None else vol, n, np.float64, "vol")
        dens = _per_particle(density, n, np.float64, "density")
        fib = np.eye(d)[1] if fiber is None else np.asarray(fiber, np.float64)
        fib = np.broadcast_to(fib, (n, d)).astype(np.float64)
        norms = np.linalg.norm(fib, axis=1)
        if np.any(norms < 1e-12):
            raise ValueError("fiber directions must be non-zero vectors")
        vel = np.zeros((n, d)) if v is None else np.broadcast_to(np.asarray(v, float), (n, d))
        start = self.num_particles
        self._chunks.append(
            {
                "x": x,
                "v": np.array(vel, dtype=np.float64),
                "mass": dens * vol_arr,
                "vol": vol_arr,
                "E": _per_particle(E, n, np.float64, "E"),
                "nu": _per_particle(nu, n, np.float64, "nu"),
                "material": np.full(n, MATERIALS[material], np.int32),
                "group": _per_particle(group, n, np.int32, "group"),
                "fiber": fib / norms[:, None],
                "fixed": _per_particle(fixed, n, np.int32, "fixed"),
            }
        )
        return slice(start, start + n)

    def add_box(
        self, lo: Sequence[float], hi: Sequence[float], spacing: float | None = None, **kwargs
    ) -> slice:
        """Fill the axis-aligned box ``[lo, hi]`` (m) with particles on a regular lattice of
        ``spacing`` (default ``dx / 2``); keyword arguments as in `add_particles`."""
        h = self.dx / 2 if spacing is None else spacing
        axes = [np.arange(a + h / 2, b, h) for a, b in zip(lo, hi)]
        if any(len(ax) == 0 for ax in axes):
            raise ValueError(f"box {tuple(lo)}..{tuple(hi)} is thinner than the spacing {h}")
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, self.dim)
        kwargs.setdefault("vol", h**self.dim)
        return self.add_particles(pts, **kwargs)

    def _gather(self) -> dict[str, np.ndarray]:
        if not self._chunks:
            raise ValueError("the scene has no particles: call add_particles or add_box first")
        return {k: np.concatenate([c[k] for c in self._chunks]) for k in self._chunks[0]}

    def finalize(
        self,
        precision: str = "float32",
        device: str | None = None,
        num_scenes: int = 1,
        requires_grad: bool = False,
    ) -> tuple[Model, State]:
        """Validate and build the `Model` and the initial `State`.

        Args:
            precision: ``"float32"`` (default) or ``"float64"`` (used by gradient tests).
            device: Warp device (``"cpu"``, ``"cuda"``, ...); default: CUDA when present.
            num_scenes: replicate the scene this many times for a batched launch; particle
                ``k`` of copy ``s`` has global index ``s * P + k``.
            requires_grad: allocate gradients for the initial state.

        Raises:
            ValueError: naming the first non-physical value and its allowed range.
        """
        scalar = scalar_type(precision)
        device = device or str(wp.get_preferred_device())
        p = self._gather()
        validate_particles(p, self.dim)
        num_groups = int(p["group"].max()) + 1 if len(p["group"]) else 0
        if num_scenes < 1:
            raise ValueError(f"num_scenes must be >= 1, got {num_scenes}")
        dt_max = max_stable_dt(self.dx, p["E"], p["nu"], p["mass"], p["vol"])
        dt = 0.5 * dt_max if self.dt is None else float(self.dt)
        check_dt(dt, dt_max, self.dx, p)
        check_gravity_step(dt, self.dx, self.gravity, given=self.dt is not None)
        check_working_range(precision, self.dx, dt, p, self.gravity, self.actuation_strength)
        self._check_inside(p["x"])

        def rep(a: np.ndarray) -> np.ndarray:
            return np.concatenate([a] * num_scenes) if num_scenes > 1 else a

        npdt = numpy_dtype(scalar)
        n = len(p["x"])
        scene = np.repeat(np.arange(num_scenes, dtype=np.int32), n)

        def arr(a, dtype):
            return wp.array(
                rep(a).astype(npdt) if dtype is None else rep(a),
                dtype=dtype or scalar,
                device=device,
            )

        vt = vec_type(self.dim, scalar)
        model = Model(
            dim=self.dim,
            res=self.res,
            dx=self.dx,
            dt=dt,
            gravity=self.gravity,
            scalar=scalar,
            device=device,
            num_scenes=num_scenes,
            num_groups=num_groups,
            actuation_strength=self.actuation_strength,
            bound=self.bound,
            ground_height=float(self.ground_height),
            friction=self.friction,
            mass=arr(p["mass"], None),
            vol=arr(p["vol"], None),
            E=arr(p["E"], None),
            nu=arr(p["nu"], None),
            material=arr(p["material"], wp.int32),
            group=arr(p["group"], wp.int32),
            fiber=wp.array(rep(p["fiber"]).astype(npdt), dtype=vt, device=device),
            fixed=arr(p["fixed"], wp.int32),
            scene=wp.array(scene, dtype=wp.int32, device=device),
            min_node_mass=float(1e-9 * p["mass"].min()),
            meta={"particles_per_scene": n},
            clamp_nodes=self.clamp_nodes,
        )
        state = make_state(
            self.dim,
            scalar,
            rep(p["x"]),
            rep(p["v"]),
            device=device,
            requires_grad=requires_grad,
        )
        return model, state

    def _check_inside(self, x: np.ndarray) -> None:
        lo = self.dx * 1.0
        hi = self.dx * (self.res - 2.0)
        bad = np.nonzero(np.any((x < lo) | (x >= hi), axis=1))[0]
        if len(bad):
            raise ValueError(
                f"particle {bad[0]} at {x[bad[0]].tolist()} lies outside the simulation domain: "
                f"every coordinate must lie in [{lo:.4g}, {hi:.4g}) m (grid res {self.res}, "
                f"dx {self.dx:.4g} m); move the body or enlarge domain_size"
            )


def validate_particles(p: dict[str, np.ndarray], dim: int) -> None:
    """Raise ``ValueError`` naming the first non-physical per-particle value."""

    def first_bad(mask: np.ndarray, name: str, allowed: str) -> None:
        idx = np.nonzero(mask)[0]
        if len(idx):
            raise ValueError(
                f"{name} of particle {idx[0]} is {p[name][idx[0]].item()!r}; allowed range: {allowed}"
            )

    for key in ("x", "v", "mass", "vol", "E", "nu", "fiber"):
        a = p[key].reshape(len(p[key]), -1)
        first = np.nonzero(~np.all(np.isfinite(a), axis=1))[0]
        if len(first):
            raise ValueError(f"{key} of particle {first[0]} is not finite")
    first_bad(~(p["E"] > 0), "E", "E > 0 Pa (Young's modulus)")
    lo, hi = E_RANGE
    first_bad(
        ~((p["E"] >= lo) & (p["E"] <= hi)),
        "E",
        f"{lo:g} <= E <= {hi:g} Pa (Young's modulus; see softsense.sim.model.E_RANGE)",
    )
    first_bad(~((p["nu"] > -1) & (p["nu"] < 0.5)), "nu", "-1 < nu < 0.5 (Poisson ratio)")
    lo, hi = NU_RANGE
    first_bad(
        ~((p["nu"] >= lo) & (p["nu"] <= hi)),
        "nu",
        f"{lo:g} <= nu <= {hi:g} (Poisson ratio; nearer -1 or 0.5 the Lame parameters are "
        "not accurate in float32)",
    )
    first_bad(~(p["mass"] > 0), "mass", "mass > 0 kg (density > 0)")
    first_bad(~(p["vol"] > 0), "vol", "vol > 0")
    density = p["mass"] / p["vol"]
    lo, hi = DENSITY_RANGE
    bad = np.nonzero(~((density >= lo * (1 - 1e-9)) & (density <= hi * (1 + 1e-9))))[0]
    if len(bad):
        raise ValueError(
            f"density of particle {bad[0]} is {density[bad[0]]:g} kg/m^3; allowed range: "
            f"{lo:g} <= density <= {hi:g} kg/m^3"
        )
    first_bad(p["group"] < -1, "group", "-1 (passive) or a group index >= 0")
    first_bad(~np.isin(p["fixed"], (0, 1)), "fixed", "0 or 1")


def check_dt(dt: float, dt_max: float, dx: float, p: dict[str, np.ndarray]) -> None:
    """Raise ``ValueError`` if ``dt`` is not in ``(0, dt_max]``."""
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a finite positive time step in seconds, got {dt}")
    if dt > dt_max * (1 + 1e-9):
        c = wave_speed(p["E"], p["nu"], p["mass"] / p["vol"])
        i = int(np.argmax(c))
        raise ValueError(
            f"dt = {dt:.4g} s is above the stability bound {dt_max:.4g} s "
            f"(CFL {CFL} * dx {dx:.4g} m / wave speed {c[i]:.4g} m/s of particle {i}, "
            f"E = {p['E'][i]:.4g} Pa); allowed range: 0 < dt <= {dt_max:.4g} s"
        )


def check_gravity_step(dt: float, dx: float, gravity: Sequence[float], given: bool = False) -> None:
    """Raise ``ValueError`` if ``|g| dt^2 / dx`` (the cells by which gravity alone adds to a
    particle's displacement in each step) exceeds `MAX_GRAVITY_NUMBER`; ``given``: dt was the
    caller's, not the default (only changes the advice)."""
    g = math.sqrt(sum(float(c) ** 2 for c in gravity))
    if g == 0:
        return
    number = g * dt * dt / dx
    if number > MAX_GRAVITY_NUMBER:
        dt_ok = math.sqrt(MAX_GRAVITY_NUMBER * dx / g)
        why = (
            "the given dt"
            if given
            else "the default dt follows the stiffest material's wave speed, so the material "
            "is too soft or too heavy for this grid"
        )
        raise ValueError(
            f"dt = {dt:.4g} s is too long for gravity {g:.4g} m/s^2 on this grid (dx "
            f"{dx:.4g} m): |g| dt^2 = {number:.3g} cells, above {MAX_GRAVITY_NUMBER}, so a "
            f"falling body outruns the step ({why}); allowed range: 0 < dt <= {dt_ok:.4g} s: "
            "pass a smaller dt, a stiffer or lighter material, or a finer grid"
        )


def check_working_range(
    precision: str,
    dx: float,
    dt: float,
    p: dict[str, np.ndarray],
    gravity: Sequence[float] = (),
    actuation_strength: float = 0.0,
) -> None:
    """Raise ``ValueError`` if a scalar the step kernels compute with lies outside
    `working_range` of ``precision`` (where float32 would overflow, or underflow and lose its
    digits): dx, 1/dx, dt, the particle volumes and masses, the empty-node mass threshold, the
    stress-to-momentum factor ``dt vol 4 / dx^2``, the Lame parameters, the non-zero gravity
    components and the actuation strength."""
    lo, hi = working_range(precision)
    vol, mass = p["vol"], p["mass"]
    E, nu = p["E"], p["nu"]
    mu = E / (2.0 * (1.0 + nu))
    lam = np.abs(E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu)))
    factor = dt * vol * 4.0 / (dx * dx)
    values = [
        ("dx (grid spacing)", "m", np.array([dx])),
        ("1/dx", "1/m", np.array([1.0 / dx])),
        ("dt", "s", np.array([dt])),
        ("particle volume", "m^dim", vol),
        ("particle mass", "kg", mass),
        ("empty-node mass threshold (1e-9 of the lightest particle)", "kg", 1e-9 * mass),
        ("dt vol 4 / dx^2", "s m^(dim-2)", factor),
        ("Lame mu", "Pa", mu),
        ("Lame lambda", "Pa", lam[lam > 0]),
        ("gravity component", "m/s^2", np.abs([g for g in gravity if g != 0], dtype=float)),
        ("actuation_strength", "Pa", np.array([actuation_strength] if actuation_strength else [])),
    ]
    for name, unit, a in values:
        a = np.abs(np.asarray(a, np.float64))
        if a.size == 0:
            continue
        for x in (float(a.min()), float(a.max())):
            if not (lo <= x <= hi):
                raise ValueError(
                    f"{name} = {x:.4g} {unit} is outside the {precision} working range "
                    f"[{lo:.3g}, {hi:.3g}], where the step kernels would overflow or lose "
                    "their digits; check the units (metres, Pa, kg/m^3) or use float64"
                )
