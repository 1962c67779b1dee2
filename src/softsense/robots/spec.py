"""User-defined robots from TOML or YAML spec files, and robots from 3D triangle meshes.

`load_robot_spec(path)` reads a ``.toml``, ``.yaml`` or ``.yml`` file and builds a `Robot`
through `RobotBuilder`; `robot_from_spec(spec)` does the same on an already parsed dict, and
`mesh_robot(path, spacing)` fills an STL/OBJ mesh with particles directly from Python.

Spec format (TOML shown; YAML uses the same keys and nesting)::

    name = "starfish"           # required, non-empty string
    dim = 2                     # required, 2 or 3
    spacing = 0.00390625        # required, particle lattice spacing (m), > 0
    frequency = 2.0             # optional (Hz), > 0, default 2.0
    amplitude = 0.5             # optional, in [-1, 1], default 0.5 (times actuation_strength)
    actuation_strength = 2.0e4  # optional (Pa), in (0, 1e12], default 2e4
    phases = [0]                # optional, one per actuator group, in DEGREES (default 0)
    meta = { author = "me" }    # optional free-form table, copied to Robot.meta

    [material]                  # optional robot-wide material; every key optional
    E = 5.0e4                   # Young's modulus (Pa), in [1, 1e12]
    nu = 0.3                    # Poisson ratio, in (-1, 0.5), precisely [-0.999, 0.4999]
    density = 1000.0            # kg/m^3, in [0.1, 1e5]
    model = "fixed_corotated"   # or "neo_hookean"

    [[regions]]                 # at least one; later regions paint over earlier ones
    shape = { type = "ball", center = [0.15, 0.15], radius = 0.05 }
    material = { E = 1.0e5 }    # optional: overrides single keys of the robot's material

    [[regions]]
    shape = { type = "box", lo = [0.185, 0.13], hi = [0.29, 0.17] }
    rotate = 72                 # optional: degrees (2D) or axis-angle vector in degrees (3D)
    about = [0.15, 0.15]        # optional rotation centre (default: centre of the bounds)
    group = 0                   # optional actuator group, -1 (default) = passive
    fiber = [1, 0]              # optional fiber direction; turned by the region's `rotate`
    clamped = false             # optional: particles held fixed
    paint_only = false          # optional: only re-label particles of earlier regions

Each region has exactly one of ``shape`` (one shape table) or ``union`` (a list of shape
tables, the region is their union). Shape tables have a ``type`` and its parameters:

* ``box``: ``lo``, ``hi`` (dim-vectors, hi > lo on every axis);
* ``ball``: ``center`` (dim-vector), ``radius`` (> 0);
* ``polygon`` (2D only): ``vertices``, a list of >= 3 ``[x, y]`` points in order;
* ``mesh`` (3D only): ``path`` to an STL/OBJ/PLY/... file, relative to the spec file, and
  optional ``scale`` (number or 3-vector, e.g. 0.001 for a mesh in millimetres),
  ``translate`` (3-vector, applied after scaling) and ``require_watertight`` (bool; default
  false: a mesh with holes only warns with `RobotSpecWarning`).

Any shape table may also carry its own ``rotate``/``about``, which turn only that shape (e.g.
one member of a union); the region's ``rotate`` turns the whole region and its fiber.

All coordinates of a spec are in one design frame (metres); the built robot is shifted so that
its lowest particle sits at y = spacing / 2 and its leftmost at x = spacing / 2 (see
`RobotBuilder.build`). Actuator groups must be numbered 0..G-1 without gaps.

Actuating a mesh: add ``box`` (or any) regions with ``paint_only = true`` after the mesh
region; they assign ``group``/``fiber``/``material``/``clamped`` to the particles of the mesh
that fall inside them, without adding particles outside it (the region's shape is intersected
with the union of all earlier regions, see `Intersection`).

The physical ranges are those of `softsense.sim.model` (`E_RANGE`, `NU_RANGE`,
`DENSITY_RANGE`, `ACTUATION_STRENGTH_RANGE`, `MAX_AMPLITUDE`; the reasons are given there), so
a spec that loads also builds a simulation whose numbers fit float32.

Every invalid spec raises `RobotSpecError` (a `ValueError`) whose message starts with the path
of the offending field, e.g. ``regions[2].shape.radius: must be > 0, got -1``. A file larger
than `MAX_SPEC_BYTES` (1 MiB), one that is not UTF-8, nested deeper than `MAX_SPEC_DEPTH`, or
holding more than `MAX_SPEC_VALUES` values (e.g. a YAML alias bomb) is refused, with the file
named, before anything is built (`softsense.robots.spec_files`).

Where the checks live: the tables, their types and ranges and the checks across fields are
pydantic models (`softsense.robots.spec_schema`, imported only when a spec is validated; its
errors are worded by `softsense.robots.spec_messages`); what needs the built shapes (mesh
files, overlaps, the lattice size) is checked here, after the whole spec passed the schema.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .builder import Material, Robot, RobotBuilder
from .errors import RobotSpecError, RobotSpecWarning
from .meshes import load_mesh, mesh_robot, read_mesh
from .shapes import Ball, Box, Intersection, Polygon, Rotated, Shape, Union, rotation_matrix
from .spec_files import MAX_SPEC_BYTES, MAX_SPEC_DEPTH, MAX_SPEC_VALUES, read_robot_spec

__all__ = [
    "MAX_LATTICE_POINTS",
    "MAX_SPEC_BYTES",
    "MAX_SPEC_DEPTH",
    "MAX_SPEC_VALUES",
    "Intersection",
    "RobotSpecError",
    "RobotSpecWarning",
    "load_mesh",
    "load_robot_spec",
    "mesh_robot",
    "read_robot_spec",
    "robot_from_spec",
]

#: Refuse specs whose sampling lattice would exceed this many points (a typo in `spacing`).
MAX_LATTICE_POINTS = 20_000_000


def load_robot_spec(path: str | Path) -> Robot:
    """Build the robot described by a TOML or YAML spec file (see the module docstring for the
    format). Mesh paths in the spec are relative to the spec file's folder.

    Raises:
        RobotSpecError: (a `ValueError`) the spec is invalid; the message names the field.
        FileNotFoundError: ``path`` does not exist.
    """
    path = Path(path)
    return robot_from_spec(read_robot_spec(path), base_dir=path.resolve().parent)


def robot_from_spec(spec: Mapping[str, Any], base_dir: Path | None = None) -> Robot:
    """Build the robot described by a parsed spec (see the module docstring for the format).

    Args:
        spec: the parsed file (e.g. from `read_robot_spec`, or written in Python).
        base_dir: folder that relative mesh paths start from (default: the working directory).

    Raises:
        RobotSpecError: (a `ValueError`) the spec is invalid; the message names the field.
    """
    from .spec_schema import validate_spec  # pydantic is imported when a spec is validated

    base_dir = Path.cwd() if base_dir is None else Path(base_dir)
    s = validate_spec(spec)
    dim, spacing = s.dim, s.spacing
    material = Material(**s.material.given())
    rb = RobotBuilder(
        s.name,
        dim,
        spacing,
        material,
        frequency=s.frequency,
        amplitude=s.amplitude,
        actuation_strength=s.actuation_strength,
    )
    shapes: list[Shape] = []
    for i, r in enumerate(s.regions):
        path = f"regions[{i}]"
        if r.shape is not None:
            shape = _shape(r.shape, f"{path}.shape", dim, base_dir)
        else:
            parts = [_shape(t, f"{path}.union[{j}]", dim, base_dir) for j, t in enumerate(r.union)]
            shape = parts[0] if len(parts) == 1 else Union(parts)
        rotation = _rotation(r, dim)
        shape = _rotate(shape, rotation, path)
        fiber = None if r.fiber is None else np.array(r.fiber)
        if fiber is not None and rotation is not None:
            fiber = rotation_matrix(rotation[0], dim) @ fiber
        region_material = None
        if r.material is not None:
            region_material = dataclasses.replace(material, **r.material.given())
        if r.paint_only:
            earlier = shapes[0] if len(shapes) == 1 else Union(list(shapes))
            shape = Intersection([shape, earlier])
            if shape.is_empty():
                raise RobotSpecError(
                    path,
                    "this paint_only region does not overlap any earlier "
                    "region, so it would paint nothing",
                )
        shapes.append(shape)
        rb.add(shape, group=r.group, fiber=fiber, material=region_material, clamped=r.clamped)

    _check_lattice(shapes, spacing)
    phases = None if s.phases is None else [math.radians(x) for x in s.phases]
    try:
        return rb.build(phases=phases, meta=s.meta)
    except ValueError as e:  # e.g. a group painted over completely, or shapes below `spacing`
        raise RobotSpecError("regions", str(e)) from e


def _rotation(t: Any, dim: int) -> tuple[float | np.ndarray, np.ndarray | None] | None:
    """The (angle in rad or axis-angle vector in rad, centre) of a table's rotate/about."""
    if t.rotate is None:
        return None
    angle = math.radians(t.rotate) if dim == 2 else np.radians(np.array(t.rotate))
    return angle, None if t.about is None else np.array(t.about)


def _rotate(shape: Shape, rotation, path: str) -> Shape:
    if rotation is None:
        return shape
    angle, about = rotation
    try:
        return Rotated(shape, angle, about)
    except ValueError as e:
        raise RobotSpecError(path, str(e)) from e


def _shape(t: Any, path: str, dim: int, base_dir: Path) -> Shape:
    """The `Shape` of a validated shape table at ``path``."""
    try:
        if t.type == "box":
            shape: Shape = Box(np.array(t.lo), np.array(t.hi))
        elif t.type == "ball":
            shape = Ball(np.array(t.center), t.radius)
        elif t.type == "polygon":
            shape = Polygon(np.array(t.vertices))
        else:  # mesh
            file = Path(t.path).expanduser()
            if not file.is_absolute():
                file = base_dir / file
            scale = np.array(t.scale) if isinstance(t.scale, list) else t.scale
            translate = None if t.translate is None else np.array(t.translate)
            shape = read_mesh(file, scale, translate, t.require_watertight, where=path)
    except RobotSpecError:
        raise
    except ValueError as e:  # a shape constructor's own check
        raise RobotSpecError(path, str(e)) from e
    return _rotate(shape, _rotation(t, dim), path)


def _lattice_points(shapes: list[Shape], spacing: float) -> float:
    los, his = zip(*(s.bounds() for s in shapes))
    extent = np.max(his, axis=0) - np.min(los, axis=0)
    return float(np.prod(np.ceil(extent / spacing)))


def _check_lattice(shapes: list[Shape], spacing: float) -> None:
    """Refuse regions whose sampling lattice exceeds `MAX_LATTICE_POINTS` (m vs mm, say)."""
    n = _lattice_points(shapes, spacing)
    if n > MAX_LATTICE_POINTS:
        sizes = [_lattice_points([sh], spacing) for sh in shapes]
        k = int(np.argmax(sizes))
        lo, hi = shapes[k].bounds()
        raise RobotSpecError(
            "spacing",
            f"{spacing} m would sample {n:.3g} lattice points over the regions (limit "
            f"{MAX_LATTICE_POINTS:.3g}; the largest region is regions[{k}], {np.round(hi - lo, 6)}"
            " m across): is everything in metres?",
        )
