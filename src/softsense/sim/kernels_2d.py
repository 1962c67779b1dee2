"""MLS-MPM kernels for 2D scenes (APIC transfer, quadratic B-splines).

`kernels_2d(scalar)` gives the three kernels of one step for a scalar type (float32 or
float64). They are written once for 2D and 3D in ``kernels_common.py``; what is 2D-only and not
a branch of those kernels lives here: the closed-form polar rotation of the fixed-corotated
model. The equations are written out in ``docs/physics.md``.
"""

import functools
from types import SimpleNamespace

import warp as wp

from .kernels_common import step_kernels
from .types import mat_type


@functools.cache
def kernels_2d(scalar) -> SimpleNamespace:
    """The 2D step kernels (``p2g``, ``grid_update``, ``g2p``, types ``vec``, ``mat``)."""
    mat = mat_type(2, scalar)

    @wp.func
    def polar_rotation(Fn: mat) -> mat:
        """Closed-form polar rotation in 2D: R = [[c, -s], [s, c]] with (c, s) the unit vector
        along (F00 + F11, F10 - F01); avoids atan2/cos/sin on the hot path."""
        a = Fn[0, 0] + Fn[1, 1]
        b = Fn[1, 0] - Fn[0, 1]
        r = wp.sqrt(a * a + b * b)
        c = a / r
        s = b / r
        return mat(c, -s, s, c)

    return step_kernels(2, scalar, polar_rotation)
