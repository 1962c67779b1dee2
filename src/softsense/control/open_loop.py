"""The open-loop controller and its trajectory optimiser (paper Section V-B).

DiffTaichi-style controller: per actuator group g,
``a_g(t) = tanh(sum_k W[g, k] sin(2 pi f t + 2 pi k / K) + b[g])`` with K = `BASIS` sinusoid
phases of the robot's frequency f; ``weights`` are (G, K + 1) (the last column is b). A `Task`
is the loss on the final positions -- one of `LEGGED_OBJECTIVES` (walk towards +x by default)
or `ARM_OBJECTIVES` (reach a target point) -- and
`loss_and_gradient` differentiates it through the simulator (`CheckpointedRollout`) to the
weights. `BacktrackingAdam` (with `adam_moments` / `adam_step`) is the search; its state is
exactly what the motion datasets store per item, so an interrupted optimisation is replayed to
the same decisions.

Used by the motion datasets (`softsense.data.motion`, every rollout of every iteration is one
item) and by the open-loop baseline of closed-loop control (`closed_loop.optimise_open_loop`).
"""

from __future__ import annotations

import numpy as np

from ..robots import ARMS
from ..sim import as_actuation
from ..sim.adjoint import CheckpointedRollout

__all__ = [
    "ARM_OBJECTIVES",
    "BASIS",
    "LEGGED_OBJECTIVES",
    "BacktrackingAdam",
    "Task",
    "actuation_from",
    "adam_moments",
    "adam_step",
    "loss_and_gradient",
    "objectives",
]

#: K, the number of sinusoid phases of the open-loop controller.
BASIS = 4


def actuation_from(weights: np.ndarray, steps: int, dt: float, frequency: float):
    """(steps, G) actuation and the (steps, K + 1) basis (sinusoids and a constant)."""
    t = np.arange(steps)[:, None] * dt
    phases = 2 * np.pi * np.arange(BASIS)[None, :] / BASIS
    basis = np.concatenate([np.sin(2 * np.pi * frequency * t + phases), np.ones((steps, 1))], 1)
    return np.tanh(basis @ weights.T), basis


#: What a legged robot's controller can be optimised for (`Task` ``objective`` indexes this);
#: every loss is a function of the centre of mass c (d,) at the end of the rollout, m:
#: ``walk +x``: -c_x; ``walk -x``: +c_x; ``raise``: -c_y (height at the end: a hop or a
#: stretch); ``stay``: squared horizontal distance of c from where it started (move in place).
LEGGED_OBJECTIVES = ("walk +x", "walk -x", "raise", "stay")
#: What an arm's controller can be optimised for: squared distance of the tip (top 5 % of
#: particles) to a target drawn per restart. ``reach``: at 60 % of the arm's height, up to
#: ~50 degrees to either side; ``reach low``: at 30-50 % of the height, 45-90 degrees to one
#: side (a deep bend).
ARM_OBJECTIVES = ("reach", "reach low")


def objectives(robot) -> tuple[str, ...]:
    """The objective names of ``robot``'s kind (arm or legged), in `Task` index order."""
    return ARM_OBJECTIVES if robot.name in ARMS else LEGGED_OBJECTIVES


class Task:
    """The optimisation objective on the final positions x (P, d), m: ``task(x)`` returns
    (loss, dloss/dx).

    ``objective`` indexes `objectives(robot)`; the default 0 is walking towards +x (legged:
    -(x of the centre of mass)) or reaching a target (arms: squared distance of the tip, top
    5% of particles, to a target drawn from ``restart_rng`` at 60% of the arm's height, up to
    ~50 degrees to either side). Objective 0 draws from ``restart_rng`` exactly what it always
    did, so the stores of the fixed-controller profiles are unchanged.
    """

    def __init__(self, robot, model, state, restart_rng, objective: int = 0):
        names = objectives(robot)
        if not 0 <= objective < len(names):
            raise ValueError(
                f"objective {objective} out of range for {robot.name}; "
                f"choose 0..{len(names) - 1} ({', '.join(names)})"
            )
        self.objective = int(objective)
        self.name = names[objective]
        self.mass = model.mass.numpy().astype(np.float64)
        x0 = state.x.numpy().astype(np.float64)
        self.arm = robot.name in ARMS
        self.start = (self.mass / self.mass.sum()) @ x0  # centre of mass at rest (d,)
        if self.arm:
            self.tip = x0[:, 1] > np.quantile(x0[:, 1], 0.95)
            base = x0[robot.clamped].mean(axis=0)
            if self.objective == 0:
                reach = robot.extent[1] * 0.6
                angle = restart_rng.uniform(-0.9, 0.9)  # a target to the side and below the top
            else:  # reach low: lower down and further to one side
                reach = robot.extent[1] * restart_rng.uniform(0.3, 0.5)
                angle = restart_rng.choice([-1.0, 1.0]) * restart_rng.uniform(0.8, 1.6)
            target = base.copy()
            target[0] += reach * np.sin(angle)
            target[1] += reach * np.cos(angle)
            if robot.dim == 3:
                target[2] += reach * 0.3 * restart_rng.uniform(-1, 1)
            self.target = target

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        x = x.astype(np.float64)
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
