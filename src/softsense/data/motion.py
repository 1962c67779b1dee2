"""Motion (proprioception) datasets from gradient-based open-loop control optimisation.

Paper Section V-B, DiffTaichi-style controllers (`softsense.control.open_loop`): per actuator
group g, ``a_g(t) = tanh(sum_k W[g, k] sin(2 pi f t + 2 pi k / K) + b[g])`` with K sinusoid
phases of the robot's frequency f. Each *restart* draws random W, b (its own seed) and runs
backtracking Adam on a task loss through the differentiable simulator (`CheckpointedRollout`):

- legged robots: walk towards +x (loss = -x of the centre of mass at the end);
- arms: reach a target point drawn per restart (loss = squared tip-to-target distance).

Every rollout of every iteration is one item of the store -- from the first, nearly random
motions to the optimised gait -- so the motions are varied. Per frame an item holds the
sensor readings of the N candidates, the positions and velocities of the same N particles
(the reconstruction targets), the centre of mass and its velocity, and the time; per item its
restart, iteration, loss and the controller parameters. The Adam state is stored too, so an
interrupted restart resumes at its next iteration and ends with the same numbers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import warp as wp

from ..control.open_loop import (
    BASIS,
    BacktrackingAdam,
    Task,
    adam_moments,
    loss_and_gradient,
)
from ..robots import make_robot
from ..sensing import channel_names, choose_candidates, sensor_readings
from ..sim.adjoint import CheckpointedRollout
from .store import DatasetStore, Field


@dataclass(frozen=True)
class MotionProfile:
    """Sizes of a motion dataset: ``restarts`` random initialisations x ``iterations`` Adam
    steps, rollouts of ``duration_s`` seconds recorded at ``frames`` frames, ``candidates``
    sensors/targets, Adam learning rate ``lr``."""

    name: str
    restarts: int
    iterations: int
    duration_s: float
    frames: int
    candidates: int = 400
    lr: float = 0.1
    init_scale: float = 0.5


PROFILES = {
    "smoke": MotionProfile(
        "smoke", restarts=2, iterations=2, duration_s=0.02, frames=4, candidates=32
    ),
    "quick": MotionProfile("quick", restarts=3, iterations=6, duration_s=0.5, frames=25),
    "paper": MotionProfile("paper", restarts=8, iterations=20, duration_s=1.0, frames=50),
}


def item_count(profile: MotionProfile) -> int:
    return profile.restarts * profile.iterations


def fields(robot, profile: MotionProfile) -> dict[str, Field]:
    T, N, d, G = profile.frames, profile.candidates, robot.dim, robot.num_groups
    return {
        "readings": Field((T, N, 2 * d), "float32"),
        "target_x": Field((T, N, d), "float32"),
        "target_v": Field((T, N, d), "float32"),
        "com": Field((T, d), "float32"),
        "com_v": Field((T, d), "float32"),
        "time": Field((T,), "float32"),
        "restart": Field((), "int32"),
        "iteration": Field((), "int32"),
        "loss": Field((), "float64"),
        "weights": Field((G, BASIS + 1), "float64"),
        "adam": Field((3, G, BASIS + 1), "float64"),
    }


def run_restart(
    path: str,
    robot_name: str,
    profile: MotionProfile,
    seed: int,
    restart: int,
    device: str | None = None,
) -> int:
    """Run (or finish) restart ``restart``, writing its items into the store at ``path``.

    Item index = restart * iterations + iteration. Iterations already in the store are
    replayed (their checksums checked first) and the rest computed. Returns the number of items
    written.
    """
    import zarr

    store = DatasetStore(zarr.open_group(path, mode="r+"), path)
    robot = make_robot(robot_name)
    model, state = robot.finalize(device=device)
    cand = choose_candidates(
        robot.num_particles, profile.candidates, seed=0, exclude=robot.clamped_indices
    )
    idx = wp.array(cand.astype(np.int32), dtype=wp.int32, device=model.device)
    rng = np.random.default_rng([seed, restart])
    task = Task(robot, model, state, rng)
    G = robot.num_groups
    weights = rng.normal(0.0, profile.init_scale, size=(G, BASIS + 1))
    search = BacktrackingAdam(weights, profile.lr)
    first = restart * profile.iterations
    # Resume after the last of the unbroken run of good iterations from the first: only items
    # that pass their checksum are replayed, and every iteration after the first bad or missing
    # one is redone (it was computed from the state the bad one holds). Clearing their done
    # flags first keeps a kill during the redo from leaving them marked done.
    valid, _ = store.recheck(range(first, first + profile.iterations))
    good = valid[first : first + profile.iterations]
    start = profile.iterations if good.all() else int(np.argmin(good))
    store.clear_done(range(first + start, first + profile.iterations))
    for it in range(start):  # replay the decisions of the finished iterations from the store
        search.update(
            float(store["loss"][first + it]),
            np.asarray(store["weights"][first + it]),
            np.asarray(store["adam"][first + it]),
        )
    steps = int(round(profile.duration_s / model.dt))
    every = max(1, steps // profile.frames)
    steps = every * profile.frames
    frame_steps = set(range(every, steps + 1, every))
    roll = CheckpointedRollout(model)
    mass = model.mass.numpy().astype(np.float64)
    w_frac = mass / mass.sum()  # centre-of-mass weights
    written = 0
    for it in range(start, profile.iterations):
        weights = search.weights
        loss, g_w, frames = loss_and_gradient(
            roll, state, task, weights, steps, robot.frequency, sorted(frame_steps)
        )
        xs = np.stack([f.x.numpy() for f in frames])
        vs = np.stack([f.v.numpy() for f in frames])
        adam = adam_moments(search.moments, g_w)
        store.write_item(
            first + it,
            {
                "readings": np.stack([sensor_readings(f, idx).numpy() for f in frames]),
                "target_x": xs[:, cand],
                "target_v": vs[:, cand],
                "com": np.einsum("p,tpd->td", w_frac, xs),
                "com_v": np.einsum("p,tpd->td", w_frac, vs),
                "time": np.array(sorted(frame_steps), float) * model.dt,
                "restart": np.int32(restart),
                "iteration": np.int32(it),
                "loss": np.float64(loss),
                "weights": weights,
                "adam": adam,
            },
        )
        written += 1
        search.update(loss, weights, adam)
    return written


def dataset_meta(robot, profile: MotionProfile) -> dict:
    cand = choose_candidates(
        robot.num_particles, profile.candidates, seed=0, exclude=robot.clamped_indices
    )
    return {
        "robot": {
            "name": robot.name,
            "params": robot.meta,
            "dim": robot.dim,
            "groups": robot.num_groups,
            "frequency": robot.frequency,
        },
        "candidates": cand.tolist(),
        "candidate_rest_positions": robot.x[cand].round(6).tolist(),
        "channels": channel_names(robot.dim),
        "profile": asdict(profile),
        "controller": f"tanh(sum_k W[g,k] sin(2 pi f t + 2 pi k/{BASIS}) + b[g])",
    }
