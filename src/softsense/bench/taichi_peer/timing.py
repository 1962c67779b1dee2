"""Timing of the Taichi peer: best-of-N forward and taped forward + backward runs of one scene."""

import math
import time
from typing import Any

import numpy as np

from .mpm import sim_class
from .runtime import fresh_taichi, sync
from .scene import prepare_scene
from .sessions import taped_advance


def time_forward(sim: Any, steps: int, repeats: int) -> tuple[float, np.ndarray]:
    """Best wall time (s) of ``steps`` ping-pong forward steps, and the final positions (P, d)."""
    best = math.inf
    for it in range(repeats + 1):  # iteration 0 is the untimed warm-up (compilation)
        sim.load_initial()
        sync()
        t0 = time.perf_counter()
        for s in range(steps):
            sim.substep(s % 2, (s + 1) % 2, s)
        sync()
        elapsed = time.perf_counter() - t0
        if it > 0:
            best = min(best, elapsed)
    sim.check_domain()
    return best, sim.x.to_numpy()[steps % 2]


def time_backward(sim: Any, steps: int, repeats: int) -> float:
    """Best wall time (s) of a taped forward pass over ``steps`` steps plus its backward pass.

    Gradients of ``loss = sum(x[steps])`` land in ``sim.v.grad[0]`` (initial velocity) and
    ``sim.actuation.grad`` (per-step per-group actuation).
    """
    import taichi as ti

    advance = taped_advance(sim)
    best = math.inf
    for it in range(repeats + 1):  # iteration 0 is the untimed warm-up (compilation)
        sim.load_initial()
        sync()
        t0 = time.perf_counter()
        with ti.ad.Tape(loss=sim.loss):
            for s in range(steps):
                advance(s)
            sim.compute_loss(steps)
        sync()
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
    ti = fresh_taichi()
    cls = sim_class()
    n = int(np.asarray(scene["x"]).reshape(-1, int(scene["dim"])).shape[0])

    fwd = cls(prepare_scene(scene, steps), n_slots=2, needs_grad=False)
    fwd_s, final_x = time_forward(fwd, steps, repeats)
    result: dict = {
        "forward_pps": n * steps / fwd_s,
        "backward_pps": None,
        "final_x": np.array(final_x, dtype=np.float32),
        "taichi_version": ".".join(str(k) for k in ti.__version__),
        "arch": "cpu",
    }
    del fwd
    if backward:
        bwd = cls(prepare_scene(scene, steps), n_slots=steps + 1, needs_grad=True)
        bwd_s = time_backward(bwd, steps, repeats)
        result["backward_pps"] = n * steps / bwd_s
    return result
