"""The MLS-MPM step kernels of 2D and 3D, written once (APIC transfer, quadratic B-splines).

`common_funcs(dim, scalar, rotation_minus_identity)` builds the Warp functions for one
dimension and precision (stress model, stencil weights, range and finiteness checks); the
dimension-specific polar rotation, as ``R - I`` (closed form in 2D, Newton iterations in 3D, see
``kernels_2d.py`` and ``kernels_3d.py``), is passed in. The deformation gradient is carried as
``H = F - I`` (see `softsense.sim.state`). `p2g_kernel`, `grid_update_kernel` and `g2p_kernel` build the
kernels; where 2D and 3D differ (the stencil base index, the 3^d-node loops, the walls and the
tangential friction) the branch is chosen at code-generation time with ``wp.static`` (the dead
branch is not compiled), so the loops stay inline in the kernel. The equations are written out
in ``docs/physics.md``. Warp generates the adjoints: no array is both read and written in one
launch, and every branch depends only on inputs.

Side effects (atomics into the grid and the error slots) are written in the kernels, never in a
``wp.func``: Warp replays a function call in the adjoint kernel, which would scatter twice.
"""

import functools
from types import SimpleNamespace

import warp as wp

from .types import mat_type, vec_type

#: Sentinel stored in the error slots when nothing went wrong.
NO_ERROR = 2**31 - 1


@functools.cache
def common_funcs(dim: int, scalar, rotation_minus_identity) -> SimpleNamespace:
    """Stress model, B-spline weights, stencil range and finiteness checks for ``dim``;
    ``rotation_minus_identity(H)`` is ``R - I`` for the polar rotation R of ``I + H``."""
    vec = vec_type(dim, scalar)
    mat = mat_type(dim, scalar)

    @wp.func
    def det_minus_one(H: mat) -> scalar:
        """``J - 1 = det(I + H) - 1`` from the displacement gradient H, without the cancellation
        of ``det F - 1``: tr H + det H in 2D, tr H + (tr(H)^2 - tr(H H)) / 2 + det H in 3D."""
        t = wp.trace(H)
        if wp.static(dim == 2):
            return t + wp.determinant(H)
        else:
            return t + scalar(0.5) * (t * t - wp.trace(H * H)) + wp.determinant(H)

    @wp.func
    def log1p(j: scalar) -> scalar:
        """``log(1 + j)``: its Taylor series to j^9 for |j| < 0.01 (truncation below 1e-19
        relative), so that a small volume change keeps its digits; ``log(1 + j)`` past it."""
        if wp.abs(j) < scalar(0.01):
            s = scalar(1.0) / scalar(9.0)
            s = scalar(1.0) / scalar(8.0) - j * s
            s = scalar(1.0) / scalar(7.0) - j * s
            s = scalar(1.0) / scalar(6.0) - j * s
            s = scalar(1.0) / scalar(5.0) - j * s
            s = scalar(1.0) / scalar(4.0) - j * s
            s = scalar(1.0) / scalar(3.0) - j * s
            s = scalar(0.5) - j * s
            s = scalar(1.0) - j * s
            return j * s
        return wp.log(scalar(1.0) + j)

    @wp.func
    def kirchhoff_stress(
        H: mat, E: scalar, nu: scalar, material: int, act: scalar, fiber: vec
    ) -> mat:
        """Elastic plus active Kirchhoff stress tau = P F^T (Pa) of the deformation gradient
        ``F = I + H``, from the displacement gradient ``H``.

        material 0: fixed-corotated, 1: neo-Hookean; ``act`` (Pa) contracts along F f. The
        terms that vanish at rest are formed from H so a small strain is not lost to rounding
        against the identity: F - R = H - (R - I), J - 1 = `det_minus_one`, F F^T - I =
        H + H^T + H H^T and log J = `log1p` (J - 1).
        """
        mu = E / (scalar(2.0) * (scalar(1.0) + nu))
        la = E * nu / ((scalar(1.0) + nu) * (scalar(1.0) - scalar(2.0) * nu))
        ident = wp.identity(n=dim, dtype=scalar)
        Fn = ident + H
        Jm1 = det_minus_one(H)
        tau = mat()
        if material == 0:
            Q = rotation_minus_identity(H)
            tau = (
                scalar(2.0) * mu * (H - Q) * wp.transpose(Fn)
                + la * Jm1 * (scalar(1.0) + Jm1) * ident
            )
        else:
            Ht = wp.transpose(H)
            tau = mu * (H + Ht + H * Ht) + la * log1p(Jm1) * ident
        f = fiber + H * fiber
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
        """True when every component of ``xp`` is finite."""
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


@functools.cache
def p2g_kernel(dim: int, scalar, rotation_minus_identity):
    """The particle-to-grid kernel for ``dim`` (2 or 3) and ``scalar``.

    Per particle: flag a stencil off the grid (error slot 0, or 1 when the position is not
    finite) and keep F; otherwise update F <- (I + dt C) F (clamped particles keep F), carried
    as H = F - I: H <- H + dt C (I + H), so a small increment is not rounded away against I;
    compute the Kirchhoff stress with the actuation of the particle's group and scatter mass and APIC
    momentum ``m v + A (o - fx) dx`` with ``A = -dt vol (4/dx^2) tau + m C`` to the 3^d nodes.
    A clamped particle adds its weight ``w`` to ``grid_lock`` and keeps F (``clamp_inside`` 0,
    clamp_nodes "touch"), or adds its mass weight ``w m`` and updates F like free material
    (``clamp_inside`` 1, "inside": it stays put but deforms with the free nodes it touches,
    so it still resists their motion).
    """
    vec = vec_type(dim, scalar)
    mat = mat_type(dim, scalar)
    common = common_funcs(dim, scalar, rotation_minus_identity)
    kirchhoff_stress = common.kirchhoff_stress
    stencil_weights = common.stencil_weights
    stencil_on_grid = common.stencil_on_grid
    all_finite = common.all_finite

    @wp.kernel(module="unique")
    def p2g(
        x: wp.array(dtype=vec),
        v: wp.array(dtype=vec),
        C: wp.array(dtype=mat),
        H: wp.array(dtype=mat),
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
        clamp_inside: int,
        H_out: wp.array(dtype=mat),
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
            H_out[p] = H[p]
            return
        bx = int(xp[0] - scalar(0.5))
        by = int(xp[1] - scalar(0.5))
        if wp.static(dim == 2):
            fx = xp - vec(scalar(bx), scalar(by))
        else:
            bz = int(xp[2] - scalar(0.5))
            fx = xp - vec(scalar(bx), scalar(by), scalar(bz))
        W = stencil_weights(fx)

        ident = wp.identity(n=dim, dtype=scalar)
        is_fixed = fixed[p] != 0
        Hn = H[p]
        if not is_fixed or clamp_inside != 0:
            Hn = H[p] + dt * (C[p] * (ident + H[p]))
        H_out[p] = Hn
        g = group[p]
        act = scalar(0.0)
        if g >= 0:
            act = actuation[scene[p], g] * act_strength
        tau = kirchhoff_stress(Hn, E[p], nu[p], material[p], act, fiber[p])
        m = mass[p]
        # Clamp weight per node: the B-spline weight (clamp_nodes "touch", only its sign is
        # used) or the clamped mass weight w m ("inside", compared with the node's mass).
        lock_scale = scalar(1.0)
        if clamp_inside != 0:
            lock_scale = m
        affine = (-dt * vol[p] * scalar(4.0) * inv_dx * inv_dx) * tau + m * C[p]
        # Node value m v + A (o - fx) dx, written as q + i a0 + j a1 (+ k a2) so the node loop
        # costs d adds per node instead of a matrix-vector product.
        q = m * v[p] - affine * (fx * dx)
        if wp.static(dim == 2):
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
                        wp.atomic_add(grid_lock, idx, weight * lock_scale)
                    val = val + a1
                qi = qi + a0
        else:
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
                            wp.atomic_add(grid_lock, idx, weight * lock_scale)
                        val = val + a2
                    qj = qj + a1
                qi = qi + a0

    return p2g


@functools.cache
def grid_update_kernel(dim: int, scalar):
    """The grid update for ``dim`` and ``scalar``: momentum to velocity plus gravity on nodes
    with mass (clamped and empty nodes get zero), frictionless walls ``bound`` cells thick on
    every side but the floor, and a ground plane with Coulomb friction (``sticky``: nodes below
    it stop).

    A node is clamped when ``lock > 0`` and ``lock >= lock_fraction * m``: ``lock_fraction``
    0 holds every node a clamped particle touches (``clamp_nodes="touch"``); 0.25 with the
    mass-weighted lock holds the nodes where clamped particles carry at least a quarter of the
    mass (``"inside"``)."""
    vec = vec_type(dim, scalar)

    @wp.kernel(module="unique")
    def grid_update(
        grid_mv: wp.array(dtype=vec),
        grid_m: wp.array(dtype=scalar),
        grid_lock: wp.array(dtype=scalar),
        lock_fraction: scalar,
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
        lock = grid_lock[idx]
        held = lock > scalar(0.0) and lock >= lock_fraction * m
        v = vec()
        if m > min_mass and not held:
            v = grid_mv[idx] / m + dt * gravity
            # Node coordinates only for nodes with mass (integer division is costly on CPU
            # and most nodes are empty). Frictionless walls: drop the velocity component
            # pointing out of the domain. Ground plane with Coulomb friction.
            if wp.static(dim == 2):
                local = idx % (res * res)
                i = local // res
                j = local % res
                if i < bound and v[0] < scalar(0.0):
                    v = vec(scalar(0.0), v[1])
                if i > res - bound and v[0] > scalar(0.0):
                    v = vec(scalar(0.0), v[1])
                if j > res - bound and v[1] > scalar(0.0):
                    v = vec(v[0], scalar(0.0))
                if scalar(j) * dx < ground_height and v[1] < scalar(0.0):
                    vn = v[1]
                    vt = wp.abs(v[0])
                    if sticky != 0 or vt <= -friction * vn:
                        v = vec()
                    else:
                        v = vec(v[0] * (scalar(1.0) + friction * vn / vt), scalar(0.0))
            else:
                local = idx % (res * res * res)
                i = local // (res * res)
                j = (local // res) % res
                k = local % res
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
                if scalar(j) * dx < ground_height and v[1] < scalar(0.0):
                    vn = v[1]
                    # The tiny floor keeps the adjoint of sqrt finite where the node is at
                    # rest (v_t = 0 exactly, e.g. a body standing on the ground): d sqrt / dx
                    # at 0 is inf.
                    vt = wp.sqrt(v[0] * v[0] + v[2] * v[2] + scalar(1e-30))
                    if sticky != 0 or vt <= -friction * vn:
                        v = vec()
                    else:
                        s = scalar(1.0) + friction * vn / vt
                        v = vec(v[0] * s, scalar(0.0), v[2] * s)
        grid_v[idx] = v

    return grid_update


@functools.cache
def g2p_kernel(dim: int, scalar, rotation_minus_identity):
    """The grid-to-particle kernel for ``dim`` and ``scalar``: APIC velocity and affine
    velocity C from the 3^d stencil nodes, then x <- x + dt v. A particle whose stencil is off
    the grid keeps x (P2G reported it); a clamped one keeps x with v = 0 and C = 0
    (``clamp_inside`` 0) or C from the grid (``clamp_inside`` 1, so its F follows the free
    nodes it touches); a non-finite
    x, v or C entry sets error slot 1 (one rule for 2D and 3D: the sum of the entries)."""
    vec = vec_type(dim, scalar)
    mat = mat_type(dim, scalar)
    common = common_funcs(dim, scalar, rotation_minus_identity)
    stencil_weights = common.stencil_weights
    stencil_on_grid = common.stencil_on_grid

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
        clamp_inside: int,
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
        # C = (4/dx^2) sum w v_i (o - fx)^T dx = (4/dx) [sum w v_i o^T - v fx^T]: accumulate
        # the columns of sum w v_i o^T axis by axis instead of an outer product per node; the
        # stencil offsets are floats counted up (no int->float casts in the loop).
        if wp.static(dim == 2):
            fx = xp - vec(scalar(bx), scalar(by))
            W = stencil_weights(fx)
            row0 = scene[p] * res * res + bx * res + by
            new_v = vec()
            col_i = vec()
            col_j = vec()
            oi = scalar(0.0)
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
            new_C = (scalar(4.0) * inv_dx) * (
                wp.matrix_from_cols(col_i, col_j) - wp.outer(new_v, fx)
            )
        else:
            bz = int(xp[2] - scalar(0.5))
            fx = xp - vec(scalar(bx), scalar(by), scalar(bz))
            W = stencil_weights(fx)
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
            if clamp_inside != 0:
                C_out[p] = new_C
            return
        xn = x[p] + dt * new_v
        # The one finiteness rule of G2P (2D and 3D): every entry of x, v and C is finite,
        # tested on their sum (x, then v, then C row by row), one isfinite per particle. The
        # sum is written out in the kernel: as a wp.func it cost 0.3 % more instructions per
        # forward + backward step (callgrind, bench_scene 2D), its adjoint call included.
        if wp.static(dim == 2):
            s = xn[0] + xn[1] + new_v[0] + new_v[1]
            s = s + new_C[0, 0] + new_C[0, 1] + new_C[1, 0] + new_C[1, 1]
        else:
            s = xn[0] + xn[1] + xn[2] + new_v[0] + new_v[1] + new_v[2]
            s = s + new_C[0, 0] + new_C[0, 1] + new_C[0, 2] + new_C[1, 0] + new_C[1, 1]
            s = s + new_C[1, 2] + new_C[2, 0] + new_C[2, 1] + new_C[2, 2]
        if not wp.isfinite(s):
            wp.atomic_min(err, 1, err_offset + p)
        x_out[p] = xn
        v_out[p] = new_v
        C_out[p] = new_C

    return g2p


def step_kernels(dim: int, scalar, rotation_minus_identity) -> SimpleNamespace:
    """The three kernels of one step (``p2g``, ``grid_update``, ``g2p``) and the ``vec`` and
    ``mat`` types for ``dim`` and ``scalar``, with the dimension's polar rotation (as
    ``R - I`` of ``I + H``)."""
    return SimpleNamespace(
        p2g=p2g_kernel(dim, scalar, rotation_minus_identity),
        grid_update=grid_update_kernel(dim, scalar),
        g2p=g2p_kernel(dim, scalar, rotation_minus_identity),
        vec=vec_type(dim, scalar),
        mat=mat_type(dim, scalar),
    )
