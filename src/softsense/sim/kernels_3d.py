"""MLS-MPM kernels for 3D scenes (APIC transfer, quadratic B-splines).

Same design and equations as ``kernels_2d.py`` (see ``docs/physics.md``) with a 27-node
stencil. The polar rotation of the fixed-corotated model uses a fixed number of Newton
iterations ``R <- (R + R^-T) / 2`` rather than an SVD: the SVD's derivative is singular at
repeated singular values, which is exactly the rest state (F = I), whereas the unrolled
iteration is smooth and converges quadratically for the stretches soft robots see.
"""

import functools
from types import SimpleNamespace

import warp as wp

from .kernels_common import common_funcs
from .types import mat_type, vec_type

#: Newton iterations of the polar decomposition; a stretch of 5x converges to 1e-7 in 6.
POLAR_ITERATIONS = 6


@functools.cache
def kernels_3d(scalar) -> SimpleNamespace:
    """The 3D step kernels (``p2g``, ``grid_update``, ``g2p``) for ``scalar``."""
    vec = vec_type(3, scalar)
    mat = mat_type(3, scalar)

    @wp.func
    def polar_rotation(Fn: mat) -> mat:
        R = Fn
        for _ in range(POLAR_ITERATIONS):
            R = scalar(0.5) * (R + wp.transpose(wp.inverse(R)))
        return R

    common = common_funcs(3, scalar, polar_rotation)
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
        bz = int(xp[2] - scalar(0.5))
        fx = xp - vec(scalar(bx), scalar(by), scalar(bz))
        W = stencil_weights(fx)

        ident = wp.identity(n=3, dtype=scalar)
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
        # Node value m v + A (o - fx) dx, written as q + i a0 + j a1 + k a2 so the 27-node
        # loop costs three adds per node instead of a matrix-vector product.
        q = m * v[p] - affine * (fx * dx)
        a0 = vec(affine[0, 0], affine[1, 0], affine[2, 0]) * dx
        a1 = vec(affine[0, 1], affine[1, 1], affine[2, 1]) * dx
        a2 = vec(affine[0, 2], affine[1, 2], affine[2, 2]) * dx
        node0 = scene[p] * res * res * res + (bx * res + by) * res + bz
        qi = q
        for i in range(3):
            qj = qi
            for j in range(3):
                val = qj
                for k in range(3):
                    weight = W[i, 0] * W[j, 1] * W[k, 2]
                    idx = node0 + (i * res + j) * res + k
                    wp.atomic_add(grid_mv, idx, weight * val)
                    wp.atomic_add(grid_m, idx, weight * m)
                    if is_fixed:
                        wp.atomic_add(grid_lock, idx, weight)
                    val = val + a2
                qj = qj + a1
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
            local = idx % (res * res * res)
            i = local // (res * res)
            j = (local // res) % res
            k = local % res
            # Frictionless walls: drop the velocity component pointing out of the domain.
            if i < bound and v[0] < scalar(0.0):
                v = vec(scalar(0.0), v[1], v[2])
            if i > res - bound and v[0] > scalar(0.0):
                v = vec(scalar(0.0), v[1], v[2])
            if j > res - bound and v[1] > scalar(0.0):
                v = vec(v[0], scalar(0.0), v[2])
            if k < bound and v[2] < scalar(0.0):
                v = vec(v[0], v[1], scalar(0.0))
            if k > res - bound and v[2] > scalar(0.0):
                v = vec(v[0], v[1], scalar(0.0))
            # Ground plane with Coulomb friction.
            if scalar(j) * dx < ground_height and v[1] < scalar(0.0):
                vn = v[1]
                # The tiny floor keeps the adjoint of sqrt finite where the node is at rest
                # (v_t = 0 exactly, e.g. a body standing on the ground): d sqrt / dx at 0 is inf.
                vt = wp.sqrt(v[0] * v[0] + v[2] * v[2] + scalar(1e-30))
                if sticky != 0 or vt <= -friction * vn:
                    v = vec()
                else:
                    s = scalar(1.0) + friction * vn / vt
                    v = vec(v[0] * s, scalar(0.0), v[2] * s)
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
        bz = int(xp[2] - scalar(0.5))
        fx = xp - vec(scalar(bx), scalar(by), scalar(bz))
        W = stencil_weights(fx)
        # C = (4/dx) [sum w v_i o^T - v fx^T] with the columns of sum w v_i o^T accumulated
        # axis by axis (offsets counted up as floats: no int->float casts in the loop).
        node0 = scene[p] * res * res * res + (bx * res + by) * res + bz
        new_v = vec()
        col_i = vec()
        col_j = vec()
        col_k = vec()
        oi = scalar(0.0)
        for i in range(3):
            acc_i = vec()
            acc_ij = vec()
            acc_ik = vec()
            oj = scalar(0.0)
            for j in range(3):
                acc = vec()
                acc_k = vec()
                ok = scalar(0.0)
                for k in range(3):
                    wgv = W[k, 2] * grid_v[node0 + (i * res + j) * res + k]
                    acc += wgv
                    acc_k += ok * wgv
                    ok = ok + scalar(1.0)
                wy = W[j, 1]
                acc_i += wy * acc
                acc_ij += (oj * wy) * acc
                acc_ik += wy * acc_k
                oj = oj + scalar(1.0)
            wx = W[i, 0]
            new_v += wx * acc_i
            col_i += (oi * wx) * acc_i
            col_j += wx * acc_ij
            col_k += wx * acc_ik
            oi = oi + scalar(1.0)
        new_C = (scalar(4.0) * inv_dx) * (
            wp.matrix_from_cols(col_i, col_j, col_k) - wp.outer(new_v, fx)
        )
        if fixed[p] != 0:
            x_out[p] = x[p]
            v_out[p] = vec()
            C_out[p] = mat()
            return
        xn = x[p] + dt * new_v
        s = xn[0] + xn[1] + xn[2] + new_v[0] + new_v[1] + new_v[2] + wp.trace(new_C)
        if not wp.isfinite(s):
            wp.atomic_min(err, 1, err_offset + p)
        x_out[p] = xn
        v_out[p] = new_v
        C_out[p] = new_C

    return SimpleNamespace(p2g=p2g, grid_update=grid_update, g2p=g2p, vec=vec, mat=mat)
