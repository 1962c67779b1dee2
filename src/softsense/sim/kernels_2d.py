"""MLS-MPM kernels for 2D scenes (APIC transfer, quadratic B-splines).

`kernels_2d(scalar)` gives the three kernels of one step for a scalar type (float32 or
float64). They are written once for 2D and 3D in ``kernels_common.py``; what is 2D-only and not
a branch of those kernels lives here: the closed-form polar rotation of the fixed-corotated
model (as ``R - I``, from the displacement gradient ``H = F - I``). The equations are written out in ``docs/physics.md``.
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
    def rotation_minus_identity(H: mat) -> mat:
        """``R - I`` for the closed-form polar rotation of ``F = I + H`` in 2D:
        R = [[c, -s], [s, c]] with (c, s) the unit vector along (a, b) = (F00 + F11,
        F10 - F01) = (2 + tr H, H10 - H01); avoids atan2/cos/sin on the hot path. ``c - 1`` is
        written ``-b^2 / (r (a + r))`` (r = |(a, b)|), free of the cancellation of ``a / r - 1``
        at small rotations (and a / r - 1 where a <= 0, where that form divides by ~0)."""
        a = scalar(2.0) + H[0, 0] + H[1, 1]
        b = H[1, 0] - H[0, 1]
        r = wp.sqrt(a * a + b * b)
        # a + r cancels when a < 0 (a rotation past 90 degrees, an inverted particle): there
        # a / r - 1 has no cancellation, and -b^2 / (r (a + r)) would divide by ~0.
        cm1 = a / r - scalar(1.0)
        if a > scalar(0.0):
            cm1 = -b * b / (r * (a + r))
        s = b / r
        return mat(cm1, -s, s, cm1)

    return step_kernels(2, scalar, rotation_minus_identity)
