"""``softsense bench sim``: simulator throughput in particle-steps per second.

The scene is fixed so numbers are comparable across machines and with the Taichi peer:
2D: 128^2 grid, 6,400 particles (an 80 x 80 block, 2 particles per cell per axis);
3D: 64^3 grid, 29,791 particles (a 31^3 block). Four actuator groups (quadrants) driven by
sine waves, fixed-corotated material, gravity and a frictional ground. Compilation is excluded:
every measured call is preceded by a warm-up call of the same kernels.

A run takes a minute or more (compilation, repeats, the peer), so each phase is announced on
stderr as it starts (see `run_sim_benchmark`'s ``progress``); nothing is printed inside a timed
region.
"""

from __future__ import annotations

import importlib.util
import os
import platform
import resource
import sys
import time

import numpy as np
import warp as wp

from .. import __version__
from ..sim import ModelBuilder, as_actuation, rollout
from ..sim.adjoint import CheckpointedRollout

SCENES = {
    2: {"res": 128, "block": 80, "dt": 1e-4},
    3: {"res": 64, "block": 31, "dt": 2e-4},
}


def bench_scene(dim: int, steps: int, precision: str = "float32", device: str | None = None):
    """Build the benchmark scene: returns ``(model, state, actuation (T, 1, 4), peer_dict)``."""
    cfg = SCENES[dim]
    b = ModelBuilder(dim=dim, res=cfg["res"], dt=cfg["dt"], friction=0.5, actuation_strength=2e4)
    h = b.dx / 2
    lo = np.array([0.34, 0.05] + [0.34] * (dim - 2))
    n = cfg["block"]
    axes = [lo[a] + h * (np.arange(n) + 0.5) for a in range(dim)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)
    centre = lo + n * h / 2
    quadrant = (pts[:, 0] > centre[0]).astype(np.int32) + 2 * (pts[:, 1] > centre[1])
    b.add_particles(
        pts, vol=h**dim, density=1000.0, E=5e4, nu=0.3, group=quadrant, fiber=np.eye(dim)[1]
    )
    model, state = b.finalize(precision=precision, device=device)
    t = np.arange(steps)[:, None] * model.dt
    act_np = 0.5 * np.sin(2 * np.pi * 5.0 * t + np.arange(4)[None, :] * np.pi / 2)
    actuation = as_actuation(model, act_np)
    m = model
    peer = {
        "dim": dim,
        "res": m.res,
        "dx": m.dx,
        "dt": m.dt,
        "gravity": np.array(m.gravity, np.float32),
        "bound": m.bound,
        "ground_height": m.ground_height,
        "friction": m.friction,
        "x": pts.astype(np.float32),
        "v": np.zeros_like(pts, np.float32),
        "mass": m.mass.numpy().copy(),
        "vol": m.vol.numpy().copy(),
        "E": m.E.numpy().copy(),
        "nu": m.nu.numpy().copy(),
        "group": quadrant.astype(np.int32),
        "fiber": m.fiber.numpy().copy(),
        "fixed": np.zeros(len(pts), np.int32),
        "actuation": act_np.astype(np.float32),
        "actuation_strength": m.actuation_strength,
        "min_node_mass": m.min_node_mass,
    }
    return model, state, actuation, peer


class _Phases:
    """One line on stderr as each phase of the benchmark starts, and one at the end.

    Called only between timed regions, so the printing is never part of a measurement.
    """

    def __init__(self, label: str, total: int, enabled: bool) -> None:
        self.label, self.total, self.enabled = label, total, enabled
        self.done = 0
        self.t0 = time.perf_counter()

    def start(self, what: str) -> None:
        self.done += 1
        self._print(f"[{self.done}/{self.total}] {what}")

    def finish(self) -> None:
        self._print("done")

    def _print(self, text: str) -> None:
        if self.enabled:
            elapsed = time.perf_counter() - self.t0
            print(f"{self.label}: {text} ({elapsed:.0f} s so far)", file=sys.stderr, flush=True)


def _best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        wp.synchronize()
        times.append(time.perf_counter() - t0)
    return min(times)


def machine_info() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform()}


def versions() -> dict:
    import torch

    return {
        "softsense": __version__,
        "warp": wp.config.version,
        "numpy": np.__version__,
        "torch": torch.__version__,
        "python": sys.version.split()[0],
    }


def run_sim_benchmark(
    dim: int = 2,
    steps: int = 200,
    backward_steps: int = 100,
    repeats: int = 3,
    peer: bool = True,
    device: str | None = None,
    progress: bool | None = None,
) -> dict:
    """Measure forward and forward+backward throughput; returns the JSON-ready dict.

    ``backward_pps`` uses the default checkpointing policy (for short rollouts the whole
    rollout is one taped segment, so nothing is recomputed); ``backward_checkpointed_pps``
    forces ten segments, each recomputed once in the backward pass.

    ``progress``: print one line per phase (compile, forward repeats, the two forward+backward
    settings, the peer) on stderr as it starts; ``None`` (default) does so only when stderr is
    a terminal, so logs and pipes stay clean.
    """
    if progress is None:
        progress = sys.stderr.isatty()
    # Counted without importing Taichi, so nothing of it is loaded while ours is measured.
    peer_installed = peer and importlib.util.find_spec("taichi") is not None
    phases = _Phases(f"bench sim {dim}D", 5 if peer_installed else 4, progress)
    phases.start("building the scene, compiling and warming up the forward kernels")
    model, state, actuation, peer_scene = bench_scene(
        dim, max(steps, backward_steps), device=device
    )
    P = model.num_particles
    rollout(model, state, actuation, steps=min(3, steps))  # compile + warm up
    phases.start(f"forward: best of {repeats} runs of {steps} steps")
    fwd = _best(lambda: rollout(model, state, actuation, steps=steps), repeats)

    act_b = as_actuation(model, actuation.numpy()[:backward_steps], requires_grad=True)
    seed = {backward_steps: {"x": np.ones((P, dim), model.numpy_scalar())}}

    timed = max(1, repeats - 1)

    def timed_gradient(k):
        # One engine per setting, reused as an optimisation loop would: the first call builds
        # its buffers and recorded launches (and compiles the adjoints); the rest are timed.
        roll = CheckpointedRollout(model, checkpoint_every=k)

        def fwd_bwd():
            roll.forward(state, act_b, observe=[backward_steps])
            roll.backward(seed)

        fwd_bwd()
        return _best(fwd_bwd, timed), roll.segment_length

    phases.start(
        f"forward+backward, default checkpointing: compile, then best of {timed} runs of "
        f"{backward_steps} steps"
    )
    bwd, k = timed_gradient(None)
    k_small = max(1, backward_steps // 10)
    phases.start(f"forward+backward, a checkpoint every {k_small} steps: best of {timed} runs")
    bwd_ckpt, _ = timed_gradient(k_small)
    result = {
        "benchmark": "sim",
        "dim": dim,
        "particles": P,
        "grid": [model.res] * dim,
        "dt": model.dt,
        "steps": steps,
        "backward_steps": backward_steps,
        "checkpoint_every": k,
        "forward_pps": P * steps / fwd,
        "backward_pps": P * backward_steps / bwd,
        "backward_checkpointed_pps": P * backward_steps / bwd_ckpt,
        "backward_checkpointed_every": k_small,
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "device": str(model.device),
        "machine": machine_info(),
        "versions": versions(),
    }
    if peer:
        from . import taichi_peer

        if taichi_peer.available():
            phases.start("Taichi peer: compile, forward and forward+backward")
            out = taichi_peer.run_peer(peer_scene, steps=steps, backward=True, repeats=repeats)
            result["peer"] = f"taichi {out['taichi_version']} ({out['arch']})"
            result["peer_forward_pps"] = out["forward_pps"]
            result["peer_backward_pps"] = out["backward_pps"]
            result["forward_ratio_vs_peer"] = result["forward_pps"] / out["forward_pps"]
            if out["backward_pps"]:
                result["backward_ratio_vs_peer"] = result["backward_pps"] / out["backward_pps"]
        else:
            result["peer"] = "taichi not installed (pip install 'softsense[bench]')"
    phases.finish()
    return result
