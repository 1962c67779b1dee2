"""Run a rollout while recording video frames and summary statistics (with a progress bar)."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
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
    readings = sensor_readings_numpy(None, state.C.numpy(), H=state.H.numpy())
    d = readings.shape[1] // 2  # strain channels first, then rates
    return float(np.abs(readings[:, :d]).max())


def record_rollout(
    model: Model,
    state: State,
    actuation: wp.array,
    colors: np.ndarray | Callable[[State], np.ndarray],
    view,
    fps: int = 25,
    size: int = 256,
    markers: np.ndarray | None = None,
    desc: str = "simulating",
    progress: bool = True,
    follow: bool = False,
) -> Recording:
    """Simulate ``actuation`` (T, S, G) from ``state``; keep a frame every 1/fps simulated s.

    ``colors``: (P, 3) uint8, or a function of the state giving them (to colour by speed or a
    strain channel, see `color_by`). ``view`` is as in `render_frame`; with ``follow=True`` it
    slides horizontally with the centre of mass (for walkers that leave the first frame).
    """
    paint = colors if callable(colors) else (lambda _s: colors)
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
            x0, paint(state), view_at(x0), size=size, ground=model.ground_height, markers=markers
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
                    x, paint(s), view_at(x), size=size, ground=model.ground_height, markers=markers
                )
            )
            strain.append(max_abs_green_strain(s))

    t0 = time.perf_counter()
    try:
        final = rollout(model, state, actuation, callback=on_step)
    finally:
        bar.close()
    return Recording(frames, final, max(strain), time.perf_counter() - t0, steps)


#: Fields `color_by` understands besides the sensor channels of `channel_names`.
COLOR_FIELDS = ("group", "speed")


def color_by(field: str, group: np.ndarray, dim: int, vmax: float | None = None):
    """A colouring for `record_rollout`: ``"group"`` (actuator groups; fixed colours),
    ``"speed"`` (|v|, m/s) or a sensor channel name such as ``"strain_xx"`` / ``"rate_yy"``
    (blue negative, red positive, symmetric range ``vmax``, default 0.3 for strain and 5 1/s
    for rates)."""
    from ..sensing.strain import channel_names
    from .frames import field_colors, label_colors

    names = channel_names(dim)
    if field == "group":
        fixed = label_colors(group)
        return lambda _s: fixed
    if field == "speed":
        top = 0.5 if vmax is None else vmax
        return lambda s: field_colors(np.linalg.norm(s.v.numpy(), axis=1), 0.0, top)
    if field in names:
        k = names.index(field)
        top = vmax if vmax is not None else (0.3 if field.startswith("strain") else 5.0)

        def paint(s: State) -> np.ndarray:
            values = sensor_readings_numpy(None, s.C.numpy(), H=s.H.numpy())[:, k]
            return field_colors(values, -top, top)

        return paint
    raise ValueError(
        f"unknown colour field {field!r}; choose from {', '.join(COLOR_FIELDS + tuple(names))}"
    )
