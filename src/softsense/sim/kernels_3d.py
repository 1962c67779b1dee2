"""MLS-MPM kernels for 3D scenes (APIC transfer, quadratic B-splines, 27-node stencil).

`kernels_3d(scalar)` gives the three kernels of one step; they are written once for 2D and 3D
in ``kernels_common.py`` (see ``docs/physics.md``). What is 3D-only and not a branch of those
kernels lives here: the polar rotation of the fixed-corotated model, a fixed number of Newton
iterations ``R <- (R + R^-T) / 2`` rather than an SVD: the SVD's derivative is singular at
repeated singular values, which is exactly the rest state (F = I), whereas the unrolled
iteration is smooth and converges quadratically for the stretches soft robots see. It is
returned as ``R - I``, from the displacement gradient ``H = F - I``.
"""

import functools
from types import SimpleNamespace

import warp as wp

from .kernels_common import step_kernels
from .types import mat_type

#: Newton iterations of the polar decomposition; a stretch of 5x converges to 1e-7 in 6.
POLAR_ITERATIONS = 6


@functools.cache
def kernels_3d(scalar) -> SimpleNamespace:
    """The 3D step kernels (``p2g``, ``grid_update``, ``g2p``, types ``vec``, ``mat``)."""
    mat = mat_type(3, scalar)

    @wp.func
    def rotation_minus_identity(H: mat) -> mat:
        """``R - I`` for the polar rotation R of ``F = I + H``, by the Newton iteration from R = F.

        Formed as R - I at the end: its rounding is absolute (~eps), a stress noise that does
        not accumulate (H does not come from it). Iterating on ``Q = R - I`` instead, as
        ``Q <- (Q - (I + Q)^-T Q^T) / 2``, avoids even that but costs a matrix product per
        iteration: measured +9 % CPU time per 3D step for no change in the small-strain tests
        (tests/test_float32_small_strain.py: -0.007 % against -0.006 % in frequency).
        """
        ident = wp.identity(n=3, dtype=scalar)
        R = ident + H
        for _ in range(POLAR_ITERATIONS):
            R = scalar(0.5) * (R + wp.transpose(wp.inverse(R)))
        return R - ident

    return step_kernels(3, scalar, rotation_minus_identity)
