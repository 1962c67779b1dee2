"""Robots from 3D triangle meshes: `load_mesh` reads an STL/OBJ/PLY/... file (through
``trimesh``) as a `TriangleMesh`, `mesh_robot` fills one with particles. Spec files use
`read_mesh` for their ``mesh`` shapes (see `softsense.robots.spec`)."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .builder import Material, Robot, RobotBuilder
from .errors import RobotSpecError, RobotSpecWarning
from .shapes import Intersection, Shape, TriangleMesh

__all__ = ["load_mesh", "mesh_robot", "read_mesh"]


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
    return read_mesh(Path(path), scale, translate, require_watertight, where="")


def read_mesh(
    path: Path,
    scale: float | Sequence[float],
    translate: Sequence[float] | None,
    require_watertight: bool,
    where: str,
) -> TriangleMesh:
    """`load_mesh` for a spec: errors and warnings name the field ``where`` (e.g.
    ``regions[0].shape``) with ``.path`` appended; ``where=""`` names no field."""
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
