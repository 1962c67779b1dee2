"""A small two-legged crawler used by ``softsense demo`` and the examples."""

from __future__ import annotations

import numpy as np

from ..sim import ModelBuilder

#: Phase of each actuator group (rad): the two halves of a leg push in antiphase and the rear
#: leg lags the front one by a quarter period, which makes the crawler walk towards -x.
CRAWLER_PHASES = (0.0, np.pi, np.pi / 2, 3 * np.pi / 2)


def crawler2d(res: int = 128, E: float = 5e4, friction: float = 1.0) -> ModelBuilder:
    """A 2D crawler: a 30 x 8 cm body on two 8 cm legs, four actuator groups.

    Groups 0/1: front/back halves of the front leg (vertical fibers); 2/3: the same for the
    rear leg. Returns the `ModelBuilder`, so callers can choose precision, device and batch.
    """
    b = ModelBuilder(dim=2, res=res, friction=friction)
    g = b.ground_height
    x0, leg_h, body_h, length, leg_w = 0.3, 0.08, 0.08, 0.3, 0.08
    b.add_box((x0, g + leg_h), (x0 + length, g + leg_h + body_h), E=E)
    for k, left in enumerate((x0 + length - leg_w, x0)):
        half = leg_w / 2
        b.add_box((left, g), (left + half, g + leg_h), E=E, group=2 * k)
        b.add_box((left + half, g), (left + leg_w, g + leg_h), E=E, group=2 * k + 1)
    return b


def periodic_actuation(
    steps: int,
    dt: float,
    groups: int,
    frequency: float = 4.0,
    amplitude: float = 0.5,
    phases=CRAWLER_PHASES,
) -> np.ndarray:
    """Sinusoidal actuation a_g(t) = amplitude * sin(2 pi f t + phase_g), shape (steps, groups)."""
    t = np.arange(steps)[:, None] * dt
    ph = np.asarray(phases[:groups])[None, :]
    return amplitude * np.sin(2 * np.pi * frequency * t + ph)
