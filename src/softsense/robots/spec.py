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
named, before anything is built.
"""

from __future__ import annotations

import difflib
import math
import numbers
import re
import sys
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..sim.model import (
    ACTUATION_STRENGTH_RANGE,
    DENSITY_RANGE,
    E_RANGE,
    MATERIALS,
    MAX_AMPLITUDE,
    NU_RANGE,
)
from .builder import Material, Robot, RobotBuilder
from .shapes import Ball, Box, Polygon, Rotated, Shape, TriangleMesh, Union, rotation_matrix

__all__ = [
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
#: Largest spec file read (bytes). A hand-written spec is a few kB, and a polygon of 10^4
#: vertices about 300 kB; the cap keeps a stray multi-megabyte file from tying up the parser
#: (PyYAML needs minutes for 50 MB). Meshes live in their own files and do not count.
MAX_SPEC_BYTES = 1 << 20
#: Largest number of values (numbers, strings, lists, tables) a parsed spec may hold, counting
#: each use of a YAML alias again: the robot is built by walking them, so a few lines of
#: nested aliases (a "billion laughs") must not expand to 10^9.
MAX_SPEC_VALUES = 1_000_000
#: Deepest nesting of lists and tables a spec may have (a polygon vertex sits at depth 6):
#: deeper structures would break `repr` and `json` on `Robot.meta` long after loading.
MAX_SPEC_DEPTH = 32

SHAPE_TYPES = ("box", "ball", "polygon", "mesh")
_TOP_REQUIRED = ("name", "dim", "spacing", "regions")
_TOP_OPTIONAL = ("frequency", "amplitude", "actuation_strength", "material", "phases", "meta")
_REGION_OPTIONAL = (
    "shape",
    "union",
    "rotate",
    "about",
    "group",
    "fiber",
    "material",
    "clamped",
    "paint_only",
)
_MATERIAL_KEYS = ("E", "nu", "density", "model")
_SHAPE_KEYS = {
    "box": (("lo", "hi"), ()),
    "ball": (("center", "radius"), ()),
    "polygon": (("vertices",), ()),
    "mesh": (("path",), ("scale", "translate", "require_watertight")),
}
_SHAPE_COMMON = ("type", "rotate", "about")


class RobotSpecError(ValueError):
    """An invalid robot spec. ``path`` names the field (e.g. ``regions[2].shape.radius``),
    ``problem`` says what is wrong with it; ``str(err)`` is ``"path: problem"``."""

    def __init__(self, path: str, problem: str) -> None:
        self.path, self.problem = path, problem
        super().__init__(f"{path}: {problem}" if path else problem)


class RobotSpecWarning(UserWarning):
    """A suspicious but usable spec (e.g. a mesh that is not watertight)."""


# ---------------------------------------------------------------------------------------------
# Shapes
# ---------------------------------------------------------------------------------------------


@dataclass
class Intersection(Shape):
    """Points inside all of ``shapes``. Each shape after the first is tested only on the points
    still inside, so put the cheapest, most selective shape (e.g. a `Box`) first."""

    shapes: list[Shape]

    def __post_init__(self) -> None:
        if not self.shapes:
            raise ValueError("Intersection needs at least one shape")
        dims = {s.dim for s in self.shapes}
        if len(dims) != 1:
            raise ValueError(f"Intersection of shapes of different dimensions {sorted(dims)}")
        self.dim = dims.pop()

    def contains(self, points: np.ndarray) -> np.ndarray:
        mask = self.shapes[0].contains(points)
        for s in self.shapes[1:]:
            idx = np.nonzero(mask)[0]
            if idx.size == 0:
                break
            mask[idx] = s.contains(points[idx])
        return mask

    def bounds(self):
        los, his = zip(*(s.bounds() for s in self.shapes))
        return np.max(los, axis=0), np.min(his, axis=0)

    def is_empty(self) -> bool:
        """True when the bounding boxes do not overlap (so no point can be inside)."""
        lo, hi = self.bounds()
        return bool(np.any(hi <= lo))


def load_mesh(
    path: str | Path,
    *,
    scale: float | Sequence[float] = 1.0,
    translate: Sequence[float] | None = None,
    require_watertight: bool = False,
) -> TriangleMesh:
    """Read a triangle mesh file (STL, OBJ, PLY, ... through ``trimesh``) as a `TriangleMesh`.

    Vertices are multiplied by ``scale`` (number or 3-vector) and then shifted by
    ``translate`` (m). Raises `RobotSpecError` for a missing or unreadable file, an empty or
    flat mesh, and (with ``require_watertight``) a mesh with holes; otherwise a mesh that is
    not watertight only warns (`RobotSpecWarning`): the winding-number containment of
    `TriangleMesh` tolerates small cracks.
    """
    return _load_mesh(Path(path), scale, translate, require_watertight, where="")


def _load_mesh(path: Path, scale, translate, require_watertight: bool, where: str) -> TriangleMesh:
    at = f"{where}.path" if where else ""
    if not path.is_file():
        raise RobotSpecError(at, f"mesh file not found: {path}")
    try:
        import trimesh
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("mesh shapes need the 'trimesh' package: pip install trimesh") from e
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as e:  # trimesh raises many kinds for unreadable files
        raise RobotSpecError(at, f"could not read mesh {path}: {type(e).__name__}: {e}") from e
    if not isinstance(mesh, trimesh.Trimesh):
        raise RobotSpecError(at, f"{path} is not a triangle mesh (got {type(mesh).__name__})")
    v = np.asarray(mesh.vertices, float)
    f = np.asarray(mesh.faces, np.int64)
    if len(f) == 0 or len(v) == 0:
        raise RobotSpecError(at, f"mesh {path} is empty (no triangles)")
    if v.ndim != 2 or v.shape[1] != 3:
        raise RobotSpecError(at, f"mesh {path} is not 3D (vertices of shape {v.shape})")
    if len(f) < 4:
        raise RobotSpecError(at, f"mesh {path} has {len(f)} triangles; a closed solid needs >= 4")
    if not mesh.is_watertight:
        msg = f"mesh {path} is not watertight (it has holes or non-manifold edges)"
        if require_watertight:
            raise RobotSpecError(at, msg)
        warnings.warn(
            f"{at + ': ' if at else ''}{msg}; inside/outside may be unreliable",
            RobotSpecWarning,
            stacklevel=3,
        )
    s = np.broadcast_to(np.asarray(scale, float), (3,))
    t = np.zeros(3) if translate is None else np.asarray(translate, float).reshape(3)
    v = v * s + t
    extent = np.ptp(v, axis=0)
    if np.any(extent <= 1e-12 * max(float(extent.max()), 1e-300)):
        raise RobotSpecError(at, f"mesh {path} is flat (extent {extent} m): not a solid")
    return TriangleMesh(v, f)


def mesh_robot(
    path: str | Path,
    spacing: float,
    *,
    scale: float | Sequence[float] = 1.0,
    translate: Sequence[float] | None = None,
    material: Material | None = None,
    name: str | None = None,
    groups: Sequence[Shape | tuple[Shape, Sequence[float] | None]] | None = None,
    clamp: Shape | None = None,
    phases: Sequence[float] | None = None,
    frequency: float = 2.0,
    amplitude: float = 0.5,
    actuation_strength: float = 2.0e4,
    require_watertight: bool = False,
) -> Robot:
    """A 3D robot filling the mesh at ``path`` (STL/OBJ/...) with particles ``spacing`` apart.

    Args:
        scale, translate: applied to the mesh vertices (scale first), e.g. ``scale=1e-3`` for
            a mesh in millimetres. ``groups`` and ``clamp`` use the transformed coordinates.
        material: the body's material (default `Material()`).
        name: robot name (default: the file's stem).
        groups: actuators; entry k is a shape (or ``(shape, fiber)``) whose intersection with
            the mesh becomes actuator group k (later entries win where they overlap).
        clamp: particles of the mesh inside this shape are clamped (and passive).
        phases: per-group actuation phases (rad); frequency, amplitude, actuation_strength:
            as in `RobotBuilder`.
        require_watertight: raise instead of warning when the mesh has holes.
    """
    path = Path(path)
    mesh = load_mesh(path, scale=scale, translate=translate, require_watertight=require_watertight)
    rb = RobotBuilder(
        name or path.stem,
        3,
        spacing,
        material,
        frequency=frequency,
        amplitude=amplitude,
        actuation_strength=actuation_strength,
    )
    rb.add(mesh)
    for k, entry in enumerate(groups or ()):
        shape, fiber = (entry, None) if isinstance(entry, Shape) else entry
        rb.add(Intersection([shape, mesh]), group=k, fiber=fiber)
    if clamp is not None:
        rb.add(Intersection([clamp, mesh]), clamped=True)
    return rb.build(phases=phases, meta=dict(mesh=str(path), scale=scale))


# ---------------------------------------------------------------------------------------------
# Reading files
# ---------------------------------------------------------------------------------------------

# PyYAML follows YAML 1.1, where `5e4` and `1e-3` are strings; accept them as floats as YAML 1.2
# (and TOML) do.
_YAML_FLOAT = re.compile(
    r"""^(?:[-+]?[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
        |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
    re.VERBOSE,
)


def _yaml_loader():
    try:
        import yaml
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("YAML robot specs need the 'pyyaml' package: pip install pyyaml") from e

    class SpecLoader(yaml.SafeLoader):
        pass

    float_tag = "tag:yaml.org,2002:float"
    SpecLoader.yaml_implicit_resolvers = {
        ch: [r for r in rs if r[0] != float_tag]
        for ch, rs in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }
    SpecLoader.add_implicit_resolver(float_tag, _YAML_FLOAT, list("-+0123456789."))
    return yaml, SpecLoader


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _read_text(path: Path) -> str:
    """The file's text: at most `MAX_SPEC_BYTES`, UTF-8 (a leading BOM is dropped)."""
    size = path.stat().st_size
    if size > MAX_SPEC_BYTES:
        raise RobotSpecError(
            "",
            f"{path}: the spec file is {size:,} bytes, above the {MAX_SPEC_BYTES:,}-byte "
            "(1 MiB) limit for spec files: is it the right file? (put meshes in their own "
            "files)",
        )
    with open(path, "rb") as fh:
        raw = fh.read(MAX_SPEC_BYTES + 1)
    if len(raw) > MAX_SPEC_BYTES:  # grew since stat
        raise RobotSpecError("", f"{path}: the spec file is above the 1 MiB limit")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise RobotSpecError(
            "",
            f"{path}: not UTF-8 text: byte 0x{raw[e.start]:02x} at byte offset {e.start} "
            f"(line {line}) cannot be decoded ({e.reason}); save the spec as UTF-8",
        ) from None


def _count_values(data: Any, path: Path) -> None:
    """Refuse a parsed spec with more than `MAX_SPEC_VALUES` values (aliases counted per
    use) or nested deeper than `MAX_SPEC_DEPTH`, walking it without recursion."""
    todo, seen = [(data, 0)], 0
    while todo:
        v, depth = todo.pop()
        seen += 1
        if seen > MAX_SPEC_VALUES:
            raise RobotSpecError(
                "",
                f"{path}: the spec holds more than {MAX_SPEC_VALUES:,} values (counting each "
                "use of a YAML alias): refusing to expand it",
            )
        if isinstance(v, (Mapping, list)):
            if depth >= MAX_SPEC_DEPTH:
                raise RobotSpecError(
                    "", f"{path}: lists and tables are nested deeper than {MAX_SPEC_DEPTH} levels"
                )
            items = v.values() if isinstance(v, Mapping) else v
            todo.extend((x, depth + 1) for x in items)


def read_robot_spec(path: str | Path) -> dict:
    """Parse a spec file into a dict (by extension: ``.toml``, ``.yaml`` or ``.yml``), without
    validating it.

    Raises:
        RobotSpecError: an unknown extension, a file above `MAX_SPEC_BYTES`, text that is not
            UTF-8 (the message gives the byte offset), a syntax error, nesting deeper than
            `MAX_SPEC_DEPTH`, more than `MAX_SPEC_VALUES` values, or a top level that is not
            a table.
        FileNotFoundError: the file does not exist.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".toml", ".yaml", ".yml"):
        raise RobotSpecError(
            "", f"{path}: unknown spec file type {ext!r} (expected .toml, .yaml or .yml)"
        )
    text = _read_text(path)
    try:
        if ext == ".toml":
            if sys.version_info >= (3, 11):
                import tomllib
            else:  # pragma: no cover - Python 3.10
                import tomli as tomllib
            try:
                data = tomllib.loads(text)
            except tomllib.TOMLDecodeError as e:
                raise RobotSpecError("", f"{path}: invalid TOML: {_one_line(e)}") from e
        else:
            yaml, loader = _yaml_loader()
            try:
                data = yaml.load(text, Loader=loader)  # noqa: S506 - a SafeLoader subclass
            except yaml.YAMLError as e:
                raise RobotSpecError("", f"{path}: invalid YAML: {_one_line(e)}") from e
    except RecursionError:
        raise RobotSpecError(
            "", f"{path}: the spec is nested too deeply for the {ext[1:].upper()} parser"
        ) from None
    if not isinstance(data, Mapping):
        raise RobotSpecError(
            "", f"{path}: the top level must be a table/mapping, got {type(data).__name__}"
        )
    _count_values(data, path)
    return dict(data)


def load_robot_spec(path: str | Path) -> Robot:
    """Build the robot described by a TOML or YAML spec file (see the module docstring for the
    format). Mesh paths in the spec are relative to the spec file's folder.

    Raises:
        RobotSpecError: (a `ValueError`) the spec is invalid; the message names the field.
        FileNotFoundError: ``path`` does not exist.
    """
    path = Path(path)
    return robot_from_spec(read_robot_spec(path), base_dir=path.resolve().parent)


# ---------------------------------------------------------------------------------------------
# Validation helpers: each takes the value and its path and returns the checked value.
# ---------------------------------------------------------------------------------------------


def _key(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _describe(v: Any) -> str:
    text = repr(v)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(v).__name__} {text}"


def _table(v: Any, path: str) -> dict:
    if not isinstance(v, Mapping):
        raise RobotSpecError(path, f"expected a table/mapping, got {_describe(v)}")
    for k in v:
        if not isinstance(k, str):
            raise RobotSpecError(path, f"keys must be strings, got {_describe(k)}")
    return dict(v)


def _check_keys(t: dict, path: str, required: Sequence[str], optional: Sequence[str]) -> None:
    allowed = list(required) + list(optional)
    for k in t:
        if k not in allowed:
            close = difflib.get_close_matches(k, allowed, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise RobotSpecError(
                _key(path, k), f"unknown field ({hint}allowed: {', '.join(allowed)})"
            )
    for k in required:
        if k not in t:
            raise RobotSpecError(_key(path, k), "required field is missing")


def _number(v: Any, path: str, *, positive: bool = False) -> float:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Real):
        raise RobotSpecError(path, f"expected a number, got {_describe(v)}")
    x = float(v)
    if not math.isfinite(x):
        raise RobotSpecError(path, f"must be finite, got {v}")
    if positive and not x > 0:
        raise RobotSpecError(path, f"must be > 0, got {v}")
    return x


def _integer(v: Any, path: str) -> int:
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, numbers.Integral):
        raise RobotSpecError(path, f"expected an integer, got {_describe(v)}")
    return int(v)


def _boolean(v: Any, path: str) -> bool:
    if not isinstance(v, bool):
        raise RobotSpecError(path, f"expected true or false, got {_describe(v)}")
    return v


def _string(v: Any, path: str) -> str:
    if not isinstance(v, str) or not v.strip():
        raise RobotSpecError(path, f"expected a non-empty string, got {_describe(v)}")
    return v


def _list(v: Any, path: str) -> list:
    if isinstance(v, np.ndarray) and v.ndim >= 1:  # specs written in Python
        return list(v)
    if isinstance(v, (str, bytes, Mapping)) or not isinstance(v, Sequence):
        raise RobotSpecError(path, f"expected a list, got {_describe(v)}")
    return list(v)


def _in_range(v: Any, path: str, bounds: tuple[float, float], what: str) -> float:
    """A number within ``bounds`` (inclusive); ``what`` names the quantity and its unit."""
    x = _number(v, path)
    lo, hi = bounds
    if not lo <= x <= hi:
        raise RobotSpecError(path, f"must lie in [{lo:g}, {hi:g}] {what}, got {v}")
    return x


def _vector(v: Any, path: str, n: int) -> np.ndarray:
    items = _list(v, path)
    if len(items) != n:
        raise RobotSpecError(path, f"expected {n} numbers (dim = {n}), got {len(items)}")
    return np.array([_number(x, f"{path}[{i}]") for i, x in enumerate(items)])


def _material(v: Any, path: str, base: Material) -> Material:
    t = _table(v, path)
    _check_keys(t, path, (), _MATERIAL_KEYS)
    kw = dict(E=base.E, nu=base.nu, density=base.density, model=base.model)
    if "E" in t:
        kw["E"] = _in_range(t["E"], _key(path, "E"), E_RANGE, "Pa (Young's modulus)")
    if "nu" in t:
        nu = _number(t["nu"], _key(path, "nu"))
        if not -1 < nu < 0.5:
            raise RobotSpecError(_key(path, "nu"), f"must lie in (-1, 0.5), got {t['nu']}")
        kw["nu"] = _in_range(
            nu,
            _key(path, "nu"),
            NU_RANGE,
            "(the Poisson ratio's range (-1, 0.5) less the margin float32 needs)",
        )
    if "density" in t:
        kw["density"] = _in_range(t["density"], _key(path, "density"), DENSITY_RANGE, "kg/m^3")
    if "model" in t:
        model = t["model"]
        if not isinstance(model, str) or model not in MATERIALS:
            raise RobotSpecError(
                _key(path, "model"),
                f"unknown material model {model!r} (expected one of {', '.join(MATERIALS)})",
            )
        kw["model"] = model
    return Material(**kw)


def _rotation(t: dict, path: str, dim: int) -> tuple[float | np.ndarray, np.ndarray | None] | None:
    """The (angle in rad or axis-angle vector in rad, centre) of a table's rotate/about."""
    if "rotate" not in t:
        if "about" in t:
            raise RobotSpecError(_key(path, "about"), "given without 'rotate'")
        return None
    at = _key(path, "rotate")
    if dim == 2:
        angle: float | np.ndarray = math.radians(_number(t["rotate"], at))
    else:
        if not isinstance(t["rotate"], Sequence) or isinstance(t["rotate"], str):
            raise RobotSpecError(
                at,
                "in 3D, expected an axis-angle vector [x, y, z] in degrees "
                f"(direction = axis, length = angle), got "
                f"{_describe(t['rotate'])}",
            )
        angle = np.radians(_vector(t["rotate"], at, 3))
    about = _vector(t["about"], _key(path, "about"), dim) if "about" in t else None
    return angle, about


def _rotate(shape: Shape, rotation, path: str) -> Shape:
    if rotation is None:
        return shape
    angle, about = rotation
    try:
        return Rotated(shape, angle, about)
    except ValueError as e:
        raise RobotSpecError(path, str(e)) from e


def _shape(v: Any, path: str, dim: int, base_dir: Path) -> Shape:
    t = _table(v, path)
    if "type" not in t:
        raise RobotSpecError(
            _key(path, "type"), f"required field is missing (one of {', '.join(SHAPE_TYPES)})"
        )
    kind = t["type"]
    if not isinstance(kind, str) or kind not in SHAPE_TYPES:
        raise RobotSpecError(
            _key(path, "type"),
            f"unknown shape type {kind!r} (expected one of {', '.join(SHAPE_TYPES)})",
        )
    if kind == "polygon" and dim != 2:
        raise RobotSpecError(
            _key(path, "type"), f"'polygon' is 2D only; this robot has dim = {dim}"
        )
    if kind == "mesh" and dim != 3:
        raise RobotSpecError(_key(path, "type"), f"'mesh' is 3D only; this robot has dim = {dim}")
    required, optional = _SHAPE_KEYS[kind]
    _check_keys(t, path, required, _SHAPE_COMMON + optional)
    p = lambda k: _key(path, k)  # noqa: E731
    try:
        if kind == "box":
            lo, hi = _vector(t["lo"], p("lo"), dim), _vector(t["hi"], p("hi"), dim)
            if np.any(hi <= lo):
                raise RobotSpecError(
                    p("hi"), f"must be > lo on every axis, got lo={lo.tolist()}, hi={hi.tolist()}"
                )
            shape: Shape = Box(lo, hi)
        elif kind == "ball":
            center = _vector(t["center"], p("center"), dim)
            shape = Ball(center, _number(t["radius"], p("radius"), positive=True))
        elif kind == "polygon":
            items = _list(t["vertices"], p("vertices"))
            if len(items) < 3:
                raise RobotSpecError(
                    p("vertices"), f"a polygon needs >= 3 vertices, got {len(items)}"
                )
            verts = np.array([_vector(x, f"{p('vertices')}[{i}]", 2) for i, x in enumerate(items)])
            x, y = verts[:, 0], verts[:, 1]
            area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
            if area <= 0:
                raise RobotSpecError(p("vertices"), "the polygon has zero area")
            shape = Polygon(verts)
        else:  # mesh
            mpath = _string(t["path"], p("path"))
            scale: float | np.ndarray = 1.0
            if "scale" in t:
                if isinstance(t["scale"], Sequence) and not isinstance(t["scale"], str):
                    scale = _vector(t["scale"], p("scale"), 3)
                    if np.any(scale <= 0):
                        raise RobotSpecError(p("scale"), f"must be > 0, got {scale.tolist()}")
                else:
                    scale = _number(t["scale"], p("scale"), positive=True)
            translate = _vector(t["translate"], p("translate"), 3) if "translate" in t else None
            strict = _boolean(t.get("require_watertight", False), p("require_watertight"))
            file = Path(mpath).expanduser()
            if not file.is_absolute():
                file = base_dir / file
            shape = _load_mesh(file, scale, translate, strict, where=path)
    except RobotSpecError:
        raise
    except ValueError as e:  # a shape constructor's own check
        raise RobotSpecError(path, str(e)) from e
    return _rotate(shape, _rotation(t, path, dim), path)


def _lattice_points(shapes: Sequence[Shape], spacing: float) -> float:
    los, his = zip(*(s.bounds() for s in shapes))
    extent = np.max(his, axis=0) - np.min(los, axis=0)
    return float(np.prod(np.ceil(extent / spacing)))


# ---------------------------------------------------------------------------------------------
# The spec -> Robot translation
# ---------------------------------------------------------------------------------------------


def robot_from_spec(spec: Mapping[str, Any], base_dir: Path | None = None) -> Robot:
    """Build the robot described by a parsed spec (see the module docstring for the format).

    Args:
        spec: the parsed file (e.g. from `read_robot_spec`, or written in Python).
        base_dir: folder that relative mesh paths start from (default: the working directory).

    Raises:
        RobotSpecError: (a `ValueError`) the spec is invalid; the message names the field.
    """
    base_dir = Path.cwd() if base_dir is None else Path(base_dir)
    top = _table(spec, "")
    _check_keys(top, "", _TOP_REQUIRED, _TOP_OPTIONAL)
    name = _string(top["name"], "name")
    dim = _integer(top["dim"], "dim")
    if dim not in (2, 3):
        raise RobotSpecError("dim", f"must be 2 or 3, got {dim}")
    spacing = _number(top["spacing"], "spacing", positive=True)
    opts = dict(frequency=2.0, amplitude=0.5, actuation_strength=2.0e4)
    if "frequency" in top:
        opts["frequency"] = _number(top["frequency"], "frequency", positive=True)
    if "amplitude" in top:
        opts["amplitude"] = _in_range(
            top["amplitude"],
            "amplitude",
            (-MAX_AMPLITUDE, MAX_AMPLITUDE),
            "(times actuation_strength)",
        )
    if "actuation_strength" in top:
        opts["actuation_strength"] = _number(
            top["actuation_strength"], "actuation_strength", positive=True
        )
        _in_range(opts["actuation_strength"], "actuation_strength", ACTUATION_STRENGTH_RANGE, "Pa")
    material = _material(top.get("material", {}), "material", Material())
    meta = _table(top.get("meta", {}), "meta")

    regions = _list(top["regions"], "regions")
    if not regions:
        raise RobotSpecError("regions", "needs at least one region")
    rb = RobotBuilder(name, dim, spacing, material, **opts)
    shapes: list[Shape] = []
    first_use: dict[int, str] = {}
    for i, raw in enumerate(regions):
        path = f"regions[{i}]"
        r = _table(raw, path)
        _check_keys(r, path, (), _REGION_OPTIONAL)
        if ("shape" in r) == ("union" in r):
            raise RobotSpecError(path, "needs exactly one of 'shape' or 'union'")
        if "shape" in r:
            shape = _shape(r["shape"], _key(path, "shape"), dim, base_dir)
        else:
            items = _list(r["union"], _key(path, "union"))
            if not items:
                raise RobotSpecError(_key(path, "union"), "needs at least one shape")
            parts = [_shape(s, f"{path}.union[{j}]", dim, base_dir) for j, s in enumerate(items)]
            shape = parts[0] if len(parts) == 1 else Union(parts)
        rotation = _rotation(r, path, dim)
        shape = _rotate(shape, rotation, path)

        group = _integer(r.get("group", -1), _key(path, "group"))
        if group < -1:
            raise RobotSpecError(_key(path, "group"), f"must be -1 (passive) or >= 0, got {group}")
        if group >= 0:
            first_use.setdefault(group, _key(path, "group"))
        fiber = None
        if "fiber" in r:
            fiber = _vector(r["fiber"], _key(path, "fiber"), dim)
            if np.linalg.norm(fiber) < 1e-12:
                raise RobotSpecError(_key(path, "fiber"), "must be a non-zero vector")
            if rotation is not None:
                fiber = rotation_matrix(rotation[0], dim) @ fiber
        region_material = None
        if "material" in r:
            region_material = _material(r["material"], _key(path, "material"), material)
        clamped = _boolean(r.get("clamped", False), _key(path, "clamped"))

        if _boolean(r.get("paint_only", False), _key(path, "paint_only")):
            if not shapes:
                raise RobotSpecError(
                    _key(path, "paint_only"),
                    "a paint_only region needs an earlier region to paint over",
                )
            earlier = shapes[0] if len(shapes) == 1 else Union(list(shapes))
            painted = Intersection([shape, earlier])
            if painted.is_empty():
                raise RobotSpecError(
                    path,
                    "this paint_only region does not overlap any earlier "
                    "region, so it would paint nothing",
                )
            shapes.append(painted)
            rb.add(painted, group=group, fiber=fiber, material=region_material, clamped=clamped)
        else:
            shapes.append(shape)
            rb.add(shape, group=group, fiber=fiber, material=region_material, clamped=clamped)

    used = sorted(first_use)
    for g in range(len(used)):
        if g not in first_use:
            bad = min(k for k in used if k > g)
            raise RobotSpecError(
                first_use[bad],
                f"actuator groups must be numbered 0..G-1 "
                f"without gaps: group {g} is missing "
                f"(groups used: {used})",
            )
    phases = None
    if "phases" in top:
        items = _list(top["phases"], "phases")
        if len(items) != len(used):
            raise RobotSpecError(
                "phases",
                f"expected {len(used)} values (one per actuator group, "
                f"in degrees), got {len(items)}",
            )
        phases = [math.radians(_number(x, f"phases[{j}]")) for j, x in enumerate(items)]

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
    try:
        return rb.build(phases=phases, meta=meta)
    except ValueError as e:  # e.g. a group painted over completely, or shapes below `spacing`
        raise RobotSpecError("regions", str(e)) from e
