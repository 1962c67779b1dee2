"""Solid primitives for building robots: point-membership tests in metres (2D or 3D).

Every shape answers ``contains(points) -> bool mask`` and ``bounds() -> (lo, hi)``; robots are
sampled by testing a regular lattice of points against their regions (see ``builder.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


class Shape:
    """A solid region of space. Subclasses implement `contains` and `bounds`."""

    dim: int

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N, dim) points in metres -> (N,) bool, True inside the shape."""
        raise NotImplementedError

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box (lo, hi), each (dim,) in metres."""
        raise NotImplementedError

    def __or__(self, other: Shape) -> Union:
        return Union([self, other])


@dataclass
class Box(Shape):
    """Axis-aligned box ``[lo, hi]`` (rectangle in 2D)."""

    lo: Sequence[float]
    hi: Sequence[float]

    def __post_init__(self) -> None:
        self.lo = np.asarray(self.lo, float)
        self.hi = np.asarray(self.hi, float)
        if self.lo.shape != self.hi.shape or self.lo.ndim != 1 or len(self.lo) not in (2, 3):
            raise ValueError(
                f"Box corners must both have 2 or 3 coordinates, got {self.lo}, {self.hi}"
            )
        if np.any(self.hi <= self.lo):
            raise ValueError(f"Box needs hi > lo on every axis, got lo={self.lo}, hi={self.hi}")
        self.dim = len(self.lo)

    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.all((points >= self.lo) & (points <= self.hi), axis=1)

    def bounds(self):
        return self.lo.copy(), self.hi.copy()


@dataclass
class Ball(Shape):
    """Disc (2D) or sphere (3D) of ``radius`` around ``center``."""

    center: Sequence[float]
    radius: float

    def __post_init__(self) -> None:
        self.center = np.asarray(self.center, float)
        if self.center.ndim != 1 or len(self.center) not in (2, 3):
            raise ValueError(f"Ball center must have 2 or 3 coordinates, got {self.center}")
        if not self.radius > 0:
            raise ValueError(f"Ball radius must be > 0, got {self.radius}")
        self.dim = len(self.center)

    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.sum((points - self.center) ** 2, axis=1) <= self.radius**2

    def bounds(self):
        return self.center - self.radius, self.center + self.radius


@dataclass
class Polygon(Shape):
    """Simple 2D polygon through ``vertices`` (V, 2), in order (either orientation)."""

    vertices: np.ndarray

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, float)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 2 or len(self.vertices) < 3:
            raise ValueError(f"Polygon needs (V >= 3, 2) vertices, got shape {self.vertices.shape}")
        self.dim = 2

    def contains(self, points: np.ndarray) -> np.ndarray:
        # Even-odd rule: count crossings of a ray towards +x with every edge.
        x, y = points[:, 0:1], points[:, 1:2]
        a = self.vertices
        b = np.roll(a, -1, axis=0)
        ay, by = a[:, 1][None, :], b[:, 1][None, :]
        straddles = (ay > y) != (by > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_cross = a[:, 0][None, :] + (y - ay) * (b[:, 0] - a[:, 0])[None, :] / (by - ay)
        return np.count_nonzero(straddles & (x < x_cross), axis=1) % 2 == 1

    def bounds(self):
        return self.vertices.min(axis=0), self.vertices.max(axis=0)


def rotation_matrix(angle: float | Sequence[float], dim: int) -> np.ndarray:
    """2D: rotation by ``angle`` rad. 3D: ``angle`` is an axis-angle vector (rad)."""
    if dim == 2:
        c, s = np.cos(float(angle)), np.sin(float(angle))
        return np.array([[c, -s], [s, c]])
    w = np.asarray(angle, float).reshape(3)
    th = np.linalg.norm(w)
    if th < 1e-15:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


@dataclass
class Rotated(Shape):
    """``shape`` rotated by ``angle`` (rad in 2D, axis-angle vector in 3D) about ``center``
    (default: the centre of the shape's bounding box)."""

    shape: Shape
    angle: float | Sequence[float]
    center: Sequence[float] | None = None

    def __post_init__(self) -> None:
        self.dim = self.shape.dim
        lo, hi = self.shape.bounds()
        self.center = (lo + hi) / 2 if self.center is None else np.asarray(self.center, float)
        self._R = rotation_matrix(self.angle, self.dim)

    def contains(self, points: np.ndarray) -> np.ndarray:
        # p inside the rotated shape <=> R^T (p - c) + c inside the original.
        local = (points - self.center) @ self._R + self.center
        return self.shape.contains(local)

    def bounds(self):
        lo, hi = self.shape.bounds()
        corners = np.array(np.meshgrid(*zip(lo, hi), indexing="ij")).reshape(self.dim, -1).T
        rotated = (corners - self.center) @ self._R.T + self.center
        return rotated.min(axis=0), rotated.max(axis=0)


@dataclass
class Union(Shape):
    """Points inside any of ``shapes``."""

    shapes: list[Shape]

    def __post_init__(self) -> None:
        if not self.shapes:
            raise ValueError("Union needs at least one shape")
        dims = {s.dim for s in self.shapes}
        if len(dims) != 1:
            raise ValueError(f"Union of shapes of different dimensions {sorted(dims)}")
        self.dim = dims.pop()

    def contains(self, points: np.ndarray) -> np.ndarray:
        mask = np.zeros(len(points), bool)
        for s in self.shapes:
            mask |= s.contains(points)
        return mask

    def bounds(self):
        los, his = zip(*(s.bounds() for s in self.shapes))
        return np.min(los, axis=0), np.max(his, axis=0)


@dataclass
class TriangleMesh(Shape):
    """Closed triangle mesh (3D): ``vertices`` (V, 3) m, ``faces`` (F, 3) vertex indices.

    Inside/outside by the generalised winding number (sum of signed solid angles / 4 pi), which
    is robust to the mesh's orientation convention and to small cracks.
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, float)
        self.faces = np.asarray(self.faces, np.int64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"mesh vertices must be (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) < 4:
            raise ValueError(f"mesh faces must be (F >= 4, 3) triangles, got {self.faces.shape}")
        self.dim = 3

    def winding_number(self, points: np.ndarray, chunk: int = 2048) -> np.ndarray:
        """(N,) generalised winding numbers (1 inside a closed, outward-oriented mesh)."""
        tri = self.vertices[self.faces]  # (F, 3, 3)
        out = np.empty(len(points))
        for s in range(0, len(points), chunk):
            p = points[s : s + chunk, None, None, :]  # (n, 1, 1, 3)
            r = tri[None] - p  # (n, F, 3, 3)
            a, b, c = r[..., 0, :], r[..., 1, :], r[..., 2, :]
            la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
            det = np.einsum("nfi,nfi->nf", a, np.cross(b, c))
            denom = (
                la * lb * lc
                + np.einsum("nfi,nfi->nf", a, b) * lc
                + np.einsum("nfi,nfi->nf", b, c) * la
                + np.einsum("nfi,nfi->nf", c, a) * lb
            )
            out[s : s + chunk] = np.sum(2 * np.arctan2(det, denom), axis=1) / (4 * np.pi)
        return out

    def contains(self, points: np.ndarray) -> np.ndarray:
        return np.abs(self.winding_number(points)) > 0.5

    def bounds(self):
        return self.vertices.min(axis=0), self.vertices.max(axis=0)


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
