"""The DiffTaichi walker scene (NumPy only): geometry, DiffTaichi's constants and its controller.

The scene is the ``robot`` of DiffTaichi's ``diffmpm.py`` (Hu et al., ICLR 2020), rebuilt here
from its published description, not from its code: on a 128^2 grid over the unit square
(dx = 1/128), a 0.3 x 0.1 body resting on four 0.05 x 0.1 legs (the two halves of a front and
of a rear leg), the whole shifted by (0.1, 0.03). Each box is filled the way DiffTaichi fills a
rectangle: ``2 * int(size / dx)`` particles per axis at the box's own even spacing (so 2 per
cell per axis, rounded down to whole cells): the body 76 x 24 = 1,824 particles, each leg
12 x 24 = 288, 2,976 in all. The body is passive; leg ``k`` is actuator ``k``.

DiffTaichi's constants (`DiffTaichi`) are in its own unit system: unit particle mass and unit
particle volume (``p_vol = 1``, so the density is 1), Lame parameters mu = lambda = E = 10,
gravity 3.8 and an active stress of ``act_strength = 4`` along the vertical axis of each
actuated particle's material frame, time step 1e-3 and 1,023 steps (its ``steps = 1024``
states), a sticky ground three cells thick. Only the ratio stress / density enters the motion,
so the same scene in SI units at density rho has ``mu = lambda = 10 rho`` Pa and an active
stress of ``4 rho`` Pa; `softsense.bench.sim_bench.walker_scene` uses rho = 1000 kg/m^3.

The controller is DiffTaichi's open-loop one: ``actuation[t, i] = tanh(sum_j W[i, j]
sin(omega t dt + 2 pi j / 4) + b[i])`` with omega = 20 rad/s and four sine waves; DiffTaichi
starts from ``W ~ N(0, 0.01^2)``, ``b = 0`` and learns them by gradient descent on the loss
``-mean_x`` (the mean x coordinate of the particles at the last step).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The walker's boxes: (x, y, width, height, actuator) in DiffTaichi's unit-square coordinates
#: before `OFFSET`; actuator -1 is passive.
BOXES = (
    (0.0, 0.1, 0.3, 0.1, -1),  # body
    (0.0, 0.0, 0.05, 0.1, 0),  # front leg, rear half
    (0.05, 0.0, 0.05, 0.1, 1),  # front leg, front half
    (0.2, 0.0, 0.05, 0.1, 2),  # rear leg, rear half
    (0.25, 0.0, 0.05, 0.1, 3),  # rear leg, front half
)
#: Shift of the whole walker (unit-square coordinates).
OFFSET = (0.1, 0.03)
#: Particles of the walker at the DiffTaichi sizes (76 x 24 + 4 x 12 x 24).
N_PARTICLES = 2976
N_ACTUATORS = 4


@dataclass(frozen=True)
class DiffTaichi:
    """DiffTaichi ``diffmpm.py``'s constants, in its unit system (see the module docstring).

    ``n_grid`` nodes per axis; ``dt`` time step; ``p_vol`` and ``p_mass`` the volume and mass of
    a solid particle; ``E`` the Lame parameters mu = lambda; ``gravity`` (downwards);
    ``act_strength`` the active stress of actuation 1; ``bound`` wall thickness (nodes);
    ``steps`` simulated steps; ``omega`` (rad/s) and ``n_sin_waves`` the controller's sines;
    ``weight_scale`` the standard deviation of the initial controller weights.
    """

    n_grid: int = 128
    dt: float = 1e-3
    p_vol: float = 1.0
    p_mass: float = 1.0
    E: float = 10.0
    gravity: float = 3.8
    act_strength: float = 4.0
    bound: int = 3
    steps: int = 1023
    omega: float = 20.0
    n_sin_waves: int = 4
    weight_scale: float = 0.01

    @property
    def dx(self) -> float:
        """Grid spacing: the unit square over ``n_grid`` cells."""
        return 1.0 / self.n_grid


def fill_box(
    x0: float, y0: float, w: float, h: float, dx: float
) -> tuple[np.ndarray, tuple[float, float]]:
    """Particles of one box as DiffTaichi fills it: ``2 * int(w / dx)`` by ``2 * int(h / dx)``
    at the centres of an even lattice over ``[x0, x0 + w] x [y0, y0 + h]``.

    Returns ``(points (n, 2), (spacing_x, spacing_y))`` in the box's units.
    """
    nx, ny = 2 * int(w / dx), 2 * int(h / dx)
    sx, sy = w / nx, h / ny
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    pts = np.stack([x0 + (i.ravel() + 0.5) * sx, y0 + (j.ravel() + 0.5) * sy], axis=1)
    return pts, (sx, sy)


def walker_particles(n_grid: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """The walker's particles on an ``n_grid``^2 unit-square grid.

    Every particle has the same mass and volume (DiffTaichi's ``p_mass`` and ``p_vol``), even
    though the boxes' spacings differ slightly (the body's 0.3 / 76, the legs' 0.05 / 12).

    Returns:
        ``x`` (P, 2) float64 positions and ``actuator`` (P,) int32 (-1 for the body, 0..3 for
        the legs), box by box in `BOXES` order. P = 2,976 at ``n_grid`` 128.
    """
    dx = 1.0 / n_grid
    xs, acts = [], []
    for bx, by, w, h, act in BOXES:
        pts, _ = fill_box(bx + OFFSET[0], by + OFFSET[1], w, h, dx)
        xs.append(pts)
        acts.append(np.full(len(pts), act, np.int32))
    return np.concatenate(xs), np.concatenate(acts)


def initial_weights(seed: int = 0, scale: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Controller parameters as DiffTaichi starts them: ``W`` (4, 4) ~ N(0, scale^2), ``b`` (4,)
    zeros (float64; ``seed`` fixes W)."""
    rng = np.random.default_rng(seed)
    return rng.standard_normal((N_ACTUATORS, 4)) * scale, np.zeros(N_ACTUATORS)


def sine_basis(steps: int, dt: float, omega: float = 20.0, n_waves: int = 4) -> np.ndarray:
    """``S[t, j] = sin(omega t dt + 2 pi j / n_waves)`` (omega in rad/s, dt in s) for the steps
    t = 0 .. steps - 1: shape (steps, n_waves)."""
    t = np.arange(steps)[:, None] * dt
    return np.sin(omega * t + 2.0 * np.pi * np.arange(n_waves)[None, :] / n_waves)


def controller(W: np.ndarray, b: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Actuation ``tanh(basis @ W^T + b)``: (steps, actuators), dimensionless in (-1, 1)."""
    return np.tanh(basis @ np.asarray(W).T + np.asarray(b)[None, :])


def controller_gradient(
    act: np.ndarray, grad_act: np.ndarray, basis: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Chain ``dL/d actuation`` (steps, actuators) through `controller` (whose output is
    ``act``): returns ``(dL/dW (actuators, n_waves), dL/db (actuators,))``."""
    pre = np.asarray(grad_act) * (1.0 - np.asarray(act) ** 2)
    return pre.T @ basis, pre.sum(axis=0)
