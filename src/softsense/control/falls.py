"""One fall rule for walking robots: the body tilted more than `FALL_TILT_DEG` from upright.

`tilt_degrees` is the body's tilt; `fell` applies the rule. The disturbance suite
(`softsense.experiments.control_scenarios`) judges its walks with them, and an environment
that ends an episode on a fall should too, so that both mean the same by a fall.

Why the tilt, and why 80 degrees: measured on biped2d's optimised open-loop gait (15
iterations, 0.5 s), a walk tilts the body by at most 13-18 degrees in every scenario of the
suite, while in the 2 s walk it reared up to 71.5 degrees and came back down to walk on (not a
fall: 80 keeps it out with a margin). The centre of mass height is no criterion: the same gaits
crouch to 38-48 % of their start height while walking (the soft legs splay), as low as a body
lying on its side (biped2d's half-thickness 0.04 m over its 0.117 m start height: 34 %).

NumPy only (no torch, no Warp).
"""

from __future__ import annotations

import numpy as np

__all__ = ["FALL_TILT_DEG", "fell", "tilt_degrees"]

#: A walk fell when the body's up axis turned further than this from vertical (degrees).
FALL_TILT_DEG = 80.0


def tilt_degrees(rest: np.ndarray, x: np.ndarray, mass: np.ndarray) -> float | np.ndarray:
    """The angle (degrees, in [0, 180]) between vertical and the body's up axis after the best
    rigid rotation R from its ``rest`` positions to positions ``x``: ``arccos(R[1, 1])``; in 2D
    the body's rotation angle itself (axis 1 is up).

    R is the mass-weighted Kabsch rotation (least squares about the centres of mass,
    det R = +1). ``rest``: (P, d) m; ``mass``: (P,) kg (any positive weights: only their ratios
    count); ``x``: (P, d) m, one body, which gives a float; or (..., P, d), a stack of bodies
    (e.g. S scenes), which gives an array of shape ``x.shape[:-2]``. Pass the robot's own
    particles only (a payload appended after them is not the body)."""
    rest = np.asarray(rest, np.float64)
    x = np.asarray(x, np.float64)
    mass = np.asarray(mass, np.float64)
    w = mass / mass.sum()
    a = rest - w @ rest
    b = x - (w @ x)[..., None, :]
    u, _, vt = np.linalg.svd((a * w[:, None]).T @ b)  # the weighted cross-covariance (d, d)
    v, ut = np.swapaxes(vt, -1, -2), np.swapaxes(u, -1, -2)
    sign = np.sign(np.linalg.det(v @ ut))
    flip = np.ones(x.shape[:-2] + (x.shape[-1],))
    flip[..., -1] = np.where(sign == 0, 1.0, sign)  # a rotation, not a reflection
    rot = v @ (flip[..., :, None] * ut)  # maps a onto b
    tilt = np.degrees(np.arccos(np.clip(rot[..., 1, 1], -1.0, 1.0)))
    return float(tilt) if x.ndim == 2 else tilt


def fell(tilt: float) -> bool:
    """Whether a walk fell: at some control step the body's up axis was tilted more than
    `FALL_TILT_DEG` (80 degrees) from vertical (``tilt``: the largest `tilt_degrees` of the
    walk, degrees), i.e. the robot was within 10 degrees of lying on its side, or past it (on
    its back, upside down). See the module docstring for why."""
    return bool(tilt > FALL_TILT_DEG)
