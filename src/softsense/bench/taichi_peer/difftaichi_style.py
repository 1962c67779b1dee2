"""The walker peer written the way DiffTaichi's ``diffmpm.py`` is written (2D, Taichi on the CPU).

What a DiffTaichi user runs, rebuilt from DiffTaichi's published structure and constants (see
`walker`), not from its code:

* one slot of particle state per step: ``x, v, C, F`` of shape ``(steps + 1, P)`` placed
  together on ``ti.root`` (``dense(steps + 1).dense(P)``, so one particle's x, v, C and F of a
  step sit side by side), with ``lazy_grad``; the grid ``grid_v_in, grid_m_in, grid_v_out``
  placed together on a dense 128^2 block and shared by all steps;
* per step ``advance(s)``: clear the grid, compute the actuation of step s from the controller
  (``compute_actuation``), P2G from slot s, the grid update, G2P into slot s + 1;
* the gradient through ``ti.ad.Tape(loss)`` around the whole rollout plus the loss (minus the
  mean x of the particles at the last step); ``advance`` is ``ti.ad.grad_replaced`` and its
  gradient first recomputes the step's grid (the grid is not stored per step), then runs the
  adjoints of G2P, the grid update, P2G and the actuation in reverse;
* DiffTaichi's physics: unit particle mass and volume, mu = lambda = E, the fixed-corotated
  stress ``2 mu (F - R) F^T + lambda (J - 1) J I`` (R from ``ti.polar_decompose``) plus the
  active stress ``F A F^T`` with ``A = diag(0, act_strength * actuation)``; walls that stop a
  node moving into them (both velocity components zeroed) and a ground three cells thick that
  stops every node moving into it (DiffTaichi zeroes the velocity before its Coulomb branch, so
  its ground is sticky; written here as sticky).

Left out: DiffTaichi's fluid particle type (the walker has none) and its GUI. Slots are
``steps + 1`` instead of DiffTaichi's fixed 2,048 (memory only; the per-step work is the same).

Taichi is imported when `walker_class` is first called.
"""

import functools
import math

import numpy as np

from .walker import DiffTaichi


@functools.lru_cache(maxsize=1)
def walker_class() -> type:
    """Build (once) the DiffTaichi-style walker simulator class; construct it as
    ``walker_class()(x, actuator, steps, weights, bias, constants)`` after `fresh_taichi`."""
    import taichi as ti

    real = ti.f32

    @ti.data_oriented
    class _Walker:
        """State, grid, controller and kernels of one walker rollout.

        Args:
            x: (P, 2) initial positions (unit square).
            actuator: (P,) int, -1 for passive particles, else the actuator index.
            steps: T, the number of steps of a rollout (T + 1 state slots).
            weights: (A, n_sin_waves) controller weights.  bias: (A,) controller biases.
            constants: `DiffTaichi` (its unit system); ``dt`` etc. may be overridden.

        Fields: ``x, v`` (T + 1, P) 2-vectors, ``C, F`` (T + 1, P) 2 x 2; ``actuation``
        (T, A); ``grid_v_in`` (momentum), ``grid_m_in`` (mass), ``grid_v_out`` (velocity):
        (n_grid, n_grid); ``loss`` and ``x_avg`` scalars/2-vector; all with gradients.
        """

        def __init__(
            self,
            x: np.ndarray,
            actuator: np.ndarray,
            steps: int,
            weights: np.ndarray,
            bias: np.ndarray,
            constants: DiffTaichi,
        ) -> None:
            c = constants
            self.n = n = int(len(x))
            self.steps = int(steps)
            self.n_act = int(np.asarray(weights).shape[0])
            self.n_waves = int(c.n_sin_waves)
            self.n_grid = int(c.n_grid)
            self.dx = 1.0 / c.n_grid
            self.inv_dx = float(c.n_grid)
            self.dt = float(c.dt)
            self.p_vol = float(c.p_vol)
            self.p_mass = float(c.p_mass)
            self.mu = float(c.E)
            self.la = float(c.E)
            self.gravity = float(c.gravity)
            self.act_strength = float(c.act_strength)
            self.bound = int(c.bound)
            self.omega = float(c.omega)

            def vec():
                return ti.Vector.field(2, dtype=real)

            def mat():
                return ti.Matrix.field(2, 2, dtype=real)

            self.x, self.v, self.C, self.F = vec(), vec(), mat(), mat()
            self.grid_v_in, self.grid_m_in, self.grid_v_out = vec(), ti.field(real), vec()
            self.actuation = ti.field(real)
            self.weights, self.bias = ti.field(real), ti.field(real)
            self.actuator_id = ti.field(ti.i32)
            self.loss, self.x_avg = ti.field(real), vec()

            ti.root.dense(ti.ij, (self.n_act, self.n_waves)).place(self.weights)
            ti.root.dense(ti.i, self.n_act).place(self.bias)
            ti.root.dense(ti.ij, (self.steps, self.n_act)).place(self.actuation)
            ti.root.dense(ti.i, n).place(self.actuator_id)
            ti.root.dense(ti.k, self.steps + 1).dense(ti.l, n).place(self.x, self.v, self.C, self.F)
            ti.root.dense(ti.ij, self.n_grid).place(self.grid_v_in, self.grid_m_in, self.grid_v_out)
            ti.root.place(self.loss, self.x_avg)
            ti.root.lazy_grad()

            self.actuator_id.from_numpy(np.asarray(actuator, np.int32))
            self.weights.from_numpy(np.asarray(weights, np.float32))
            self.bias.from_numpy(np.asarray(bias, np.float32))
            self.load_initial(np.ascontiguousarray(x, np.float32))

            @ti.ad.grad_replaced
            def advance(s: int) -> None:
                self.clear_grid()
                self.compute_actuation(s)
                self.p2g(s)
                self.grid_op()
                self.g2p(s)

            @ti.ad.grad_for(advance)
            def advance_grad(s: int) -> None:
                self.clear_grid()
                self.p2g(s)
                self.grid_op()
                self.g2p.grad(s)
                self.grid_op.grad()
                self.p2g.grad(s)
                self.compute_actuation.grad(s)

            self.advance = advance

        # ---------------------------------------------------------------- kernels

        @ti.kernel
        def set_initial(self, x0: ti.types.ndarray()):
            """Slot 0 <- positions ``x0`` (P, 2), v = 0, C = 0, F = I."""
            for p in range(self.n):
                self.x[0, p] = ti.Vector([x0[p, 0], x0[p, 1]])
                self.v[0, p] = ti.Vector([0.0, 0.0])
                self.C[0, p] = ti.Matrix.zero(real, 2, 2)
                self.F[0, p] = ti.Matrix.identity(real, 2)

        @ti.kernel
        def clear_grid(self):
            """Zero the grid and its adjoints (the gradient of a step recomputes its grid)."""
            for i, j in self.grid_m_in:
                self.grid_v_in[i, j] = ti.Vector([0.0, 0.0])
                self.grid_m_in[i, j] = 0.0
                self.grid_v_in.grad[i, j] = ti.Vector([0.0, 0.0])
                self.grid_m_in.grad[i, j] = 0.0
                self.grid_v_out.grad[i, j] = ti.Vector([0.0, 0.0])

        @ti.kernel
        def compute_actuation(self, t: ti.i32):
            """actuation[t, i] = tanh(sum_j W[i, j] sin(omega t dt + 2 pi j / n) + b[i])."""
            for i in range(self.n_act):
                a = 0.0
                for j in ti.static(range(self.n_waves)):
                    phase = 2.0 * math.pi / self.n_waves * j
                    a += self.weights[i, j] * ti.sin(self.omega * t * self.dt + phase)
                a += self.bias[i]
                self.actuation[t, i] = ti.tanh(a)

        @ti.kernel
        def p2g(self, f: ti.i32):
            """Particles of slot f to the grid; writes F of slot f + 1."""
            for p in range(self.n):
                base = ti.cast(self.x[f, p] * self.inv_dx - 0.5, ti.i32)
                fx = self.x[f, p] * self.inv_dx - ti.cast(base, real)
                w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
                new_F = (ti.Matrix.identity(real, 2) + self.dt * self.C[f, p]) @ self.F[f, p]
                self.F[f + 1, p] = new_F
                J = new_F.determinant()
                r, _ = ti.polar_decompose(new_F)
                k = self.actuator_id[p]
                act = self.actuation[f, ti.max(0, k)] * self.act_strength
                if k == -1:
                    act = 0.0
                A = ti.Matrix([[0.0, 0.0], [0.0, 1.0]]) * act
                cauchy = 2.0 * self.mu * (new_F - r) @ new_F.transpose() + ti.Matrix.identity(
                    real, 2
                ) * (self.la * (J - 1.0) * J)
                cauchy += new_F @ A @ new_F.transpose()
                stress = -(self.dt * self.p_vol * 4.0 * self.inv_dx * self.inv_dx) * cauchy
                affine = stress + self.p_mass * self.C[f, p]
                for i, j in ti.static(ti.ndrange(3, 3)):
                    offset = ti.Vector([i, j])
                    dpos = (ti.cast(offset, real) - fx) * self.dx
                    weight = w[i][0] * w[j][1]
                    node = base + offset
                    self.grid_v_in[node] += weight * (self.p_mass * self.v[f, p] + affine @ dpos)
                    self.grid_m_in[node] += weight * self.p_mass

        @ti.kernel
        def grid_op(self):
            """Momentum to velocity, gravity, walls and the sticky ground (see the module)."""
            for i, j in self.grid_m_in:
                inv_m = 1.0 / (self.grid_m_in[i, j] + 1e-10)
                v_out = inv_m * self.grid_v_in[i, j]
                v_out[1] -= self.dt * self.gravity
                if i < self.bound and v_out[0] < 0.0:
                    v_out = ti.Vector([0.0, 0.0])
                if i > self.n_grid - self.bound and v_out[0] > 0.0:
                    v_out = ti.Vector([0.0, 0.0])
                if j < self.bound and v_out[1] < 0.0:
                    v_out = ti.Vector([0.0, 0.0])
                if j > self.n_grid - self.bound and v_out[1] > 0.0:
                    v_out = ti.Vector([0.0, 0.0])
                self.grid_v_out[i, j] = v_out

        @ti.kernel
        def g2p(self, f: ti.i32):
            """Grid back to the particles of slot f + 1: APIC v and C, then x += dt v."""
            for p in range(self.n):
                base = ti.cast(self.x[f, p] * self.inv_dx - 0.5, ti.i32)
                fx = self.x[f, p] * self.inv_dx - ti.cast(base, real)
                w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
                new_v = ti.Vector([0.0, 0.0])
                new_C = ti.Matrix([[0.0, 0.0], [0.0, 0.0]])
                for i, j in ti.static(ti.ndrange(3, 3)):
                    dpos = ti.cast(ti.Vector([i, j]), real) - fx
                    g_v = self.grid_v_out[base[0] + i, base[1] + j]
                    weight = w[i][0] * w[j][1]
                    new_v += weight * g_v
                    new_C += 4.0 * self.inv_dx * weight * g_v.outer_product(dpos)
                self.v[f + 1, p] = new_v
                self.x[f + 1, p] = self.x[f, p] + self.dt * new_v
                self.C[f + 1, p] = new_C

        @ti.kernel
        def compute_x_avg(self, s: ti.i32):
            """x_avg += mean over particles of x[s]."""
            for p in range(self.n):
                self.x_avg[None] += (1.0 / self.n) * self.x[s, p]

        @ti.kernel
        def compute_loss(self):
            """loss = -x_avg[0] (DiffTaichi's walker walks to +x)."""
            self.loss[None] = -self.x_avg[None][0]

        # ---------------------------------------------------------------- host side

        def load_initial(self, x0: np.ndarray) -> None:
            """Set slot 0 from positions ``x0`` (P, 2); DiffTaichi never overwrites it."""
            self.set_initial(x0)

        def forward(self) -> None:
            """One rollout of ``steps`` steps and the loss (no tape): DiffTaichi's forward()."""
            for s in range(self.steps):
                self.advance(s)
            self.x_avg[None] = [0.0, 0.0]
            self.compute_x_avg(self.steps)
            self.compute_loss()

        def gradient(self) -> None:
            """The rollout and its gradient: ``with ti.ad.Tape(loss): forward()``; the
            gradients land in ``weights.grad``, ``bias.grad`` and ``x.grad`` etc."""
            with ti.ad.Tape(loss=self.loss):
                self.forward()

        def final_x(self) -> np.ndarray:
            """Positions at the last step: (P, 2) float32."""
            return self.x.to_numpy()[self.steps]

        def loss_value(self) -> float:
            """The loss of the last rollout."""
            return float(self.loss[None])

        def controller_grads(self) -> tuple[np.ndarray, np.ndarray]:
            """``(dloss/dW (A, n_waves), dloss/db (A,))`` of the last `gradient` call."""
            return self.weights.grad.to_numpy(), self.bias.grad.to_numpy()

    return _Walker
