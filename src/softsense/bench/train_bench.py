"""``softsense bench train``: training throughput of the proprioception model and the latency
of the deployed tau-sensor observer.

Synthetic frames of the paper's sizes (N = 400 candidates = targets, d = 2 or 3, minibatch 32),
one CPU thread (the experiment runner trains one run per core). Measured: frames/s of a
training step (forward, backward, Adam) while Algorithm 1 sparsifies (every candidate is read)
and after the placement is fixed (tau points only); and the wall time of one deployed observer
call (one frame of tau sensors -> full body state) in eval mode, median of many calls.

Every random number (weights, synthetic frames, the chosen sensors, the training samples)
comes from one generator seeded with 0: the benchmark leaves torch's global generator as it
found it.
"""

from __future__ import annotations

import platform
import statistics
import time

import torch

from .. import __version__
from ..models import ProprioceptionVAE, drawing_from, proprioception_loss, seeded
from ..placement.learned import share_generator


def _train_fps(model, points, targets, steps: int) -> float:
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.train()

    def step():
        opt.zero_grad()
        proprioception_loss(model, points, targets)[0].backward()
        opt.step()

    for _ in range(3):  # warm-up (allocator, first-call overheads)
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return steps * len(points) / (time.perf_counter() - t0)


def run_train_benchmark(
    dim: int = 2, candidates: int = 400, budget: int = 5, batch: int = 32, steps: int = 30
) -> dict:
    """Return a dict of the measured figures (see the module docstring)."""
    torch.set_num_threads(1)
    gen = seeded(0)
    with drawing_from(gen):
        model = ProprioceptionVAE(candidates, candidates, dim)
    share_generator(model, gen)  # the training steps' mask and latent samples
    points = torch.randn(batch, candidates, 3 * dim, generator=gen)
    targets = torch.randn(batch, candidates, 2 * dim, generator=gen)
    sparsify = _train_fps(model, points, targets, steps)
    mask = torch.zeros(candidates)
    chosen = torch.randperm(candidates, generator=gen)[:budget].sort().values
    mask[chosen] = 1.0
    model.select.fix(mask)
    fixed = _train_fps(model, points, targets, steps * 3)
    model.eval()
    frame = points[:1, chosen]  # one frame, tau sensors: what the robot's observer gets
    times = []
    with torch.inference_mode():
        for _ in range(50):
            model.deploy(frame)
        for _ in range(1000):
            t0 = time.perf_counter()
            model.deploy(frame)
            times.append(time.perf_counter() - t0)
    return {
        "dim": dim,
        "candidates": candidates,
        "targets": candidates,
        "budget": budget,
        "batch": batch,
        "threads": torch.get_num_threads(),
        "train_frames_per_s_sparsify": sparsify,
        "train_frames_per_s_fixed": fixed,
        "observer_latency_ms_median": statistics.median(times) * 1e3,
        "observer_latency_ms_p99": sorted(times)[int(0.99 * len(times))] * 1e3,
        "softsense": __version__,
        "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(),
        "python": platform.python_version(),
    }
