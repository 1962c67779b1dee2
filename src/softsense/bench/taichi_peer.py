"""Independent Taichi implementation of the softsense MLS-MPM step, used as a speed peer.

The benchmark runs the same scene through ``softsense.sim`` (Warp) and through this module and
compares particle-steps per second. The equations are the ones specified in ``docs/physics.md``
(MLS-MPM, Hu et al. 2018, with the fixed-corotated material and the ChainQueen / DiffTaichi
active fiber stress); this file is written from that specification and shares no code with the
Warp simulator. Everything is float32 so that final positions agree with ``softsense.sim`` to
float32 round-off over a few steps.

Only material 0 (fixed-corotated) is implemented, with per-particle Young's modulus and Poisson
ratio. A single scene is simulated per call (actuation has shape ``(steps, G)``).

Two layouts of the particle state are used:

* forward timing: two state slots ``(2, P)`` used as a ping-pong buffer;
* backward timing: one slot per step ``(steps + 1, P)`` (DiffTaichi ``diffmpm`` style), recorded
  with ``ti.ad.Tape``. The grid is shared by all steps, so the gradient of a step first recomputes
  that step's grid (checkpointing through ``ti.ad.grad_replaced``) and then runs the adjoint
  kernels in reverse order.

Taichi is imported lazily: importing this module never prints the Taichi banner or fails when
Taichi is missing; :func:`available` reports whether it can be used.
"""

import contextlib
import functools
import math
import os
import sys
import time
from typing import Any

import numpy as np

__all__ = ["available", "run_peer"]

# Number of Newton iterations of the 3D polar decomposition ``R <- (R + R^-T) / 2``.
_POLAR_ITERS = 6
# Floor under |v_t|^2 before the square root in the ground friction (keeps the adjoint of the
# square root finite when v_t = 0; such nodes always take the "stick" branch anyway).
_TINY_VT2 = 1e-30
# Floor under the node mass in the (discarded) division on empty grid nodes (kg).
_TINY_MASS = 1e-37
# Sentinel of the "no out-of-domain particle seen" error code.
_NO_ERROR = np.iinfo(np.int64).max


@contextlib.contextmanager
def _stdout_to_stderr():
    """Send file descriptor 1 to stderr: Taichi prints its banner on stdout at import and
    init, which would corrupt ``softsense bench sim --json``."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def available() -> bool:
    """Return True if ``import taichi`` works in this environment."""
    try:
        with _stdout_to_stderr():
            import taichi  # noqa: F401
    except (ImportError, OSError):  # pragma: no cover - depends on the environment
        return False
    return True


def _fresh_taichi() -> Any:
    """(Re-)initialise Taichi on the CPU with float32 defaults and return the module.

    Every :func:`run_peer` call starts from a reset runtime, so scenes of different dimension or
    size can be run one after the other in the same process without stale fields or kernels.
    """
    with _stdout_to_stderr():
        import taichi as ti

        ti.reset()  # no-op before the first ti.init; drops fields/kernels of a previous call
        ti.init(arch=ti.cpu, default_fp=ti.f32, default_ip=ti.i32, log_level=ti.WARN)
    return ti


@functools.lru_cache(maxsize=1)
def _sim_class() -> type:
    """Build (once) the data-oriented Taichi simulator class.

    The class is created inside a function so that Taichi is only imported when a peer run is
    actually requested.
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

        def __init__(self, scene: dict, n_slots: int, n_act_steps: int, needs_grad: bool):
            dim = int(scene["dim"])
            if dim not in (2, 3):
                raise ValueError(f"dim must be 2 or 3, got {dim}")
            x = np.ascontiguousarray(scene["x"], dtype=np.float32).reshape(-1, dim)
            n = x.shape[0]
            act = np.ascontiguousarray(scene["actuation"], dtype=np.float32)
            if act.ndim == 1:  # (steps,): a single group
                act = act[:, None]
            elif act.ndim == 3:  # (steps, scenes = 1, G)
                act = act.reshape(act.shape[0], -1)
            if act.shape[0] < n_act_steps:
                raise ValueError(f"actuation has {act.shape[0]} steps, {n_act_steps} are simulated")
            act = act[:n_act_steps]
            n_groups = max(int(act.shape[1]), 1)
            if act.shape[1] == 0:
                act = np.zeros((n_act_steps, 1), dtype=np.float32)
            group = np.ascontiguousarray(scene["group"], dtype=np.int32).reshape(n)
            if group.max(initial=-1) >= n_groups:
                raise ValueError("group index exceeds the number of actuation columns")

            friction = float(scene["friction"])
            self.dim = dim
            self.needs_grad = needs_grad
            self.n_particles = n
            self.n_slots = n_slots
            self.res = int(scene["res"])
            self.dx = float(scene["dx"])
            # 1 / dx rounded as float32 arithmetic would (positions are scaled by it, not divided).
            self.inv_dx = float(np.float32(1.0) / np.float32(self.dx))
            self.dt = float(scene["dt"])
            self.bound = int(scene.get("bound", 3))
            # Wall thickness (nodes) of each low face. Axis 1 (up) has no low wall: the floor is
            # the ground plane with Coulomb friction (as in softsense.sim; see grid_op).
            self.low_wall = tuple(0 if k == 1 else self.bound for k in range(dim))
            self.ground_height = float(scene["ground_height"])
            self.sticky = math.isinf(friction)
            self.mu_f = 0.0 if self.sticky else friction
            self.act_strength = float(scene["actuation_strength"])
            # Nodes lighter than this are empty (as in softsense.sim; docs/physics.md).
            self.min_mass = float(scene.get("min_node_mass", 1e-9 * float(np.min(scene["mass"]))))
            gravity = np.asarray(scene["gravity"], dtype=np.float64).reshape(dim)
            self.gravity = ti.Vector([float(g) for g in gravity], dt=ti.f32)
            # Keeps the tangential (non-vertical) velocity components at the ground.
            self.tangent_mask = ti.Vector([0.0 if k == 1 else 1.0 for k in range(dim)], dt=ti.f32)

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
            self.actuation = ti.field(f32, shape=(n_act_steps, n_groups), needs_grad=needs_grad)
            grid_shape = (self.res,) * dim
            self.grid_mv = ti.Vector.field(dim, f32, shape=grid_shape, needs_grad=needs_grad)
            self.grid_m = ti.field(f32, shape=grid_shape, needs_grad=needs_grad)
            self.grid_lock = ti.field(f32, shape=grid_shape)
            self.grid_v = ti.Vector.field(dim, f32, shape=grid_shape, needs_grad=needs_grad)
            self.loss = ti.field(f32, shape=(), needs_grad=needs_grad)
            # First out-of-domain event, encoded as step * P + particle (_NO_ERROR if none).
            self.err_code = ti.field(ti.i64, shape=())

            def vec(key: str) -> np.ndarray:
                return np.ascontiguousarray(scene[key], dtype=np.float32).reshape(n, dim)

            def scal(key: str) -> np.ndarray:
                return np.ascontiguousarray(scene[key], dtype=np.float32).reshape(n)

            self.x0.from_numpy(x)
            self.v0.from_numpy(vec("v"))
            self.mass.from_numpy(scal("mass"))
            self.vol.from_numpy(scal("vol"))
            self.E.from_numpy(scal("E"))
            self.nu.from_numpy(scal("nu"))
            self.group.from_numpy(group)
            self.fixed.from_numpy(np.ascontiguousarray(scene["fixed"], dtype=np.int32).reshape(n))
            self.fiber.from_numpy(vec("fiber"))
            self.actuation.from_numpy(act)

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
                        dpos = (ti.cast(off, ti.f32) - fx) * dx
                        weight = 1.0
                        for d in ti.static(range(dim)):
                            weight *= w[off[d]][d]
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
                        dpos = (ti.cast(off, ti.f32) - fx) * dx
                        weight = 1.0
                        for d in ti.static(range(dim)):
                            weight *= w[off[d]][d]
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


def _sync() -> None:
    import taichi as ti

    ti.sync()


def _time_forward(sim: Any, steps: int, repeats: int) -> tuple[float, np.ndarray]:
    """Best wall time (s) of ``steps`` ping-pong forward steps, and the final positions (P, d)."""
    best = math.inf
    for it in range(repeats + 1):  # iteration 0 is the untimed warm-up (compilation)
        sim.load_initial()
        _sync()
        t0 = time.perf_counter()
        for s in range(steps):
            sim.substep(s % 2, (s + 1) % 2, s)
        _sync()
        elapsed = time.perf_counter() - t0
        if it > 0:
            best = min(best, elapsed)
    sim.check_domain()
    return best, sim.x.to_numpy()[steps % 2]


def _time_backward(sim: Any, steps: int, repeats: int) -> float:
    """Best wall time (s) of a taped forward pass over ``steps`` steps plus its backward pass.

    Gradients of ``loss = sum(x[steps])`` land in ``sim.v.grad[0]`` (initial velocity) and
    ``sim.actuation.grad`` (per-step per-group actuation).
    """
    import taichi as ti

    @ti.ad.grad_replaced
    def advance(s: int) -> None:
        sim.substep(s, s + 1, s)

    @ti.ad.grad_for(advance)
    def advance_grad(s: int) -> None:
        # The grid is shared between steps: recompute this step's grid, then run the adjoints.
        sim.clear_grid()
        sim.p2g(s, s + 1, s)
        sim.grid_op()
        sim.g2p.grad(s, s + 1)
        sim.grid_op.grad()
        sim.p2g.grad(s, s + 1, s)

    best = math.inf
    for it in range(repeats + 1):  # iteration 0 is the untimed warm-up (compilation)
        sim.load_initial()
        _sync()
        t0 = time.perf_counter()
        with ti.ad.Tape(loss=sim.loss):
            for s in range(steps):
                advance(s)
            sim.compute_loss(steps)
        _sync()
        elapsed = time.perf_counter() - t0
        if it > 0:
            best = min(best, elapsed)
    sim.check_domain()
    return best


def run_peer(scene: dict, steps: int, backward: bool, repeats: int = 3) -> dict:
    """Run the scene with the Taichi MLS-MPM peer and time it.

    Args:
        scene: numpy arrays / Python scalars (P particles, d = dim, G actuator groups):
            ``dim`` (2 | 3), ``res`` (grid nodes per axis), ``dx`` (m), ``dt`` (s),
            ``gravity`` (d,) m/s^2, ``bound`` (nodes, default 3), ``ground_height`` (m),
            ``friction`` (Coulomb mu_f, ``inf`` = sticky), ``x`` (P, d) m, ``v`` (P, d) m/s,
            ``mass`` (P,) kg, ``vol`` (P,) m^d, ``E`` (P,) Pa, ``nu`` (P,), ``group`` (P,) int
            (-1 passive), ``fiber`` (P, d) unit vectors, ``fixed`` (P,) int clamped flag,
            ``actuation`` (steps, G) dimensionless, ``actuation_strength`` (Pa).
        steps: number of forward steps.
        backward: also time a taped forward + backward pass.
        repeats: timed repetitions (best is kept), after one untimed warm-up.

    Returns:
        dict with ``forward_pps`` (particle-steps per second, forward only), ``backward_pps``
        (particle-steps per second of forward-with-tape + backward, None if not requested),
        ``final_x`` ((P, d) float32 positions after ``steps`` steps from the initial state),
        ``taichi_version`` and ``arch`` (``"cpu"``).

    Raises:
        softsense.sim.errors.ParticleOutOfDomainError: a particle's stencil left the grid.
    """
    if steps < 1:
        raise ValueError("steps must be >= 1")
    repeats = max(int(repeats), 1)
    ti = _fresh_taichi()
    cls = _sim_class()
    n = int(np.asarray(scene["x"]).reshape(-1, int(scene["dim"])).shape[0])

    fwd = cls(scene, n_slots=2, n_act_steps=steps, needs_grad=False)
    fwd_s, final_x = _time_forward(fwd, steps, repeats)
    result: dict = {
        "forward_pps": n * steps / fwd_s,
        "backward_pps": None,
        "final_x": np.array(final_x, dtype=np.float32),
        "taichi_version": ".".join(str(k) for k in ti.__version__),
        "arch": "cpu",
    }
    del fwd
    if backward:
        bwd = cls(scene, n_slots=steps + 1, n_act_steps=steps, needs_grad=True)
        bwd_s = _time_backward(bwd, steps, repeats)
        result["backward_pps"] = n * steps / bwd_s
    return result


# ---------------------------------------------------------------------- smoke run


def _block_scene_2d(steps: int) -> dict:
    """80 x 80 block (6400 particles) on a 128^2 grid, 4 actuator groups by quadrant."""
    res = 128
    dx = 1.0 / res
    spacing = dx / 2
    side = 80
    ii, jj = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    x = np.stack(
        [0.34 + (ii.ravel() + 0.5) * spacing, 0.05 + (jj.ravel() + 0.5) * spacing], axis=1
    ).astype(np.float32)
    n = x.shape[0]
    vol = np.full(n, spacing**2, dtype=np.float32)
    centre = x.mean(axis=0)
    group = ((x[:, 0] > centre[0]).astype(np.int32) + 2 * (x[:, 1] > centre[1])).astype(np.int32)
    t = np.arange(steps, dtype=np.float32)[:, None] * 1e-4
    phase = np.arange(4, dtype=np.float32)[None, :] * (np.pi / 2)
    actuation = (0.5 * np.sin(2 * np.pi * 5.0 * t + phase)).astype(np.float32)
    return {
        "dim": 2,
        "res": res,
        "dx": dx,
        "dt": 1e-4,
        "gravity": np.array([0.0, -9.8], dtype=np.float32),
        "bound": 3,
        "ground_height": 3 * dx,
        "friction": 0.5,
        "x": x,
        "v": np.zeros_like(x),
        "mass": (1000.0 * vol).astype(np.float32),
        "vol": vol,
        "E": np.full(n, 5e4, dtype=np.float32),
        "nu": np.full(n, 0.3, dtype=np.float32),
        "group": group,
        "fiber": np.tile(np.array([0.0, 1.0], dtype=np.float32), (n, 1)),
        "fixed": np.zeros(n, dtype=np.int32),
        "actuation": actuation,
        "actuation_strength": 2e4,
    }


def _box_scene_3d(steps: int) -> dict:
    """~30000-particle box (32 x 30 x 32 at dx/2 spacing) on a 64^3 grid, 4 groups."""
    res = 64
    dx = 1.0 / res
    spacing = dx / 2
    nx, ny, nz = 32, 30, 32
    ii, jj, kk = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    x = np.stack(
        [
            0.25 + (ii.ravel() + 0.5) * spacing,
            0.10 + (jj.ravel() + 0.5) * spacing,
            0.25 + (kk.ravel() + 0.5) * spacing,
        ],
        axis=1,
    ).astype(np.float32)
    n = x.shape[0]
    vol = np.full(n, spacing**3, dtype=np.float32)
    centre = x.mean(axis=0)
    group = ((x[:, 0] > centre[0]).astype(np.int32) + 2 * (x[:, 2] > centre[2])).astype(np.int32)
    t = np.arange(steps, dtype=np.float32)[:, None] * 1e-4
    phase = np.arange(4, dtype=np.float32)[None, :] * (np.pi / 2)
    actuation = (0.5 * np.sin(2 * np.pi * 5.0 * t + phase)).astype(np.float32)
    return {
        "dim": 3,
        "res": res,
        "dx": dx,
        "dt": 1e-4,
        "gravity": np.array([0.0, -9.8, 0.0], dtype=np.float32),
        "bound": 3,
        "ground_height": 3 * dx,
        "friction": 0.5,
        "x": x,
        "v": np.zeros_like(x),
        "mass": (1000.0 * vol).astype(np.float32),
        "vol": vol,
        "E": np.full(n, 5e4, dtype=np.float32),
        "nu": np.full(n, 0.3, dtype=np.float32),
        "group": group,
        "fiber": np.tile(np.array([0.0, 1.0, 0.0], dtype=np.float32), (n, 1)),
        "fixed": np.zeros(n, dtype=np.int32),
        "actuation": actuation,
        "actuation_strength": 2e4,
    }


if __name__ == "__main__":
    n_steps = 200
    if not available():
        raise SystemExit("taichi is not installed")
    for name, build in (("2D block", _block_scene_2d), ("3D box", _box_scene_3d)):
        sc = build(n_steps)
        out = run_peer(sc, steps=n_steps, backward=True, repeats=3)
        fx_ = out["final_x"]
        drop = float(sc["x"][:, 1].mean() - fx_[:, 1].mean())
        free_fall = 0.5 * 9.8 * (n_steps * sc["dt"]) ** 2
        # Symplectic Euler free fall after n steps: g dt^2 n (n + 1) / 2.
        discrete = 0.5 * 9.8 * sc["dt"] ** 2 * n_steps * (n_steps + 1)
        print(
            f"{name}: P={sc['x'].shape[0]} steps={n_steps} "
            f"forward_pps={out['forward_pps']:.3e} backward_pps={out['backward_pps']:.3e} "
            f"finite={bool(np.isfinite(fx_).all())} com_drop={drop:.3e} m "
            f"(free fall g t^2/2 = {free_fall:.3e} m, discrete {discrete:.4e} m) "
            f"taichi {out['taichi_version']}"
        )
