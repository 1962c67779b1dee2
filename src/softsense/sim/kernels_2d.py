"""MLS-MPM kernels for 2D scenes (APIC transfer, quadratic B-splines).

`kernels_2d(scalar)` builds the three kernels of one step for a scalar type (float32 or
float64); the equations are written out in ``docs/physics.md``. The kernels are written so that
Warp can generate their adjoints: no array is both read and written in one launch, and every
branch depends only on inputs.
"""

import functools
from types import SimpleNamespace

import warp as wp

from .kernels_common import common_funcs
from .types import mat_type, vec_type

#: Sentinel stored in the error slots when nothing went wrong.
NO_ERROR = 2**31 - 1


@functools.cache
def kernels_2d(scalar) -> SimpleNamespace:
    """The 2D step kernels (``p2g``, ``grid_update``, ``g2p``) for ``scalar``."""
    vec = vec_type(2, scalar)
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

    common = common_funcs(2, scalar, polar_rotation)
    kirchhoff_stress = common.kirchhoff_stress
    stencil_weights = common.stencil_weights
    stencil_on_grid = common.stencil_on_grid
    all_finite = common.all_finite

    @wp.kernel(module="unique")
    def p2g(
        x: wp.array(dtype=vec),
        v: wp.array(dtype=vec),
        C: wp.array(dtype=mat),
        F: wp.array(dtype=mat),
        mass: wp.array(dtype=scalar),
        vol: wp.array(dtype=scalar),
        E: wp.array(dtype=scalar),
        nu: wp.array(dtype=scalar),
        material: wp.array(dtype=wp.int32),
        group: wp.array(dtype=wp.int32),
        fiber: wp.array(dtype=vec),
        fixed: wp.array(dtype=wp.int32),
        scene: wp.array(dtype=wp.int32),
        actuation: wp.array2d(dtype=scalar),
        act_strength: scalar,
        res: int,
        dx: scalar,
        dt: scalar,
        err_offset: int,
        F_out: wp.array(dtype=mat),
        grid_mv: wp.array(dtype=vec),
        grid_m: wp.array(dtype=scalar),
        grid_lock: wp.array(dtype=scalar),
        err: wp.array(dtype=wp.int32),
    ):
        p = wp.tid()
        inv_dx = scalar(1.0) / dx
        xp = x[p] * inv_dx
        if not stencil_on_grid(xp, res):
            if all_finite(xp):
                wp.atomic_min(err, 0, err_offset + p)
            else:
                wp.atomic_min(err, 1, err_offset + p)
            F_out[p] = F[p]
            return
        bx = int(xp[0] - scalar(0.5))
        by = int(xp[1] - scalar(0.5))
        fx = xp - vec(scalar(bx), scalar(by))
        W = stencil_weights(fx)

        ident = wp.identity(n=2, dtype=scalar)
        is_fixed = fixed[p] != 0
        Fn = F[p]
        if not is_fixed:
            Fn = (ident + dt * C[p]) * F[p]
        F_out[p] = Fn
        g = group[p]
        act = scalar(0.0)
        if g >= 0:
            act = actuation[scene[p], g] * act_strength
        tau = kirchhoff_stress(Fn, E[p], nu[p], material[p], act, fiber[p])
        m = mass[p]
        affine = (-dt * vol[p] * scalar(4.0) * inv_dx * inv_dx) * tau + m * C[p]
        # Node value m v + A (o - fx) dx, written as q + i a0 + j a1 so the 9-node loop costs
        # two adds per node instead of a matrix-vector product.
        q = m * v[p] - affine * (fx * dx)
        a0 = vec(affine[0, 0], affine[1, 0]) * dx
        a1 = vec(affine[0, 1], affine[1, 1]) * dx
        row0 = scene[p] * res * res + bx * res + by
        qi = q
        for i in range(3):
            val = qi
            for j in range(3):
                weight = W[i, 0] * W[j, 1]
                idx = row0 + i * res + j
                wp.atomic_add(grid_mv, idx, weight * val)
                wp.atomic_add(grid_m, idx, weight * m)
                if is_fixed:
                    wp.atomic_add(grid_lock, idx, weight)
                val = val + a1
            qi = qi + a0

    @wp.kernel(module="unique")
    def grid_update(
        grid_mv: wp.array(dtype=vec),
        grid_m: wp.array(dtype=scalar),
        grid_lock: wp.array(dtype=scalar),
        min_mass: scalar,
        res: int,
        dx: scalar,
        dt: scalar,
        gravity: vec,
        bound: int,
        ground_height: scalar,
        friction: scalar,
        sticky: int,
        grid_v: wp.array(dtype=vec),
    ):
        idx = wp.tid()
        m = grid_m[idx]
        v = vec()
        if m > min_mass and grid_lock[idx] <= scalar(0.0):
            v = grid_mv[idx] / m + dt * gravity
            # Node coordinates only for nodes with mass (integer division is costly on CPU
            # and most nodes are empty).
            local = idx % (res * res)
            i = local // res
            j = local % res
            # Frictionless walls: drop the velocity component pointing out of the domain.
            if i < bound and v[0] < scalar(0.0):
                v = vec(scalar(0.0), v[1])
            if i > res - bound and v[0] > scalar(0.0):
                v = vec(scalar(0.0), v[1])
            if j > res - bound and v[1] > scalar(0.0):
                v = vec(v[0], scalar(0.0))
            # Ground plane with Coulomb friction.
            if scalar(j) * dx < ground_height and v[1] < scalar(0.0):
                vn = v[1]
                vt = wp.abs(v[0])
                if sticky != 0 or vt <= -friction * vn:
                    v = vec()
                else:
                    v = vec(v[0] * (scalar(1.0) + friction * vn / vt), scalar(0.0))
        grid_v[idx] = v

    @wp.kernel(module="unique")
    def g2p(
        x: wp.array(dtype=vec),
        grid_v: wp.array(dtype=vec),
        fixed: wp.array(dtype=wp.int32),
        scene: wp.array(dtype=wp.int32),
        res: int,
        dx: scalar,
        dt: scalar,
        err_offset: int,
        x_out: wp.array(dtype=vec),
        v_out: wp.array(dtype=vec),
        C_out: wp.array(dtype=mat),
        err: wp.array(dtype=wp.int32),
    ):
        p = wp.tid()
        inv_dx = scalar(1.0) / dx
        xp = x[p] * inv_dx
        if not stencil_on_grid(xp, res):
            x_out[p] = x[p]  # reported by p2g, which saw the same position
            return
        bx = int(xp[0] - scalar(0.5))
        by = int(xp[1] - scalar(0.5))
        fx = xp - vec(scalar(bx), scalar(by))
        W = stencil_weights(fx)
        # C = (4/dx^2) sum w v_i (o - fx)^T dx = (4/dx) [sum w v_i o^T - v fx^T]: accumulate
        # the two columns of sum w v_i o^T row by row instead of an outer product per node.
        row0 = scene[p] * res * res + bx * res + by
        new_v = vec()
        col_i = vec()
        col_j = vec()
        oi = scalar(0.0)  # the stencil offsets as floats, counted up (no int->float casts)
        for i in range(3):
            acc = vec()
            acc_j = vec()
            oj = scalar(0.0)
            for j in range(3):
                wgv = W[j, 1] * grid_v[row0 + i * res + j]
                acc += wgv
                acc_j += oj * wgv
                oj = oj + scalar(1.0)
            wx = W[i, 0]
            new_v += wx * acc
            col_i += (oi * wx) * acc
            col_j += wx * acc_j
            oi = oi + scalar(1.0)
        new_C = (scalar(4.0) * inv_dx) * (wp.matrix_from_cols(col_i, col_j) - wp.outer(new_v, fx))
        if fixed[p] != 0:
            x_out[p] = x[p]
            v_out[p] = vec()
            C_out[p] = mat()
            return
        xn = x[p] + dt * new_v
        s = (
            xn[0]
            + xn[1]
            + new_v[0]
            + new_v[1]
            + new_C[0, 0]
            + new_C[0, 1]
            + new_C[1, 0]
            + new_C[1, 1]
        )
        if not wp.isfinite(s):
            wp.atomic_min(err, 1, err_offset + p)
        x_out[p] = xn
        v_out[p] = new_v
        C_out[p] = new_C

    return SimpleNamespace(p2g=p2g, grid_update=grid_update, g2p=g2p, vec=vec, mat=mat)
