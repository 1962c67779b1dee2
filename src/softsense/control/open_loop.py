"""The open-loop controller and its trajectory optimiser (paper Section V-B).

DiffTaichi-style controller: per actuator group g,
``a_g(t) = tanh(sum_k W[g, k] sin(2 pi f t + 2 pi k / K) + b[g])`` with K = `BASIS` sinusoid
phases of the robot's frequency f; ``weights`` are (G, K + 1) (the last column is b). A `Task`
is the loss on the final positions, chosen by the robot's kind (`is_clamped`: clamped
particles and a free tip), never its name: `LEGGED_OBJECTIVES` for a free robot (walk towards
+x by default, ``locomotion``), `ARM_OBJECTIVES` for a clamped one (reach a target point with
the tip), and for every robot `EXTRA_OBJECTIVES` (``explore``: spread the deformation) by name
(`objective_by_name`). `loss_and_gradient` differentiates the task through the simulator
(`CheckpointedRollout`) to the weights; it only calls ``task(x) -> (loss, dloss/dx)`` on the
final positions x (P, d), m, so any such callable is a custom objective. `BacktrackingAdam` (with `adam_moments` / `adam_step`) is the search; its state is
exactly what the motion datasets store per item, so an interrupted optimisation is replayed to
the same decisions.

Used by the motion datasets (`softsense.data.motion`, every rollout of every iteration is one
item) and by the open-loop baseline of closed-loop control (`closed_loop.optimise_open_loop`).
"""

from __future__ import annotations

import numpy as np

from ..sim import as_actuation
from ..sim.adjoint import CheckpointedRollout
from ..sim.state import empty_state_like

__all__ = [
    "ALIASES",
    "ARM_OBJECTIVES",
    "BASIS",
    "EXTRA_OBJECTIVES",
    "LEGGED_OBJECTIVES",
    "BacktrackingAdam",
    "Task",
    "actuation_from",
    "adam_moments",
    "adam_step",
    "default_tip",
    "explore_loss",
    "is_clamped",
    "loss_and_gradient",
    "objective_by_name",
    "objective_names",
    "objectives",
    "pushed_loss_and_gradient",
    "tip_mask",
]

#: K, the number of sinusoid phases of the open-loop controller.
BASIS = 4


def actuation_from(weights: np.ndarray, steps: int, dt: float, frequency: float):
    """(steps, G) actuation and the (steps, K + 1) basis (sinusoids and a constant)."""
    t = np.arange(steps)[:, None] * dt
    phases = 2 * np.pi * np.arange(BASIS)[None, :] / BASIS
    basis = np.concatenate([np.sin(2 * np.pi * frequency * t + phases), np.ones((steps, 1))], 1)
    return np.tanh(basis @ weights.T), basis


#: What a free (unclamped) robot's controller is optimised for in turn: the objectives a
#: ``vary`` profile cycles through (`Task` ``objective`` indexes this); every loss is a function
#: of the centre of mass c (d,) at the end of the rollout, m: ``walk +x``: -c_x; ``walk -x``:
#: +c_x; ``raise``: -c_y (height at the end: a hop or a stretch); ``stay``: squared horizontal
#: distance of c from where it started (move in place).
LEGGED_OBJECTIVES = ("walk +x", "walk -x", "raise", "stay")
#: What a clamped robot's controller is optimised for in turn: squared distance of the tip (the
#: top 5 % of particles, or a given set) to a target drawn per restart. ``reach``: at 60 % of
#: the robot's height from its clamp, up to ~50 degrees to either side; ``reach low``: at 30-50
#: % of the height, 45-90 degrees to one side (a deep bend).
ARM_OBJECTIVES = ("reach", "reach low")
#: Objectives of every robot that no profile cycles through: chosen by name only
#: (`objective_by_name`, ``softsense data generate motion --objective``). ``explore``: minus the
#: spread of the deformation at the end (`explore_loss`), for a robot with no task yet.
EXTRA_OBJECTIVES = ("explore",)
#: Other names of objectives (the issue's vocabulary): ``locomotion`` is ``walk +x``.
ALIASES = {"locomotion": "walk +x"}
#: The default tip of a clamped robot: the particles above this quantile of the height.
TIP_QUANTILE = 0.95


def default_tip(x: np.ndarray) -> np.ndarray:
    """(P,) bool: the top 5 % of the particles at positions ``x`` (P, d), m (axis 1 is up):
    those above the 95 % quantile of height, or the top lattice row when that row holds more
    than 5 % of the particles (a small body: the quantile is then the row's height itself)."""
    y = x[:, 1]
    q = np.quantile(y, TIP_QUANTILE)
    tip = y > q
    return tip if tip.any() else y >= q


def tip_mask(robot, tip=None) -> np.ndarray:
    """(P,) bool: ``tip`` (a (P,) bool mask or particle indices) or the robot's `default_tip`."""
    if tip is None:
        return default_tip(np.asarray(robot.x, np.float64))
    tip = np.asarray(tip)
    P = robot.num_particles
    if tip.dtype == bool:
        if tip.shape != (P,):
            raise ValueError(f"tip mask has shape {tip.shape}; {robot.name} has {P} particles")
        return tip.copy()
    idx = tip.astype(np.int64).ravel()
    if idx.size and (idx.min() < 0 or idx.max() >= P):
        raise ValueError(f"tip indices must lie in 0..{P - 1} ({robot.name} has {P} particles)")
    mask = np.zeros(P, bool)
    mask[idx] = True
    return mask


def is_clamped(robot, tip=None) -> bool:
    """Whether ``robot`` is of the clamped kind (reach objectives) rather than free (legged
    objectives): it has clamped particles (``robot.clamped``, a (P,) bool mask) and its tip
    (`tip_mask`: ``tip`` or the top 5 %) holds none of them -- a tip that cannot move has
    nothing to reach with. So arm2d / arm3d (clamped at the base) are clamped, the legged robots
    free, and gripper2d, clamped over its top (the palm is its top 5 %), keeps the free
    objectives unless a tip (e.g. its fingertips) is given. Decided by the particles, never
    the name, so a spec or `RobotBuilder` robot gets the objectives of its kind."""
    clamped = np.asarray(robot.clamped, bool)
    return bool(clamped.any()) and not bool((clamped & tip_mask(robot, tip)).any())


def objectives(robot, tip=None) -> tuple[str, ...]:
    """The objectives of ``robot``'s kind (`is_clamped`: ``ARM_OBJECTIVES``, else
    ``LEGGED_OBJECTIVES``) in `Task` index order: what a ``vary`` profile cycles through
    (``restart % len(objectives)``). The first is the robot's default objective."""
    return ARM_OBJECTIVES if is_clamped(robot, tip) else LEGGED_OBJECTIVES


def objective_names(robot, tip=None) -> tuple[str, ...]:
    """Every objective ``robot`` can be given: `objectives` (robot) then `EXTRA_OBJECTIVES`."""
    return objectives(robot, tip) + EXTRA_OBJECTIVES


def objective_by_name(robot, name: str, tip=None) -> int:
    """The index of objective ``name`` (or an `ALIASES` name) in `objective_names` (robot)."""
    names = objective_names(robot, tip)
    canonical = ALIASES.get(name, name)
    if canonical not in names:
        extra = [a for a, n in ALIASES.items() if n in names]
        also = f" (or {', '.join(extra)})" if extra else ""
        kind = "clamped" if is_clamped(robot, tip) else "free"
        raise ValueError(
            f"unknown objective {name!r} for {robot.name} ({kind} robot); "
            f"choose one of {', '.join(names)}{also}"
        )
    return names.index(canonical)


def explore_loss(x: np.ndarray, x0: np.ndarray, clamped: bool) -> tuple[float, np.ndarray]:
    """The ``explore`` loss of final positions ``x`` (P, d) from rest positions ``x0`` (P, d),
    m, and its gradient dL/dx (P, d), m: minus the spread of the deformation, in m^2.

    The deformation is the displacement left after the best rigid motion:
    ``r_p = (x_p - c) - R (x0_p - c0)`` with c, c0 the particle means and R the Kabsch rotation
    (least squares, det R = +1), and ``L = -mean_p ||r_p||^2`` -- minus the variance over
    particles of the non-rigid displacement (walking, turning and falling over score 0). For a
    ``clamped`` robot the clamp already pins the rigid motion, so the whole displacement is
    deformation: ``r_p = x_p - x0_p``. The gradient is ``dL/dx = -2 r / P`` for both: R and t =
    c - R c0 minimise sum_p ||x_p - R x0_p - t||^2, so (envelope theorem) their own
    dependence on x drops out of the derivative and treating them as constant is exact.
    """
    x = np.asarray(x, np.float64)
    x0 = np.asarray(x0, np.float64)
    if clamped:
        r = x - x0
    else:
        xc, x0c = x - x.mean(axis=0), x0 - x0.mean(axis=0)
        u, _, vt = np.linalg.svd(x0c.T @ xc)  # H = sum_p x0c_p xc_p^T = U S V^T
        flip = np.ones(x.shape[1])
        flip[-1] = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0  # a rotation, not a reflection
        rot = vt.T @ np.diag(flip) @ u.T  # R = V D U^T maps x0c onto xc
        r = xc - x0c @ rot.T
    P = len(x)
    return float(-np.sum(r * r) / P), -2.0 * r / P


class Task:
    """The optimisation objective on the final positions x (P, d), m: ``task(x)`` returns
    (loss, dloss/dx) (float, (P, d) float64).

    ``objective`` is an index into `objectives` (robot), the tuple a ``vary`` profile cycles
    through, or any name of `objective_names` (robot) or `ALIASES`; ``self.objective`` is
    then its index in `objective_names`. The default 0 is walking towards +x (free robots: -(x of the centre of
    mass), m) or reaching a target (clamped robots, `is_clamped`: squared distance of the tip
    to a target drawn from ``restart_rng`` at 60% of the robot's height from its clamp, up to
    ~50 degrees to either side, m^2); ``explore`` is `explore_loss` (m^2). ``tip``: the
    particles a clamped robot reaches with, a (P,) bool mask or indices (default: the top 5 %;
    they must not be clamped); the target is drawn on the tip's side of the clamp (above it
    for an arm). Objective 0 draws from ``restart_rng`` exactly what it always did (explore
    and the legged objectives draw nothing), so the stores of the fixed-controller profiles
    are unchanged.
    """

    def __init__(
        self,
        robot,
        model,
        state,
        restart_rng,
        objective: int | str = 0,
        tip=None,
        particles: int | None = None,
    ):
        names = objective_names(robot, tip)
        #: The loss reads particles 0..particles-1 only (None: all of them); a scene with a
        #: payload appended after the robot's particles passes the robot's count.
        self.particles = particles
        if isinstance(objective, str):
            objective = objective_by_name(robot, objective, tip)
        elif not 0 <= objective < len(objectives(robot, tip)):
            cycled = objectives(robot, tip)
            raise ValueError(
                f"objective {objective} out of range for {robot.name}; "
                f"choose 0..{len(cycled) - 1} ({', '.join(cycled)}) or a name "
                f"({', '.join(names[len(cycled) :])})"
            )
        self.objective = int(objective)
        self.name = names[self.objective]
        self.mass = model.mass.numpy().astype(np.float64)[:particles]
        x0 = state.x.numpy().astype(np.float64)[:particles]
        self.rest = x0
        self.arm = is_clamped(robot, tip)
        if tip is not None and not self.arm:
            raise ValueError(
                f"the tip of {robot.name} holds clamped particles"
                if np.asarray(robot.clamped, bool).any()
                else f"{robot.name} has no clamped particles: a tip needs a clamped robot"
            )
        self.start = (self.mass / self.mass.sum()) @ x0  # centre of mass at rest (d,)
        if self.arm:
            # The default tip from the simulated rest positions, as always (the same set as
            # robot.x's: a quantile does not move with the robot's placement in the domain).
            self.tip = default_tip(x0) if tip is None else tip_mask(robot, tip)
            if not self.tip.any():
                raise ValueError(f"the tip of {robot.name} is empty")
        if self.arm and self.name in ARM_OBJECTIVES:
            base = x0[robot.clamped].mean(axis=0)
            if self.name == "reach":
                reach = robot.extent[1] * 0.6
                angle = restart_rng.uniform(-0.9, 0.9)  # a target to the side and below the top
            else:  # reach low: lower down and further to one side
                reach = robot.extent[1] * restart_rng.uniform(0.3, 0.5)
                angle = restart_rng.choice([-1.0, 1.0]) * restart_rng.uniform(0.8, 1.6)
            # +1 when the tip is above the clamp (every arm), -1 for a hanging robot's tip.
            up = 1.0 if x0[self.tip, 1].mean() >= base[1] else -1.0
            target = base.copy()
            target[0] += reach * np.sin(angle)
            target[1] += up * reach * np.cos(angle)
            if robot.dim == 3:
                target[2] += reach * 0.3 * restart_rng.uniform(-1, 1)
            self.target = target

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        if self.particles is not None:  # the robot's particles: the rest get no gradient
            loss, grad = self._loss(x[: self.particles])
            full = np.zeros(x.shape, np.float64)
            full[: self.particles] = grad
            return loss, full
        return self._loss(x)

    def _loss(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        x = x.astype(np.float64)
        if self.name == "explore":
            return explore_loss(x, self.rest, self.arm)
        grad = np.zeros_like(x)
        if self.arm:
            tip = x[self.tip].mean(axis=0)
            diff = tip - self.target
            grad[self.tip] = 2 * diff / self.tip.sum()
            return float(diff @ diff), grad
        w = self.mass / self.mass.sum()
        if self.name == "walk +x":
            grad[:, 0] = -w
            return float(-(w @ x[:, 0])), grad
        if self.name == "walk -x":
            grad[:, 0] = w
            return float(w @ x[:, 0]), grad
        if self.name == "raise":
            grad[:, 1] = -w
            return float(-(w @ x[:, 1])), grad
        # stay: squared horizontal (all axes but the vertical axis 1) drift of the centre of mass
        drift = w @ x - self.start
        drift[1] = 0.0
        grad[:] = 2 * w[:, None] * drift[None, :]
        return float(drift @ drift), grad


def loss_and_gradient(
    roll: CheckpointedRollout,
    state,
    task,
    weights: np.ndarray,
    steps: int,
    frequency: float,
    observe: list[int],
):
    """Task loss of the controller ``weights`` (G, K + 1), its gradient dL/dW and the observed
    states (at ``observe``; the last must be ``steps``)."""
    model = roll.model
    act_np, basis = actuation_from(weights, steps, model.dt, frequency)
    act = as_actuation(model, act_np, requires_grad=True)
    obs = roll.forward(state, act, observe=observe)
    frames = [obs[t] for t in observe]
    loss, dx = task(frames[-1].x.numpy())
    grads = roll.backward({steps: {"x": dx}})
    # Chain rule through tanh(basis @ W^T): dL/dW = ((1 - a^2) dL/da)^T basis.
    dz = grads.actuation[:, 0, :] * (1.0 - act_np**2)
    return loss, dz.T @ basis, frames


def pushed_loss_and_gradient(
    rolls: tuple[CheckpointedRollout, CheckpointedRollout],
    state,
    task,
    weights: np.ndarray,
    steps: int,
    frequency: float,
    observe: list[int],
    push: tuple[int, tuple[float, ...]] | None,
):
    """`loss_and_gradient` with a push: at step ``push[0]`` the velocity change ``push[1]``
    (m/s, (d,)) is added to every particle's velocity, between the steps before it and the
    steps from it on (a uniform velocity change: strain, strain rate and positions unchanged
    at that instant). ``rolls``: two `CheckpointedRollout` s of one model, one for each part
    of the walk (reused between calls). An observed state at the push step is the pushed one.

    The gradient is exact: the adjoint of the pushed state is the adjoint of the state before
    the push (v' = v + dv has dv'/dv = I), handed from the second part's backward pass to the
    first's. ``push`` None, or at or after ``steps``: `loss_and_gradient` on ``rolls[0]``
    itself (the same numbers)."""
    if push is None or push[0] >= steps:
        return loss_and_gradient(rolls[0], state, task, weights, steps, frequency, observe)
    at, dv = int(push[0]), np.asarray(push[1], np.float64)
    first, second = rolls
    model = first.model
    act_np, basis = actuation_from(weights, steps, model.dt, frequency)
    frames: dict[int, object] = {}
    if at > 0:
        act1 = as_actuation(model, act_np[:at], requires_grad=True)
        obs1 = first.forward(state, act1, observe=[t for t in observe if t < at] + [at])
        frames.update((t, s) for t, s in obs1.items() if t < at)
        before = obs1[at]
    else:
        before = state
    kicked = empty_state_like(before, requires_grad=False)
    kicked.assign(before)
    v = before.v.numpy()
    kicked.v.assign((v + dv).astype(v.dtype))
    frames[at] = kicked
    act2 = as_actuation(model, act_np[at:], requires_grad=True)
    later = sorted({t - at for t in observe if t > at} | {steps - at})
    obs2 = second.forward(kicked, act2, observe=later)
    frames.update((t + at, s) for t, s in obs2.items())
    loss, dx = task(obs2[steps - at].x.numpy())
    g2 = second.backward({steps - at: {"x": dx}})
    grads = [g2.actuation]
    if at > 0:
        grads.insert(0, first.backward({at: g2.state0}).actuation)
    dz = np.concatenate(grads)[:, 0, :] * (1.0 - act_np**2)
    return loss, dz.T @ basis, [frames[t] for t in observe]


class BacktrackingAdam:
    """Adam that never loses its best iterate: the robustness the 1 s rollouts need.

    Over a second of contact-rich motion the task loss is rough (distances jump by 20 cm
    between neighbouring controllers in plain Adam at lr 0.1), so a plain Adam step often lands
    on a worse controller and the optimisation wanders off. Here a step that made the loss worse
    is taken back: the next controller is a step from the best one so far with half the previous
    step size (and that step's moments); an improvement resets the step size.

    ``weights`` / ``moments`` are the controller to evaluate next and the Adam state ``[m, v,
    t]`` to fold its gradient into; `update` takes the evaluated ``loss``, the ``weights`` and
    the state *after* folding in their gradient -- exactly what the store holds per item, so an
    interrupted restart is replayed from the store to the same decisions.
    """

    def __init__(self, weights: np.ndarray, lr: float) -> None:
        self.weights = np.asarray(weights, np.float64)
        self.moments = np.zeros((3, *self.weights.shape))
        self.lr = lr
        self.scale = 1.0
        self.best: tuple[float, np.ndarray, np.ndarray] | None = None

    def update(self, loss: float, weights: np.ndarray, moments: np.ndarray) -> None:
        if self.best is None or loss <= self.best[0]:
            self.best = (loss, weights, moments)
            self.scale = 1.0
        else:
            self.scale *= 0.5
        _, best_w, best_m = self.best
        self.weights = adam_step(best_w, best_m, self.lr * self.scale)
        self.moments = best_m


def adam_moments(
    state: np.ndarray, grad: np.ndarray, b1: float = 0.9, b2: float = 0.999
) -> np.ndarray:
    """Adam state ``[m, v, t]`` (each shaped like the weights; ``t`` holds the step count)
    after gradient ``grad``."""
    m, v, t = state
    return np.stack([b1 * m + (1 - b1) * grad, b2 * v + (1 - b2) * grad**2, t + 1])


def adam_step(
    weights: np.ndarray,
    state: np.ndarray,
    lr: float,
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-8,
) -> np.ndarray:
    """Weights after one bias-corrected Adam step from state ``[m, v, t]``."""
    m, v, t = state
    m_hat = m / (1 - b1**t)
    v_hat = v / (1 - b2**t)
    return weights - lr * m_hat / (np.sqrt(v_hat) + eps)
