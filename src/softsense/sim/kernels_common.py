"""Warp functions shared by the 2D and 3D kernels: stress model and B-spline weights.

`common_funcs(dim, scalar, polar_rotation)` builds them for one dimension and precision; the
dimension-specific polar rotation (closed form in 2D, Newton iterations in 3D) is passed in.
"""

import functools
from types import SimpleNamespace

import warp as wp

from .types import mat_type, vec_type


@functools.cache
def common_funcs(dim: int, scalar, polar_rotation) -> SimpleNamespace:
    """Stress model, B-spline weights and stencil range checks for ``dim`` and ``scalar``."""
    vec = vec_type(dim, scalar)
    mat = mat_type(dim, scalar)

    @wp.func
    def kirchhoff_stress(
        Fn: mat, E: scalar, nu: scalar, material: int, act: scalar, fiber: vec
    ) -> mat:
        """Elastic plus active Kirchhoff stress tau = P F^T (Pa) of a deformation gradient.

        material 0: fixed-corotated, 1: neo-Hookean; ``act`` (Pa) contracts along F f.
        """
        mu = E / (scalar(2.0) * (scalar(1.0) + nu))
        la = E * nu / ((scalar(1.0) + nu) * (scalar(1.0) - scalar(2.0) * nu))
        J = wp.determinant(Fn)
        ident = wp.identity(n=dim, dtype=scalar)
        tau = mat()
        if material == 0:
            R = polar_rotation(Fn)
            tau = (
                scalar(2.0) * mu * (Fn - R) * wp.transpose(Fn) + la * (J - scalar(1.0)) * J * ident
            )
        else:
            tau = mu * (Fn * wp.transpose(Fn) - ident) + la * wp.log(J) * ident
        f = Fn * fiber
        return tau + act * wp.outer(f, f)

    @wp.func
    def stencil_weights(fx: vec) -> wp.types.matrix(shape=(3, dim), dtype=scalar):
        """Rows: quadratic B-spline weights of the 3 stencil nodes, per axis."""
        half = scalar(0.5)
        w0 = half * wp.cw_mul(vec(scalar(1.5)) - fx, vec(scalar(1.5)) - fx)
        w1 = vec(scalar(0.75)) - wp.cw_mul(fx - vec(scalar(1.0)), fx - vec(scalar(1.0)))
        w2 = half * wp.cw_mul(fx - vec(half), fx - vec(half))
        return wp.matrix_from_rows(w0, w1, w2)

    @wp.func
    def stencil_on_grid(xp: vec, res: int) -> bool:
        """True when the 3^d stencil of grid-space position ``xp = x / dx`` lies on the grid:
        base = floor(xp - 1/2) in [0, res - 3], i.e. xp in [1/2, res - 3/2) on every axis.

        Tested in floating point (NaN fails it too) so no position is cast to an integer before
        it is known to be in range; past it, ``int(xp - 1/2)`` truncation equals floor.
        """
        hi = scalar(res) - scalar(1.5)
        ok = True
        for a in range(dim):
            if not (xp[a] >= scalar(0.5) and xp[a] < hi):
                ok = False
        return ok

    @wp.func
    def all_finite(xp: vec) -> bool:
        ok = True
        for a in range(dim):
            if not wp.isfinite(xp[a]):
                ok = False
        return ok

    return SimpleNamespace(
        kirchhoff_stress=kirchhoff_stress,
        stencil_weights=stencil_weights,
        stencil_on_grid=stencil_on_grid,
        all_finite=all_finite,
    )
