"""MLS-MPM kernels for 3D scenes (APIC transfer, quadratic B-splines, 27-node stencil).

`kernels_3d(scalar)` gives the three kernels of one step; they are written once for 2D and 3D
in ``kernels_common.py`` (see ``docs/physics.md``). What is 3D-only and not a branch of those
kernels lives here: the polar rotation of the fixed-corotated model, a fixed number of Newton
iterations ``R <- (R + R^-T) / 2`` rather than an SVD: the SVD's derivative is singular at
repeated singular values, which is exactly the rest state (F = I), whereas the unrolled
iteration is smooth and converges quadratically for the stretches soft robots see.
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
    def polar_rotation(Fn: mat) -> mat:
        R = Fn
        for _ in range(POLAR_ITERATIONS):
            R = scalar(0.5) * (R + wp.transpose(wp.inverse(R)))
        return R

    return step_kernels(3, scalar, polar_rotation)
