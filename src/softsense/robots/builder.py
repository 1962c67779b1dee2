"""Robots from primitives: regions (shape + actuator group + fiber + material + clamp) sampled
into particles on a regular lattice.

Example::

    rb = RobotBuilder("block", dim=2, spacing=1 / 256)
    rb.add(Box((0, 0), (0.2, 0.05)))                          # passive body
    rb.add(Box((0, 0), (0.05, 0.05)), group=0, fiber=(0, 1))  # a vertical muscle
    robot = rb.build()
    model, state = robot.finalize(res=128)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..sim import ModelBuilder
from ..sim.model import (
    ACTUATION_STRENGTH_RANGE,
    DENSITY_RANGE,
    E_RANGE,
    MATERIALS,
    MAX_AMPLITUDE,
    NU_RANGE,
    check_range,
)
from .shapes import Shape


def check_amplitude(amplitude: float) -> float:
    """``amplitude`` as a float if finite with ``|amplitude| <= MAX_AMPLITUDE`` (1, in units
    of actuation_strength; see `softsense.sim.model.MAX_AMPLITUDE`), else ``ValueError``."""
    return check_range("amplitude", amplitude, (-MAX_AMPLITUDE, MAX_AMPLITUDE))


def check_frequency(frequency: float) -> float:
    """``frequency`` (Hz) as a float if finite and > 0, else ``ValueError``."""
    try:
        f = float(frequency)
    except (TypeError, ValueError):
        raise ValueError(f"frequency must be a number (Hz), got {frequency!r}") from None
    if not (f > 0 and math.isfinite(f)):
        raise ValueError(f"frequency must be a finite number > 0 Hz, got {frequency!r}")
    return f


@dataclass(frozen=True)
class Material:
    """Elastic material: Young's modulus ``E`` (Pa), Poisson ratio ``nu``, ``density``
    (kg/m^3) and constitutive ``model`` ("fixed_corotated" or "neo_hookean").

    Each value must lie in its admitted range (`softsense.sim.model.E_RANGE` = [1, 1e12] Pa,
    `NU_RANGE` = [-0.999, 0.4999], `DENSITY_RANGE` = [0.1, 1e5] kg/m^3; the reasons are given
    there); a value outside raises ``ValueError`` with the range."""

    E: float = 5.0e4
    nu: float = 0.3
    density: float = 1000.0
    model: str = "fixed_corotated"

    def __post_init__(self) -> None:
        check_range("Material E", self.E, E_RANGE, "Pa")
        if not -1 < self.nu < 0.5:  # the physical range first, then the numerical margin
            raise ValueError(f"Material nu must lie in (-1, 0.5), got {self.nu}")
        check_range("Material nu", self.nu, NU_RANGE)
        check_range("Material density", self.density, DENSITY_RANGE, "kg/m^3")
        if self.model not in MATERIALS:
            raise ValueError(
                f"Material model must be one of {sorted(MATERIALS)}, got {self.model!r}"
            )


@dataclass
class Region:
    """A shape and what its particles are: actuator ``group`` (-1 passive), unit ``fiber``
    direction (material space), ``material`` (None: the robot's default) and ``clamped``."""

    shape: Shape
    group: int = -1
    fiber: np.ndarray | None = None
    material: Material | None = None
    clamped: bool = False


@dataclass
class Robot:
    """A soft robot as particles in its own frame (metres, lowest point at y = 0).

    Attributes (P particles, d = dim):
        name, dim: identity.
        x: (P, d) rest positions (m).
        group: (P,) actuator group per particle, -1 passive; groups are 0..num_groups-1.
        fiber: (P, d) unit fiber directions.
        E, nu, density: (P,) material per particle (Pa, -, kg/m^3); ``material_model``: (P,)
            names of the constitutive models.
        clamped: (P,) bool, particles held fixed (fixed-base arms, gripper palms).
        spacing: lattice spacing (m); each particle has volume ``spacing**d``.
        frequency: default controller frequency (Hz) of the periodic actuation.
        phases: (G,) default actuation phase per group (rad); see `periodic_actuation`.
        amplitude: default actuation amplitude (dimensionless, times actuation_strength).
        actuation_strength: active stress (Pa) of an actuation value of 1.
        meta: free-form extras (parameters the robot was built with).
    """

    name: str
    dim: int
    x: np.ndarray
    group: np.ndarray
    fiber: np.ndarray
    E: np.ndarray
    nu: np.ndarray
    density: np.ndarray
    material_model: np.ndarray
    clamped: np.ndarray
    spacing: float
    frequency: float = 2.0
    phases: np.ndarray | None = None
    amplitude: float = 0.5
    actuation_strength: float = 2.0e4
    meta: dict = field(default_factory=dict)

    @property
    def num_particles(self) -> int:
        return len(self.x)

    @property
    def num_groups(self) -> int:
        return int(self.group.max()) + 1 if len(self.group) and self.group.max() >= 0 else 0

    @property
    def clamped_indices(self) -> np.ndarray:
        return np.nonzero(self.clamped)[0]

    @property
    def extent(self) -> np.ndarray:
        """(d,) size of the bounding box (m)."""
        return np.ptp(self.x, axis=0) + self.spacing

    def group_sizes(self) -> list[int]:
        return [int(np.sum(self.group == g)) for g in range(self.num_groups)]

    def periodic_actuation(
        self, steps: int, dt: float, amplitude: float | None = None, frequency: float | None = None
    ) -> np.ndarray:
        """Default open-loop actuation a_g(t) = A sin(2 pi f t + phase_g), shape (steps, G).

        Raises ``ValueError`` for an ``amplitude`` outside [-MAX_AMPLITUDE, MAX_AMPLITUDE]
        (see `softsense.sim.model.MAX_AMPLITUDE`) or a ``frequency`` that is not > 0 and
        finite."""
        A = check_amplitude(self.amplitude if amplitude is None else amplitude)
        f = check_frequency(self.frequency if frequency is None else frequency)
        phases = np.zeros(self.num_groups) if self.phases is None else np.asarray(self.phases)
        t = np.arange(steps)[:, None] * dt
        return A * np.sin(2 * np.pi * f * t + phases[None, : self.num_groups])

    def to_builder(
        self,
        res: int | None = None,
        domain_size: float = 1.0,
        origin: Sequence[float] | None = None,
        extra: Sequence[Robot] = (),
        **builder_kwargs,
    ) -> ModelBuilder:
        """A `ModelBuilder` holding this robot placed in the domain.

        Args:
            res: grid nodes per axis; default: the resolution whose ``dx`` is twice the particle
                spacing (2 particles per cell per axis, the usual MPM density).
            origin: where the robot frame's origin goes (m); default: centred horizontally,
                standing on the ground.
            extra: further bodies (e.g. a grasped object) already placed in domain
                coordinates; their actuator groups are ignored.
            builder_kwargs: passed to `ModelBuilder` (dt, gravity, friction, bound, ...).
        """
        if res is None:
            res = int(round(domain_size / (2 * self.spacing)))
        builder_kwargs.setdefault("actuation_strength", self.actuation_strength)
        b = ModelBuilder(dim=self.dim, res=res, domain_size=domain_size, **builder_kwargs)
        if origin is None:  # centred over the domain's floor, standing on the ground
            origin = np.full(self.dim, domain_size / 2) - np.ptp(self.x, axis=0) / 2
            origin[1] = b.ground_height
        self.add_to(b, self.x + np.asarray(origin, float))
        for body in extra:
            body.add_to(b, actuated=False)
        return b

    def add_to(self, b: ModelBuilder, x: np.ndarray | None = None, actuated: bool = True) -> None:
        """Add this robot's particles to ``b`` at positions ``x`` (default: its own ``x``,
        i.e. already in domain coordinates); ``actuated=False`` makes them passive."""
        x = self.x if x is None else x
        vol = self.spacing**self.dim
        for model in np.unique(self.material_model):
            sel = self.material_model == model
            b.add_particles(
                x[sel],
                vol=vol,
                density=self.density[sel],
                E=self.E[sel],
                nu=self.nu[sel],
                material=str(model),
                group=self.group[sel] if actuated else -1,
                fiber=self.fiber[sel],
                fixed=self.clamped[sel].astype(np.int32),
            )

    def finalize(
        self,
        res: int | None = None,
        precision: str = "float32",
        device=None,
        num_scenes: int = 1,
        **builder_kwargs,
    ):
        """Shortcut: ``to_builder(res, **builder_kwargs).finalize(precision, device, num_scenes)``.

        The particle order of the model is the robot's own only when the robot has a single
        material model (the common case); see `to_builder`.
        """
        return self.to_builder(res, **builder_kwargs).finalize(
            precision=precision, device=device, num_scenes=num_scenes
        )

    def translated(self, offset: Sequence[float]) -> Robot:
        """A copy moved by ``offset`` (m)."""
        return replace(self, x=self.x + np.asarray(offset, float))


class RobotBuilder:
    """Collects regions and samples them into a `Robot`.

    Particles lie on a regular lattice of ``spacing`` (m) over the union of the regions; a
    lattice point belongs to the robot when some region contains it and takes the attributes of
    the last region (in `add` order) that contains it, so later regions paint over earlier ones
    (e.g. a muscle drawn over a passive body).
    """

    def __init__(
        self,
        name: str,
        dim: int,
        spacing: float,
        material: Material | None = None,
        frequency: float = 2.0,
        amplitude: float = 0.5,
        actuation_strength: float = 2.0e4,
    ) -> None:
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        if not (spacing > 0 and math.isfinite(spacing)):
            raise ValueError(f"spacing must be a finite length > 0 m, got {spacing}")
        self.name, self.dim, self.spacing = name, dim, float(spacing)
        self.material = material or Material()
        self.frequency = check_frequency(frequency)
        self.amplitude = check_amplitude(amplitude)
        self.actuation_strength = check_range(
            "actuation_strength", actuation_strength, ACTUATION_STRENGTH_RANGE, "Pa"
        )
        self.regions: list[Region] = []
        self.phases: list[float] = []

    def add(
        self,
        shape: Shape,
        *,
        group: int = -1,
        fiber: Sequence[float] | None = None,
        material: Material | None = None,
        clamped: bool = False,
    ) -> RobotBuilder:
        """Add a region; returns the builder for chaining."""
        if shape.dim != self.dim:
            raise ValueError(
                f"a {shape.dim}D shape cannot be added to the {self.dim}D robot {self.name!r}"
            )
        if group < -1:
            raise ValueError(f"group must be -1 (passive) or >= 0, got {group}")
        fib = None
        if fiber is not None:
            fib = np.asarray(fiber, float)
            if fib.shape != (self.dim,) or np.linalg.norm(fib) < 1e-12:
                raise ValueError(f"fiber must be a non-zero {self.dim}-vector, got {fiber}")
            fib = fib / np.linalg.norm(fib)
        self.regions.append(Region(shape, group, fib, material, clamped))
        return self

    def build(self, phases: Sequence[float] | None = None, meta: dict | None = None) -> Robot:
        """Sample the regions; the robot frame is shifted so its lowest particle is at
        y = spacing / 2 above 0 and its leftmost at x = spacing / 2.

        Raises:
            ValueError: no regions, no particle inside them, or actuator groups with gaps.
        """
        if not self.regions:
            raise ValueError(f"robot {self.name!r} has no regions: call add() first")
        h = self.spacing
        los, his = zip(*(r.shape.bounds() for r in self.regions))
        lo, hi = np.min(los, axis=0), np.max(his, axis=0)
        axes = [np.arange(a + h / 2, b, h) for a, b in zip(lo, hi)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, self.dim)
        owner = np.full(len(pts), -1)
        for k, region in enumerate(self.regions):
            owner[region.shape.contains(pts)] = k
        keep = owner >= 0
        if not keep.any():
            raise ValueError(
                f"robot {self.name!r}: no lattice point lies inside its regions "
                f"(spacing {h} m is larger than the shapes?)"
            )
        pts, owner = pts[keep], owner[keep]
        n = len(pts)
        group = np.full(n, -1, np.int32)
        fiber = np.tile(np.eye(self.dim)[1], (n, 1))
        E, nu, dens = np.empty(n), np.empty(n), np.empty(n)
        model = np.empty(n, dtype=object)
        clamped = np.zeros(n, bool)
        for k, region in enumerate(self.regions):
            sel = owner == k
            if not sel.any():
                continue
            mat = region.material or self.material
            group[sel] = region.group
            if region.fiber is not None:
                fiber[sel] = region.fiber
            E[sel], nu[sel], dens[sel], model[sel] = mat.E, mat.nu, mat.density, mat.model
            clamped[sel] = region.clamped
        used = sorted(set(group[group >= 0].tolist()))
        if used and used != list(range(len(used))):
            raise ValueError(
                f"robot {self.name!r}: actuator groups must be 0..G-1 with no gaps "
                f"(and each must keep some particles), got {used}"
            )
        pts = pts - pts.min(axis=0) + h / 2
        ph = np.asarray(phases if phases is not None else np.zeros(len(used)), float)
        if len(ph) != len(used):
            raise ValueError(f"robot {self.name!r}: {len(ph)} phases for {len(used)} groups")
        return Robot(
            name=self.name,
            dim=self.dim,
            x=pts,
            group=group,
            fiber=fiber,
            E=E,
            nu=nu,
            density=dens,
            material_model=model.astype(str),
            clamped=clamped,
            spacing=h,
            frequency=self.frequency,
            phases=ph,
            amplitude=self.amplitude,
            actuation_strength=self.actuation_strength,
            meta=dict(meta or {}),
        )
