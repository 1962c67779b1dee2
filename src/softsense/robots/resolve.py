"""One way to name a robot everywhere: `resolve_robot` turns a library name, a spec file, a
mesh file or a `Robot` into a `Robot`, and `robot_fingerprint` identifies what was built.

    resolve_robot("arm2d")                                  # the library robot
    resolve_robot("examples/robots/starfish.toml")          # a TOML/YAML spec
    resolve_robot("finger.stl", spacing=0.005, scale=1e-3,  # a mesh in millimetres, filled
                  youngs=1e5, groups=3, clamp="bottom")     # with particles 5 mm apart

Data generation, the experiment grid and the ``show`` / ``simulate`` / ``data generate``
commands take any of these (``--robot PATH`` with ``--spacing`` etc. for a mesh).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from .builder import Material, Robot
from .library import ROBOTS, make_robot

__all__ = [
    "CLAMPS",
    "MESH_SUFFIXES",
    "SPEC_SUFFIXES",
    "is_library_robot",
    "resolve_robot",
    "robot_fingerprint",
]

#: Spec file suffixes (`softsense.robots.spec.load_robot_spec`).
SPEC_SUFFIXES = (".toml", ".yaml", ".yml")
#: Mesh file suffixes (`softsense.robots.meshes.mesh_robot`, read by trimesh).
MESH_SUFFIXES = (".stl", ".obj", ".ply")
#: What ``clamp`` may be for a mesh robot.
CLAMPS = ("bottom", "none")
#: Refuse a mesh whose bounding box holds more lattice points than this at ``spacing`` (a
#: spacing in mm for a mesh in m, say): the same limit as spec files
#: (`softsense.robots.spec.MAX_LATTICE_POINTS`).
MAX_MESH_LATTICE_POINTS = 20_000_000


def _accepted() -> str:
    return (
        f"a library robot ({', '.join(ROBOTS)}), a spec file ({', '.join(SPEC_SUFFIXES)}) "
        f"or a mesh file ({', '.join(MESH_SUFFIXES)}, with spacing)"
    )


def resolve_robot(
    ref: str | Path | Robot,
    *,
    spacing: float | None = None,
    scale: float | Sequence[float] | None = None,
    youngs: float | None = None,
    poisson: float | None = None,
    density: float | None = None,
    groups: int | None = None,
    clamp: str | None = None,
) -> Robot:
    """The robot ``ref`` names.

    Args:
        ref: a `Robot` (returned as it is); a library name (`softsense.robots.ROBOTS`, built
            with its defaults); a ``.toml`` / ``.yaml`` / ``.yml`` spec file
            (`softsense.robots.spec.load_robot_spec`); or an ``.stl`` / ``.obj`` / ``.ply``
            triangle mesh, filled with particles (`softsense.robots.mesh_robot`, a 3D robot
            named after the file's stem) with the options below.
        spacing: (mesh, required) particle lattice spacing (m), in the scaled frame.
        scale: (mesh) factor on the vertices (a number or a 3-vector; 1e-3 for a mesh in mm;
            default 1).
        youngs, poisson, density: (mesh) the body's material: Young's modulus (Pa), Poisson
            ratio and density (kg/m^3); unset ones keep `Material`'s defaults (5e4 Pa, 0.3,
            1000 kg/m^3).
        groups: (mesh) k >= 1 actuator groups: the particles are sorted along the body's
            longest horizontal axis (x or z; y is up) and cut into k slabs of equal particle
            count (so none is empty, whatever the shape), slab j being group j, its fibers
            along that axis and its default phase 2 pi j / k (a travelling wave for
            ``softsense simulate``; motion data optimises its own controllers). Clamped
            particles stay passive. Default: no actuators (a passive body).
        clamp: (mesh) ``"bottom"``: clamp the particles within one spacing of the lowest
            point (the lowest two lattice layers), making a fixed-base robot (reach
            objectives); ``"none"`` (default): free.

    Raises:
        ValueError: (one line) an unknown name or suffix (listing the library names and the
            accepted suffixes), a missing file, a mesh without ``spacing``, mesh options for
            something that is not a mesh, a bad option value; `softsense.robots.RobotSpecError`
            (a ValueError) for an invalid spec or mesh.
    """
    options = dict(
        spacing=spacing,
        scale=scale,
        youngs=youngs,
        poisson=poisson,
        density=density,
        groups=groups,
        clamp=clamp,
    )
    given = [k for k, v in options.items() if v is not None]
    if isinstance(ref, Robot):
        if given:
            raise ValueError(f"mesh options ({', '.join(given)}) do not apply to a Robot object")
        return ref
    if not isinstance(ref, (str, Path)):
        raise ValueError(f"a robot is {_accepted()} or a Robot, got {type(ref).__name__}")
    if isinstance(ref, str) and ref in ROBOTS:
        if given:
            raise ValueError(
                f"mesh options ({', '.join(given)}) apply to mesh files only, not to the "
                f"library robot {ref!r}"
            )
        return make_robot(ref)
    path = Path(ref).expanduser()
    suffix = path.suffix.lower()
    if suffix not in SPEC_SUFFIXES + MESH_SUFFIXES:
        raise ValueError(f"unknown robot {str(ref)!r}; give {_accepted()}")
    kind = "spec" if suffix in SPEC_SUFFIXES else "mesh"
    if not path.is_file():
        what = "does not exist" if not path.exists() else "is not a file"
        raise ValueError(f"robot {kind} file {path} {what}")
    if kind == "spec":
        if given:
            raise ValueError(
                f"mesh options ({', '.join(given)}) apply to mesh files only; a spec file "
                "sets its own spacing, materials, groups and clamps"
            )
        from .spec import load_robot_spec  # pydantic only when a spec is read

        return load_robot_spec(path)
    return _mesh(path, **options)


def _mesh(
    path: Path,
    spacing: float | None,
    scale: float | Sequence[float] | None,
    youngs: float | None,
    poisson: float | None,
    density: float | None,
    groups: int | None,
    clamp: str | None,
) -> Robot:
    """`resolve_robot` of a mesh file (see there)."""
    from .meshes import load_mesh, mesh_robot

    if spacing is None:
        raise ValueError(
            f"mesh robot {path} needs spacing (--spacing), the particle spacing in metres of "
            "the scaled mesh (e.g. 0.005)"
        )
    try:
        h = float(spacing)
    except (TypeError, ValueError):
        raise ValueError(f"spacing (--spacing) must be a length in m, got {spacing!r}") from None
    if not (h > 0 and math.isfinite(h)):
        raise ValueError(f"spacing (--spacing) must be a finite length > 0 m, got {spacing!r}")
    if clamp is not None and clamp not in CLAMPS:
        raise ValueError(f"clamp (--clamp) must be one of {', '.join(CLAMPS)}, got {clamp!r}")
    k = 0 if groups is None else groups
    if groups is not None and (
        isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1
    ):
        raise ValueError(f"groups (--groups) must be an integer >= 1, got {groups!r}")
    material = Material(
        **{
            name: float(value)
            for name, value in (("E", youngs), ("nu", poisson), ("density", density))
            if value is not None
        }
    )
    scale = 1.0 if scale is None else scale
    mesh = load_mesh(path, scale=scale)
    lo, hi = mesh.bounds()
    points = float(np.prod(np.ceil((hi - lo) / h)))
    if points > MAX_MESH_LATTICE_POINTS:
        raise ValueError(
            f"spacing (--spacing) {h} m would sample {points:.3g} lattice points over the "
            f"{np.round(hi - lo, 6)} m mesh {path} (limit {MAX_MESH_LATTICE_POINTS:.3g}): is the "
            "mesh in mm (--scale 0.001)?"
        )
    robot = mesh_robot(path, h, scale=scale, material=material)
    return _actuate(robot, int(k), clamp == "bottom")


def _actuate(robot: Robot, k: int, clamp_bottom: bool) -> Robot:
    """``robot`` with its lowest layers clamped and k actuator slabs (see `resolve_robot`)."""
    x = robot.x
    clamped = robot.clamped.copy()
    if clamp_bottom:
        clamped |= x[:, 1] - x[:, 1].min() <= robot.spacing * (1 + 1e-6)
    group = np.where(clamped, -1, robot.group).astype(np.int32)
    fiber = robot.fiber.copy()
    phases = robot.phases
    if k:
        free = np.flatnonzero(~clamped)
        if len(free) < k:
            raise ValueError(
                f"{robot.name}: {k} actuator groups for {len(free)} unclamped particles; "
                "choose fewer groups (--groups) or a smaller spacing (--spacing)"
            )
        horizontal = [a for a in range(robot.dim) if a != 1]
        axis = max(horizontal, key=lambda a: np.ptp(x[:, a]))
        order = free[np.argsort(x[free, axis], kind="stable")]
        for j, chunk in enumerate(np.array_split(order, k)):
            group[chunk] = j
        fiber[group >= 0] = np.eye(robot.dim)[axis]
        phases = 2 * np.pi * np.arange(k) / k
    meta = dict(robot.meta, groups=k, clamp="bottom" if clamp_bottom else "none")
    return replace(robot, group=group, fiber=fiber, clamped=clamped, phases=phases, meta=meta)


def robot_fingerprint(robot: Robot) -> str:
    """A hash (``sha256:`` and 16 hex digits) of what the simulation of ``robot`` depends on:
    its dimension and spacing, particle rest positions (rounded to 1e-9 m), actuator groups,
    fibers, clamps, materials (E, nu, density, model), actuation strength (Pa) and controller
    frequency (Hz; the motion controllers' frequency is drawn around it). Two robots with the
    same fingerprint give the same motion data; the name, the default phases and amplitude
    (used only by `Robot.periodic_actuation`) and ``meta`` do not count."""
    h = hashlib.sha256()
    h.update(f"dim={robot.dim};spacing={float(robot.spacing)!r};".encode())
    h.update(f"actuation_strength={float(robot.actuation_strength)!r};".encode())
    h.update(f"frequency={float(robot.frequency)!r};".encode())
    arrays = (
        np.round(np.asarray(robot.x, np.float64), 9),
        np.asarray(robot.group, np.int64),
        np.round(np.asarray(robot.fiber, np.float64), 9),
        np.asarray(robot.clamped, bool),
        np.asarray(robot.E, np.float64),
        np.asarray(robot.nu, np.float64),
        np.asarray(robot.density, np.float64),
    )
    for a in arrays:
        a = np.ascontiguousarray(a + 0.0 if a.dtype.kind == "f" else a)  # -0.0 -> 0.0
        h.update(f"{a.dtype.str}{a.shape};".encode())
        h.update(a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes())
    h.update(";".join(map(str, robot.material_model)).encode())
    return "sha256:" + h.hexdigest()[:16]


def is_library_robot(robot: Robot) -> bool:
    """Whether ``robot`` is a library robot as `make_robot` builds it with its defaults (its
    name is in `ROBOTS` and its `robot_fingerprint` is that robot's)."""
    return robot.name in ROBOTS and robot_fingerprint(robot) == robot_fingerprint(
        make_robot(robot.name)
    )
