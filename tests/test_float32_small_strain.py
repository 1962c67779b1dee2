"""float32 keeps small strains (issue 19, item 3): the state stores ``H = F - I``.

A float32 step adds ``dt C F`` (~1e-7 for slow motion) to the deformation gradient; added to
``F ~ I`` it was rounded away, so a slow small-amplitude vibration came out stiffer, damped
several times more than in float64 and settled with an offset. Stored as ``H`` the increment
is kept. The vibration tests run a clamped cantilever (2D and 3D) from rest under gravity: it
oscillates about its static sag (tip amplitude ~1 mm in 2D, ~0.1 mm in 3D), and the first
mode's frequency, damping ratio and mean level are fitted over three periods in float32 and
float64. On the code that stored F (before this change) float32 was off by +1.4 % (2D) and
+2.8 % (3D) in frequency, with 4.6x and 3.1x float64's damping ratio.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp
from scipy.optimize import least_squares

from softsense.sensing import launch_sensor_readings, sensor_readings, sensor_readings_numpy
from softsense.sim import ModelBuilder, as_actuation, make_state
from softsense.sim.adjoint import CheckpointedRollout
from softsense.sim.solver import Grid, launch_step, rollout, zero_actuation
from softsense.sim.state import Control, empty_state_like

from .beam_helpers import cantilever

NU, RHO = 0.3, 1000.0
# dim: (grid res, span, thickness, clamp face in cells, Young's modulus in Pa)
BEAMS = {2: (48, 20, 4, 8, 1e8), 3: (24, 10, 4, 6, 3e8)}


def _beam(dim: int, precision: str):
    """The test cantilever of ``dim`` (`beam_helpers.cantilever`, sizes from BEAMS)."""
    res, span, thick, face, E = BEAMS[dim]
    return cantilever(dim, res, span, thick, face, E, NU, RHO, precision)


def _first_mode(dim: int, precision: str, periods: float = 3.0) -> tuple[float, ...]:
    """(angular frequency rad/s, damping ratio, mean level m, rms misfit / peak) of the tip's
    vertical motion, fitted as ``a + exp(-zeta w t) (b cos w t + c sin w t)`` over ``periods``
    periods."""
    res, span, thick, face, E = BEAMS[dim]
    model, state = _beam(dim, precision)
    x0 = state.x.numpy().astype(np.float64)
    tip = np.nonzero(x0[:, 0] > (face + span - 1) / res)[0]
    h, L = thick / res, span / res
    modulus = E / (1 - NU**2) if dim == 2 else E  # plane strain in 2D
    w_eb = 1.875104**2 * math.sqrt(modulus * h**2 / (12 * RHO)) / L**2  # Euler-Bernoulli
    steps = int(periods * 2 * math.pi / w_eb / model.dt)
    ys: list[float] = []
    rollout(model, state, steps=steps, callback=lambda s: ys.append(s.x.numpy()[tip, 1].mean()))
    y = np.asarray(ys, np.float64) - x0[tip, 1].mean()
    t = model.dt * np.arange(1, steps + 1)

    def residual(p: np.ndarray) -> np.ndarray:
        a, b, c, w, zeta = p
        return a + np.exp(-zeta * w * t) * (b * np.cos(w * t) + c * np.sin(w * t)) - y

    # Start from the best undamped fit on a frequency grid around the beam estimate (the
    # clamp and the grid move the measured frequency by up to ~30 %).
    def undamped(w: float) -> tuple[float, np.ndarray]:
        basis = np.stack([np.ones_like(t), np.cos(w * t), np.sin(w * t)], axis=1)
        coef, res_, *_ = np.linalg.lstsq(basis, y, rcond=None)
        return float(res_[0]), coef

    ws = np.linspace(0.5 * w_eb, 1.5 * w_eb, 401)
    w0 = ws[int(np.argmin([undamped(w)[0] for w in ws]))]
    coef = undamped(w0)[1]
    fit = least_squares(residual, [*coef, w0, 0.01], x_scale="jac")
    a, _, _, w, zeta = fit.x
    misfit = np.sqrt(np.mean(fit.fun**2)) / np.abs(y).max()
    return float(w), float(zeta), float(a), float(misfit)


@pytest.mark.parametrize("dim", [2, 3])
def test_float32_small_vibration_matches_float64(dim):
    w64, z64, a64, m64 = _first_mode(dim, "float64")
    w32, z32, a32, m32 = _first_mode(dim, "float32")
    print(
        f"{dim}D: w {w32:.4f} / {w64:.4f} rad/s ({100 * (w32 / w64 - 1):+.3f} %), damping ratio "
        f"{100 * z32:.4f} / {100 * z64:.4f} %, level {a32:.4e} / {a64:.4e} m, misfit {m32:.3f} / "
        f"{m64:.3f} (float32 / float64)"
    )
    # float64 sags and rings down in one damped mode (so the comparison is not vacuous).
    assert a64 < 0 and z64 > 0 and m64 < 0.05
    assert abs(w32 / w64 - 1) < 0.005
    assert z32 <= 2 * z64
    assert abs(a32 / a64 - 1) < 0.05  # no dead zone: it settles where float64 does
    assert m32 < 0.05  # and float32 is that one mode too, not rounding noise


@pytest.mark.parametrize("dim", [2, 3])
def test_a_tiny_strain_increment_is_kept_in_float32(dim):
    """One step with a uniform velocity gradient C: H = dt C, an increment ~1e-9 that rounds
    to 0 or to float32's spacing near 1 (1.2e-7) when added to F = I."""
    rng = np.random.default_rng(3)
    model, state = _beam(dim, "float32")
    n = model.num_particles
    C = np.broadcast_to(rng.uniform(-1e-4, 1e-4, (dim, dim)), (n, dim, dim)).copy()
    st = make_state(dim, model.scalar, state.x.numpy(), C=C)
    assert np.all(st.H.numpy() == 0) and np.all(st.F.numpy() == np.eye(dim))  # rest: H = 0
    out = empty_state_like(st)
    grid = Grid.allocate(model)
    grid.clear()
    launch_step(model, st, Control(zero_actuation(model)), out, grid)
    free = model.fixed.numpy() == 0
    want = model.dt * C[free].astype(np.float64)
    np.testing.assert_allclose(out.H.numpy()[free], want, rtol=1e-5, atol=0)
    # The readers: F = I + H, and the sensors read the strain from H, not from a rounded F.
    F = out.F.numpy()
    np.testing.assert_allclose(F, out.H.numpy() + np.eye(dim, dtype=np.float32), rtol=0, atol=0)
    strain = sensor_readings(out, numpy=True)[free, :dim]
    np.testing.assert_allclose(strain, np.einsum("pii->pi", want), rtol=1e-4, atol=0)
    ref = sensor_readings_numpy(None, out.C.numpy(), H=out.H.numpy())
    np.testing.assert_allclose(ref[free, :dim], strain, rtol=1e-5, atol=0)


def test_state_F_round_trip_and_the_sensors_refuse_it():
    F = np.array([[[1.0 + 1e-9, 2e-9], [0.0, 1.0 - 3e-9]]])
    st = make_state(2, wp.float32, np.full((1, 2), 0.5), F=F)
    np.testing.assert_allclose(st.H.numpy()[0], F[0] - np.eye(2), rtol=1e-6, atol=0)
    st.set_F(np.eye(2)[None] * 2.0)
    np.testing.assert_array_equal(st.H.numpy()[0], np.eye(2))
    np.testing.assert_array_equal(st.numpy()["F"][0], 2 * np.eye(2))
    out = wp.zeros((1, 4), dtype=wp.float32)
    with pytest.raises(ValueError, match="state.H"):
        launch_sensor_readings(st.F, st.C, out)
    launch_sensor_readings(st.H, st.C, out)
    np.testing.assert_allclose(out.numpy()[0, :2], [1.5, 1.5])  # 1/2 (F^T F - I) of F = 2 I
    with pytest.raises(ValueError, match="not both"):
        make_state(2, wp.float32, np.zeros((1, 2)), F=F, H=F)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("material", ["fixed_corotated", "neo_hookean"])
def test_gradient_wrt_initial_F_matches_finite_differences(dim, material):
    """dL/dF of the initial state (the adjoint of the stored H) against central differences,
    float64, from a strained start: |J - 1| spans both sides of log1p's series switch (0.01)
    and the rotations are finite, so every term formed from H is exercised."""
    steps, eps = 12, 1e-6
    b = ModelBuilder(dim=dim, res=16, dt=2e-4)
    b.add_box(
        [0.35, 0.3] + [0.35] * (dim - 2), [0.6, 0.5] + [0.6] * (dim - 2), group=0, material=material
    )
    model, state = b.finalize(precision="float64")
    rng = np.random.default_rng(7 + dim)
    n = model.num_particles
    F0 = np.eye(dim) + 0.02 * rng.normal(size=(n, dim, dim))
    jm1 = np.abs(np.linalg.det(F0) - 1)
    assert (jm1 < 0.01).any() and (jm1 > 0.01).any()
    x0 = state.x.numpy()
    weights = rng.normal(size=(n, dim))
    direction = rng.normal(size=(n, dim, dim))
    act = as_actuation(model, 0.3 * np.ones((steps, 1)))

    def loss(F: np.ndarray) -> tuple[float, CheckpointedRollout]:
        roll = CheckpointedRollout(model)
        out = roll.forward(make_state(dim, model.scalar, x0, F=F), act, observe=[steps])
        return float(np.sum(out[steps].x.numpy() * weights)), roll

    _, roll = loss(F0)
    ad = float(np.sum(roll.backward({steps: {"x": weights}}).state0["F"] * direction))
    fd = (loss(F0 + eps * direction)[0] - loss(F0 - eps * direction)[0]) / (2 * eps)
    assert abs(fd) > 1e-6
    print(f"{dim}D {material}: fd {fd:.8e} ad {ad:.8e} rel {abs(fd - ad) / abs(fd):.2e}")
    assert abs(fd - ad) < 1e-5 * abs(fd)


@pytest.mark.parametrize("degrees", [90.0, 135.0, 179.9, 180.0])
def test_a_rigid_rotation_past_90_degrees_is_stress_free_in_2d(degrees):
    """F = R(theta), a pure rotation, has zero fixed-corotated stress at any angle. The 2D
    ``R - I`` once used ``-b^2 / (r (a + r))`` everywhere, which divides by ~0 as theta nears
    180 degrees (a = 2 cos theta -> -r): a free tip turned over blew up (arm2d, gripper2d).
    One step of the rotated beam: finite, and every particle far from the clamp moves as the
    others do (gravity only: the stress, and so the elastic force, is zero up to rounding)."""
    model, state = _beam(2, "float32")
    t = math.radians(degrees)
    R = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    n = model.num_particles
    st = make_state(2, model.scalar, state.x.numpy(), F=np.broadcast_to(R, (n, 2, 2)).copy())
    out = empty_state_like(st)
    grid = Grid.allocate(model)
    grid.clear()
    launch_step(model, st, Control(zero_actuation(model)), out, grid)
    free = model.fixed.numpy() == 0
    v = out.v.numpy()[free].astype(np.float64)
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(out.H.numpy()))
    # Away from the clamp (its held nodes stop the particles next to it), only gravity acts.
    far = out.x.numpy()[free][:, 0] > 0.5
    # Rounding R(theta) to float32 leaves a strain of ~1e-7 (~10 Pa at E = 1e8 Pa: ~1e-5 m/s
    # in one step); a wrong R - I of order 1 would give ~1e8 Pa, m/s and more.
    g = v[far] - v[far].mean(axis=0)
    assert np.abs(g).max() < 1e-4
