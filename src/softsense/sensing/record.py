"""A rollout's sensor readings as one NumPy array: `record_readings`.

The simulator is stepped by `softsense.sim.rollout` (the forward loop every consumer uses);
each k-th state is read by `sensor_readings` into one reused Warp buffer and copied into the
(frames, N, 2 d) result, so nothing is allocated per step. The frames are the states after
steps ``k, 2 k, ..., frames * k`` -- the motion datasets' convention
(`softsense.data.motion`: ``steps = every * frames``, the initial state is not a frame).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..sim import Model, State, as_actuation, rollout
from .strain import as_index_array, num_channels, sensor_readings

__all__ = ["record_readings"]


def record_readings(
    model: Model,
    state: State,
    actuation: np.ndarray | wp.array,
    candidates: np.ndarray | wp.array,
    every: int = 1,
) -> np.ndarray:
    """Simulate ``actuation`` from ``state`` (not modified) and record the candidates'
    readings after every ``every``-th step.

    Args:
        model: the static model the state belongs to.
        state: the initial state (its ``step`` counter may be non-zero; frames count the steps
            of this rollout).
        actuation: per-step actuation in [-1, 1], NumPy (steps, G) for one scene or
            (steps, S, G), or a Warp array (steps, S, G) of the model's precision.
        candidates: the sensor particles, (N,) integers or an int32 Warp array (with batched
            scenes the particles ``s * P + k``, as `sensor_readings` reads them).
        every: record one frame every this many steps (k >= 1).

    Returns:
        (frames, N, 2 d) readings of the model's precision, frames = ``steps // every``: frame
        ``i`` is the state after step ``(i + 1) * every``; the last ``steps % every`` steps,
        which no frame would see, are not simulated. Channels as `channel_names` (strain
        dimensionless, rate 1/s).

    Raises:
        ValueError: ``every`` not a positive integer or above the number of steps, a
            constant (S, G) actuation, or candidates outside the particles.
    """
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise ValueError(f"every must be a positive integer, got {every!r}")
    if not isinstance(actuation, wp.array):
        actuation = as_actuation(model, actuation)
    elif actuation.ndim != 3:
        raise ValueError(
            f"actuation must be a per-step array (steps, scenes, groups), got shape "
            f"{tuple(actuation.shape)}"
        )
    steps = int(actuation.shape[0])
    if every > steps:
        raise ValueError(f"every={every} exceeds the {steps} steps of the actuation (no frame)")
    idx = as_index_array(candidates, state.num_particles, model.device)
    frames = steps // every
    channels = num_channels(model.dim)
    out = np.empty((frames, idx.shape[0], channels), dtype=model.numpy_scalar())
    buffer = wp.zeros((idx.shape[0], channels), dtype=model.scalar, device=model.device)
    start = state.step

    def record(s: State) -> None:
        taken = s.step - start
        if taken % every == 0:
            out[taken // every - 1] = sensor_readings(s, idx, out=buffer).numpy()

    rollout(model, state, actuation, steps=frames * every, callback=record)
    return out
