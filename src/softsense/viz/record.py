"""Run a rollout while recording video frames and summary statistics (with a progress bar)."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
import warp as wp
from tqdm import tqdm

from ..sensing.strain import sensor_readings_numpy
from ..sim import Model, State, rollout
from .frames import render_frame


@dataclass
class Recording:
    """What `record_rollout` returns.

    ``frames``: list of (size, size, 3) uint8 images; ``final``: the last `State`;
    ``max_abs_strain``: largest |Green strain| diagonal entry seen in the recorded frames;
    ``wall_time_s``: simulation + rendering time; ``steps``: steps simulated.
    """

    frames: list[np.ndarray]
    final: State
    max_abs_strain: float
    wall_time_s: float
    steps: int


def max_abs_green_strain(state: State) -> float:
    """max |diag(1/2 (F^T F - I))| over particles and axes: the strain channels the sensors
    read (see `softsense.sensing.strain`)."""
    readings = sensor_readings_numpy(state.F.numpy(), state.C.numpy())
    d = readings.shape[1] // 2  # strain channels first, then rates
    return float(np.abs(readings[:, :d]).max())


def record_rollout(
    model: Model,
    state: State,
    actuation: wp.array,
    colors: np.ndarray,
    view,
    fps: int = 25,
    size: int = 256,
    markers: np.ndarray | None = None,
    desc: str = "simulating",
    progress: bool = True,
    follow: bool = False,
) -> Recording:
    """Simulate ``actuation`` (T, S, G) from ``state``; keep a frame every 1/fps simulated s.

    ``view`` is as in `render_frame`; with ``follow=True`` it slides horizontally with the
    centre of mass (for walkers that leave the first frame).
    """
    if follow:
        lo0, edge = view
        offset = float(lo0[0] - state.x.numpy()[:, 0].mean())

        def view_at(x: np.ndarray):
            return np.array([x[:, 0].mean() + offset, lo0[1]]), edge
    else:

        def view_at(x: np.ndarray):
            return view

    steps = actuation.shape[0]
    every = max(1, int(round(1.0 / (fps * model.dt))))
    x0 = state.x.numpy()
    frames = [
        render_frame(
            x0, colors, view_at(x0), size=size, ground=model.ground_height, markers=markers
        )
    ]
    strain = [max_abs_green_strain(state)]
    bar = tqdm(
        total=steps, desc=desc, unit="step", file=sys.stderr, disable=not progress, mininterval=0.5
    )

    def on_step(s: State) -> None:
        bar.update(1)
        if s.step % every == 0:
            x = s.x.numpy()
            frames.append(
                render_frame(
                    x, colors, view_at(x), size=size, ground=model.ground_height, markers=markers
                )
            )
            strain.append(max_abs_green_strain(s))

    t0 = time.perf_counter()
    try:
        final = rollout(model, state, actuation, callback=on_step)
    finally:
        bar.close()
    return Recording(frames, final, max(strain), time.perf_counter() - t0, steps)
