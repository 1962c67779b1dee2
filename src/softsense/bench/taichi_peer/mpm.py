"""The Taichi kernels of the peer: MLS-MPM fields and the P2G / grid / G2P step for one scene.

Written from ``docs/physics.md`` (MLS-MPM, Hu et al. 2018, fixed-corotated material with the
ChainQueen / DiffTaichi active fiber stress); it shares no code with the Warp simulator. Only
material 0 (fixed-corotated) is implemented, with per-particle Young's modulus and Poisson ratio.
"""

import functools

import numpy as np

from .scene import PeerScene

# Number of Newton iterations of the 3D polar decomposition ``R <- (R + R^-T) / 2``.
_POLAR_ITERS = 6
# Floor under |v_t|^2 before the square root in the ground friction (keeps the adjoint of the
# square root finite when v_t = 0; such nodes always take the "stick" branch anyway).
_TINY_VT2 = 1e-30
# Floor under the node mass in the (discarded) division on empty grid nodes (kg).
_TINY_MASS = 1e-37
# Sentinel of the "no out-of-domain particle seen" error code.
_NO_ERROR = np.iinfo(np.int64).max


@functools.lru_cache(maxsize=1)
def sim_class() -> type:
    """Build (once) the data-oriented Taichi simulator class.

    The class is created inside a function so that Taichi is only imported when a peer run is
    actually requested. Construct it as ``sim_class()(scene, n_slots, needs_grad)`` with a
    `PeerScene` prepared for the number of steps to run.
    """
    import taichi as ti

    @ti.data_oriented
    class _MPM:
        """MLS-MPM state, grid and kernels for one scene.

        Scene constants (dimension, grid resolution, dx, dt, gravity, boundary settings) are Python
        attributes, so Taichi compiles them into the kernels as constants.

        Fields (P particles, d = dim, S = number of state slots, T = actuation steps, G groups):
            x, v: (S, P) d-vectors, positions (m) and velocities (m/s).
            C: (S, P) d x d affine velocity (1/s).  F: (S, P) d x d deformation gradient.
            mass (kg), vol (m^d), E (Pa), nu, group (-1 passive), fixed (clamped flag): (P,).
            fiber: (P,) unit d-vectors in material space.
            actuation: (T, G) dimensionless, scaled by ``actuation_strength`` (Pa).
            grid_mv (kg m/s), grid_m (kg), grid_lock, grid_v (m/s): (res,) * d.
            loss: () scalar, sum of all final position components (backward runs only).
        """

        def __init__(self, sc: PeerScene, n_slots: int, needs_grad: bool):
            dim = sc.dim
            n = sc.n_particles
            self.dim = dim
            self.needs_grad = needs_grad
            self.n_particles = n
            self.n_slots = n_slots
            self.res = sc.res
            self.dx = sc.dx
            self.inv_dx = sc.inv_dx
            self.dt = sc.dt
            self.bound = sc.bound
            self.low_wall = sc.low_wall
            self.ground_height = sc.ground_height
            self.sticky = sc.sticky
            self.mu_f = sc.mu_f
            self.act_strength = sc.act_strength
            self.min_mass = sc.min_mass
            self.gravity = ti.Vector(list(sc.gravity), dt=ti.f32)
            self.tangent_mask = ti.Vector(list(sc.tangent_mask), dt=ti.f32)

            f32 = ti.f32
            shape_s = (n_slots, n)
            self.x = ti.Vector.field(dim, f32, shape=shape_s, needs_grad=needs_grad)
            self.v = ti.Vector.field(dim, f32, shape=shape_s, needs_grad=needs_grad)
            self.C = ti.Matrix.field(dim, dim, f32, shape=shape_s, needs_grad=needs_grad)
            self.F = ti.Matrix.field(dim, dim, f32, shape=shape_s, needs_grad=needs_grad)
            self.x0 = ti.Vector.field(dim, f32, shape=n)
            self.v0 = ti.Vector.field(dim, f32, shape=n)
            self.mass = ti.field(f32, shape=n)
            self.vol = ti.field(f32, shape=n)
            self.E = ti.field(f32, shape=n)
            self.nu = ti.field(f32, shape=n)
            self.group = ti.field(ti.i32, shape=n)
            self.fixed = ti.field(ti.i32, shape=n)
            self.fiber = ti.Vector.field(dim, f32, shape=n)
            self.actuation = ti.field(f32, shape=sc.actuation.shape, needs_grad=needs_grad)
            grid_shape = (self.res,) * dim
            self.grid_mv = ti.Vector.field(dim, f32, shape=grid_shape, needs_grad=needs_grad)
            self.grid_m = ti.field(f32, shape=grid_shape, needs_grad=needs_grad)
            self.grid_lock = ti.field(f32, shape=grid_shape)
            self.grid_v = ti.Vector.field(dim, f32, shape=grid_shape, needs_grad=needs_grad)
            self.loss = ti.field(f32, shape=(), needs_grad=needs_grad)
            # First out-of-domain event, encoded as step * P + particle (_NO_ERROR if none).
            self.err_code = ti.field(ti.i64, shape=())

            self.x0.from_numpy(sc.x)
            self.v0.from_numpy(sc.v)
            self.mass.from_numpy(sc.mass)
            self.vol.from_numpy(sc.vol)
            self.E.from_numpy(sc.E)
            self.nu.from_numpy(sc.nu)
            self.group.from_numpy(sc.group)
            self.fixed.from_numpy(sc.fixed)
            self.fiber.from_numpy(sc.fiber)
            self.actuation.from_numpy(sc.actuation)

        # ------------------------------------------------------------------ kernels

        @ti.kernel
        def load_initial(self):
            """Slot 0 <- initial state: x0, v0, C = 0, F = I. Clears the error code."""
            for p in range(self.n_particles):
                self.x[0, p] = self.x0[p]
                self.v[0, p] = self.v0[p]
                self.C[0, p] = ti.Matrix.zero(ti.f32, self.dim, self.dim)
                self.F[0, p] = ti.Matrix.identity(ti.f32, self.dim)
            self.err_code[None] = ti.i64(_NO_ERROR)

        @ti.kernel
        def clear_grid(self):
            """Zero the grid accumulators (and their adjoints, used by the checkpointed grad)."""
            for gi in ti.grouped(self.grid_m):
                self.grid_mv[gi] = ti.Vector.zero(ti.f32, self.dim)
                self.grid_m[gi] = 0.0
                self.grid_lock[gi] = 0.0
            if ti.static(self.needs_grad):
                for gi in ti.grouped(self.grid_m):
                    self.grid_mv.grad[gi] = ti.Vector.zero(ti.f32, self.dim)
                    self.grid_m.grad[gi] = 0.0
                    self.grid_v.grad[gi] = ti.Vector.zero(ti.f32, self.dim)

        @ti.func
        def stencil(self, xp):
            """Quadratic B-spline stencil of position ``xp`` (m).

            Returns (base, fx, w, inside): the lower node index (int d-vector), the offset
            ``x / dx - base`` in cells, the three per-axis weight vectors and whether the 3^d
            stencil lies on the grid (``0 <= base <= res - 3`` on every axis).
            """
            Xg = xp * self.inv_dx
            base = ti.cast(ti.floor(Xg - 0.5), ti.i32)
            fx = Xg - ti.cast(base, ti.f32)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
            inside = 1
            for d in ti.static(range(self.dim)):
                if base[d] < 0 or base[d] > self.res - 3:
                    inside = 0
            return base, fx, w, inside

        @ti.func
        def node_weight(self, w: ti.template(), fx, off: ti.template()):
            """Weight of the stencil node ``base + off`` (the product of the per-axis weights
            ``w``) and its offset ``dpos = (off - fx) dx`` (m) from the particle.

            ``off`` is a compile-time offset in ``{0, 1, 2}^d`` (a ``ti.static`` loop variable).
            """
            dpos = (ti.cast(off, ti.f32) - fx) * self.dx
            weight = 1.0
            for d in ti.static(range(self.dim)):
                weight *= w[off[d]][d]
            return weight, dpos

        @ti.func
        def rotation(self, Fp):
            """Rotation R of the polar decomposition F = R S.

            2D: closed form through atan2. 3D: ``_POLAR_ITERS`` Newton steps
            ``R <- (R + R^-T) / 2`` starting from R = F.
            """
            R = Fp
            if ti.static(self.dim == 2):
                theta = ti.atan2(Fp[1, 0] - Fp[0, 1], Fp[0, 0] + Fp[1, 1])
                c = ti.cos(theta)
                s = ti.sin(theta)
                R = ti.Matrix([[c, -s], [s, c]], dt=ti.f32)
            else:
                for _ in ti.static(range(_POLAR_ITERS)):
                    R = 0.5 * (R + R.inverse().transpose())
            return R

        @ti.kernel
        def p2g(self, src: ti.i32, dst: ti.i32, t: ti.i32):
            """Particle-to-grid transfer of step ``t``: reads slot ``src``, writes F to ``dst``.

            F' = (I + dt C) F (clamped particles keep F); Kirchhoff stress of fixed-corotated
            elasticity plus the active fiber stress; scatters momentum, mass and the lock weight.
            """
            dim = ti.static(self.dim)
            dt = ti.static(self.dt)
            dx = ti.static(self.dx)
            for p in range(self.n_particles):
                ident = ti.Matrix.identity(ti.f32, dim)
                xp = self.x[src, p]
                base, fx, w, inside = self.stencil(xp)
                clamped = self.fixed[p] != 0
                # keep = 0 turns (I + dt C) F into exactly I F = F for clamped particles.
                keep = ti.select(clamped, 0.0, 1.0)
                Fp = (ident + dt * (keep * self.C[src, p])) @ self.F[src, p]
                self.F[dst, p] = Fp
                J = Fp.determinant()
                R = self.rotation(Fp)
                E = self.E[p]
                nu = self.nu[p]
                mu = E / (2.0 * (1.0 + nu))
                lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
                tau = 2.0 * mu * (Fp - R) @ Fp.transpose() + ident * (lam * (J - 1.0) * J)
                g = self.group[p]
                if g >= 0:
                    a = self.actuation[t, g] * self.act_strength
                    fd = Fp @ self.fiber[p]
                    tau += a * fd.outer_product(fd)
                m = self.mass[p]
                A = (-dt * self.vol[p] * 4.0 / (dx * dx)) * tau + m * self.C[src, p]
                mv = m * self.v[src, p]
                if inside:
                    for off in ti.static(ti.grouped(ti.ndrange(*([3] * dim)))):
                        weight, dpos = self.node_weight(w, fx, off)
                        node = base + off
                        self.grid_mv[node] += weight * (mv + A @ dpos)
                        self.grid_m[node] += weight * m
                        if clamped:
                            self.grid_lock[node] += weight
                else:
                    ti.atomic_min(self.err_code[None], ti.cast(t, ti.i64) * self.n_particles + p)

        @ti.kernel
        def grid_op(self):
            """Grid update: momentum -> velocity + gravity, locks, walls, ground friction.

            Boundary convention (that of ``softsense.sim`` and DiffTaichi): a wall zeroes the
            outward velocity component on nodes ``i < bound`` of the low faces and
            ``i > res - bound`` of the high faces; the floor (low face of axis 1) has no wall, it
            is the ground plane ``y = ground_height`` with Coulomb friction.

            Written with ``ti.select`` instead of mutating a local vector inside branches, which
            keeps the reverse-mode kernel simple (no loads of not-yet-stored locals).
            """
            dim = ti.static(self.dim)
            dt = ti.static(self.dt)
            res = ti.static(self.res)
            bound = ti.static(self.bound)
            mu_f = ti.static(self.mu_f)
            for gi in ti.grouped(self.grid_m):
                zero = ti.Vector.zero(ti.f32, dim)
                m = self.grid_m[gi]
                # v = mv / m + dt g on nodes with mass; 0 on empty or locked nodes. The max()
                # only guards the untaken division on empty nodes.
                free = m > ti.static(self.min_mass) and self.grid_lock[gi] <= 0.0
                v_mass = self.grid_mv[gi] / ti.max(m, _TINY_MASS) + dt * self.gravity
                v_node = ti.select(free, v_mass, zero)
                # Frictionless walls: no outward velocity on nodes i < bound (low faces except the
                # floor, which is the ground plane below) and i > res - bound (high faces).
                v_wall = ti.Vector(
                    [
                        ti.select(
                            (gi[d] < ti.static(self.low_wall[d]) and v_node[d] < 0.0)
                            or (gi[d] > res - bound and v_node[d] > 0.0),
                            0.0,
                            v_node[d],
                        )
                        for d in ti.static(range(dim))
                    ]
                )
                # Ground plane y = ground_height (axis 1 up) with Coulomb friction.
                vn = v_wall[1]
                below = ti.cast(gi[1], ti.f32) * self.dx < self.ground_height and vn < 0.0
                vt = v_wall * self.tangent_mask
                vt_norm = ti.sqrt(ti.max(vt.dot(vt), _TINY_VT2))
                stick = ti.static(self.sticky) or vt_norm <= -mu_f * vn
                v_ground = ti.select(stick, zero, vt * (1.0 + mu_f * vn / vt_norm))
                self.grid_v[gi] = ti.select(below, v_ground, v_wall)

        @ti.kernel
        def g2p(self, src: ti.i32, dst: ti.i32):
            """Grid-to-particle transfer: gathers v and C, advects x (slot src -> slot dst)."""
            dim = ti.static(self.dim)
            dt = ti.static(self.dt)
            dx = ti.static(self.dx)
            for p in range(self.n_particles):
                xp = self.x[src, p]
                base, fx, w, inside = self.stencil(xp)
                new_v = ti.Vector.zero(ti.f32, dim)
                new_C = ti.Matrix.zero(ti.f32, dim, dim)
                if inside:
                    for off in ti.static(ti.grouped(ti.ndrange(*([3] * dim)))):
                        weight, dpos = self.node_weight(w, fx, off)
                        gv = self.grid_v[base + off]
                        new_v += weight * gv
                        new_C += weight * gv.outer_product(dpos)
                new_C = (4.0 / (dx * dx)) * new_C
                if self.fixed[p] != 0 or not inside:
                    self.x[dst, p] = xp
                    self.v[dst, p] = ti.Vector.zero(ti.f32, dim)
                    self.C[dst, p] = ti.Matrix.zero(ti.f32, dim, dim)
                else:
                    self.v[dst, p] = new_v
                    self.C[dst, p] = new_C
                    self.x[dst, p] = xp + dt * new_v

        @ti.kernel
        def compute_loss(self, s: ti.i32):
            """loss = sum over particles and axes of x[s] (m)."""
            for p in range(self.n_particles):
                self.loss[None] += self.x[s, p].sum()

        # ------------------------------------------------------------------ host side

        def substep(self, src: int, dst: int, t: int) -> None:
            """One MLS-MPM step from slot ``src`` to slot ``dst`` using actuation row ``t``."""
            self.clear_grid()
            self.p2g(src, dst, t)
            self.grid_op()
            self.g2p(src, dst)

        def check_domain(self) -> None:
            """Raise ParticleOutOfDomainError if any stencil left the grid during the run."""
            code = int(self.err_code[None])
            if code == _NO_ERROR:
                return
            step, particle = divmod(code, self.n_particles)
            msg = f"particle {particle} left the grid at step {step} (taichi peer)"
            try:
                from softsense.sim.errors import ParticleOutOfDomainError
            except ImportError:  # pragma: no cover - package layout changed
                raise RuntimeError(msg) from None
            raise ParticleOutOfDomainError(msg, step=step, particle=particle)

    return _MPM
