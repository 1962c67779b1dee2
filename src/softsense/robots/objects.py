"""Objects for the gripper to grasp: square, diamond (rotated square), triangle and ball.

Each is a passive `Robot` (no actuator groups) in domain coordinates, so it can be passed as
``extra`` to `Robot.to_builder` and shares the grid with the gripper (different material).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .builder import Material, Robot, RobotBuilder
from .shapes import Ball, Box, Polygon, Rotated

OBJECT_KINDS = ("square", "diamond", "triangle", "ball")


def grasp_object(
    kind: str,
    size: float = 0.1,
    center: Sequence[float] = (0.5, 0.08),
    E: float = 1e4,
    nu: float = 0.3,
    density: float = 500.0,
    spacing: float = 1.0 / 256,
) -> Robot:
    """A 2D object of ``kind`` with edge length (or diameter) ``size`` (m) whose bounding box is
    centred at ``center`` (m, domain coordinates) and Young's modulus ``E`` (Pa; the stiffness
    regression task draws it from 1e3 to 1e6, see `softsense.data.grasp`).

    ``square``: axis-aligned square; ``diamond``: the square rotated by 45 degrees;
    ``triangle``: equilateral, pointing up; ``ball``: disc of diameter ``size``.
    """
    if kind not in OBJECT_KINDS:
        raise ValueError(f"unknown object {kind!r}; choose one of {', '.join(OBJECT_KINDS)}")
    if not size > 0:
        raise ValueError(f"object size must be > 0 m, got {size}")
    c = np.asarray(center, float)
    if c.shape != (2,):
        raise ValueError(f"object center must be (x, y), got {center}")
    half = size / 2
    tri_h = np.sqrt(3) / 2  # height of the equilateral triangle, in units of its edge
    square = Box(c - half, c + half)
    shape = {
        "square": square,
        "diamond": Rotated(square, np.pi / 4, c),
        "triangle": Polygon(
            c + size * np.array([[-0.5, -tri_h / 2], [0.5, -tri_h / 2], [0, tri_h / 2]])
        ),
        "ball": Ball(c, half),
    }[kind]
    rb = RobotBuilder(f"object:{kind}", 2, spacing, Material(E=E, nu=nu, density=density))
    rb.add(shape)
    body = rb.build(meta=dict(kind=kind, size=size, E=E))
    # build() moves the lowest-left particle to (h/2, h/2); put the object back where asked.
    lo, hi = shape.bounds()
    sampled_centre = (body.x.min(axis=0) + body.x.max(axis=0)) / 2
    return body.translated((lo + hi) / 2 - sampled_centre)
