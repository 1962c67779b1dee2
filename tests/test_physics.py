"""Physics checks: conservation laws, closed forms and contact."""

from __future__ import annotations

import numpy as np
import pytest

from softsense.sim import Control, Grid, ModelBuilder, as_actuation, rollout, step, zero_actuation
from softsense.sim.state import empty_state_like

from .conftest import block_scene

NO_GRAVITY = {2: (0.0, 0.0), 3: (0.0, 0.0, 0.0)}


def test_grid_mass_equals_particle_mass(dim):
    model, state = block_scene(dim)
    grid = Grid.allocate(model)
    out = empty_state_like(state)
    step(model, state, Control(zero_actuation(model)), out, grid)
    total = model.mass.numpy().sum()
    assert grid.m.numpy().sum() == pytest.approx(total, rel=1e-12)


def _momentum(model, state):
    return (model.mass.numpy()[:, None] * state.v.numpy()).sum(axis=0)


def test_linear_momentum_conserved(dim):
    """No gravity, no wall contact: P2G/G2P and internal (elastic + active) forces conserve
    total momentum up to round-off."""
    model, state = block_scene(dim, res=32, gravity=NO_GRAVITY[dim])
    rng = np.random.default_rng(1)
    v0 = rng.normal(scale=0.05, size=(model.num_particles, dim)) + 0.3
    state.v.assign(v0)
    p0 = _momentum(model, state)
    t = np.arange(200)[:, None]
    act = as_actuation(model, np.concatenate([np.sin(0.1 * t), np.cos(0.1 * t)], axis=1))
    final = rollout(model, state, act)
    p1 = _momentum(model, final)
    assert np.linalg.norm(p1 - p0) <= 1e-5 * np.linalg.norm(p0)


def _angular_momentum_2d(model, state, D):
    """APIC angular momentum: sum m (x cross v) + m D (C10 - C01), D = dx^2/4 (quadratic)."""
    m = model.mass.numpy()
    x, v, C = state.x.numpy(), state.v.numpy(), state.C.numpy()
    orbital = x[:, 0] * v[:, 1] - x[:, 1] * v[:, 0]
    spin = D * (C[:, 1, 0] - C[:, 0, 1])
    return float(np.sum(m * (orbital + spin)))


def test_spinning_block_keeps_angular_momentum():
    """APIC transfers conserve angular momentum exactly; what remains is the O(dt) error of the
    explicit position update. For omega = 2 rad/s, dt = 2e-4 s and 1000 steps (omega t = 0.4 rad)
    that drift is of order omega * dt * N * omega * dt ~ 1.6e-4 relative; we allow 1e-3."""
    model, state = block_scene(2, res=32, gravity=NO_GRAVITY[2], dt=2e-4, groups=False)
    x = state.x.numpy()
    c = x.mean(axis=0)
    omega = 2.0
    r = x - c
    state.v.assign(omega * np.stack([-r[:, 1], r[:, 0]], axis=1))
    state.C.assign(np.broadcast_to(np.array([[0.0, -omega], [omega, 0.0]]), (len(x), 2, 2)))
    D = model.dx**2 / 4
    L0 = _angular_momentum_2d(model, state, D)
    final = rollout(model, state, steps=1000)
    L1 = _angular_momentum_2d(model, final, D)
    assert abs(L1 - L0) <= 1e-3 * abs(L0)
    # ...and the block really turned: the centroid-relative frame rotated by ~omega * t.
    r1 = final.x.numpy() - final.x.numpy().mean(axis=0)
    cross = r[:, 0] * r1[:, 1] - r[:, 1] * r1[:, 0]
    angle = np.arctan2(cross.sum(), (r * r1).sum())
    assert angle == pytest.approx(omega * 1000 * model.dt, rel=0.05)


def test_free_fall_matches_closed_form(dim):
    """Before contact the body is stress free and falls as x0 + v0 t - g t^2 / 2. Symplectic
    Euler gives x_n = x0 + v0 t - g t (t + dt) / 2 exactly, so the tolerance is g dt t / 2."""
    model, state = block_scene(dim, res=32, groups=False, dt=2e-4)
    v0 = np.zeros(dim)
    v0[0], v0[1] = 0.2, 0.5
    state.v.assign(np.broadcast_to(v0, (model.num_particles, dim)))
    x0 = state.x.numpy().mean(axis=0)
    steps = 800
    final = rollout(model, state, steps=steps)
    t = steps * model.dt
    g = np.array(model.gravity)
    expected = x0 + v0 * t + 0.5 * g * t**2
    got = final.x.numpy().mean(axis=0)
    tol = 0.5 * 9.8 * model.dt * t * 1.001 + 1e-9
    assert np.all(np.abs(got - expected) <= tol)
    assert got[1] < x0[1] - 0.01  # it did fall, visibly


def test_block_dropped_on_ground_comes_to_rest(dim):
    """An elastic block dropped from 5 cm settles on the ground without sinking through it.

    MLS-MPM with APIC is nearly non-dissipative, so the block rings for a while after impact;
    contact (inelastic at the grid) and friction drain the energy within about 3 s."""
    res = 32 if dim == 2 else 24
    b = ModelBuilder(dim=dim, res=res, friction=0.8)
    dx = b.dx
    ground = b.ground_height
    drop = 0.05
    lo = [0.35, ground + drop] + [0.35] * (dim - 2)
    hi = [0.6, ground + drop + 0.15] + [0.6] * (dim - 2)
    b.add_box(lo, hi, E=3e4)
    model, state = b.finalize(precision="float32")
    mass = model.mass.numpy()
    released = mass.sum() * 9.8 * drop  # potential energy turned into motion at impact (J)
    samples: list[tuple[float, float]] = []

    def record(s):
        if s.step % 25 == 0:
            v = s.v.numpy()
            samples.append(
                (float(s.x.numpy()[:, 1].min()), float(0.5 * (mass * (v**2).sum(1)).sum()))
            )

    steps = int(3.5 / model.dt)
    rollout(model, state, steps=steps, callback=record)
    lowest = np.array([m for m, _ in samples])
    kinetic = np.array([k for _, k in samples])
    assert lowest.min() >= ground - dx  # never sinks more than one grid cell
    assert lowest[-1] < ground + 0.25 * dx  # it did land
    tail = kinetic[int(len(kinetic) * 6 / 7) :]  # the last 0.5 s
    assert tail.mean() < 0.01 * released


def test_clamped_particles_do_not_move():
    b = ModelBuilder(dim=2, res=32, gravity=(0.0, -9.8))
    b.add_box((0.3, 0.3), (0.4, 0.4), fixed=True)
    b.add_box((0.4, 0.3), (0.7, 0.4), group=0, fiber=(1.0, 0.0))
    model, state = b.finalize(precision="float64")
    fixed = model.fixed.numpy() == 1
    act = as_actuation(model, 0.5 * np.sin(0.05 * np.arange(1500))[:, None])
    final = rollout(model, state, act)
    np.testing.assert_array_equal(final.x.numpy()[fixed], state.x.numpy()[fixed])
    # The free part is held up by the clamp (a cantilever), not falling freely.
    free_y = final.x.numpy()[~fixed][:, 1]
    t = 1500 * model.dt
    assert free_y.mean() > state.x.numpy()[~fixed][:, 1].mean() - 0.25 * 9.8 * t**2


@pytest.mark.parametrize("friction", [0.0, 0.3, float("inf")])
def test_ground_friction(friction):
    """A block sliding on the ground: frictionless keeps its speed, Coulomb friction
    decelerates at about mu g, sticky stops it."""
    b = ModelBuilder(dim=2, res=64, friction=friction)
    g0 = b.ground_height
    b.add_box((0.2, g0), (0.4, g0 + 0.05), v=(1.0, 0.0), E=1e5)
    model, state = b.finalize(precision="float32")
    steps = int(0.2 / model.dt)
    final = rollout(model, state, steps=steps)
    vx = final.v.numpy()[:, 0].mean()
    if friction == 0.0:
        assert vx > 0.95
    elif np.isinf(friction):
        assert vx < 0.5  # the bottom layer sticks; the rest is dragged to a near stop
    else:
        expected = 1.0 - friction * 9.8 * 0.2
        assert vx == pytest.approx(expected, abs=0.15)


def test_actuation_contracts_fiber():
    """Positive actuation contracts the material along its fiber (no gravity)."""
    b = ModelBuilder(dim=2, res=32, gravity=(0.0, 0.0))
    b.add_box((0.3, 0.3), (0.6, 0.45), group=0, fiber=(1.0, 0.0))
    model, state = b.finalize()
    width0 = np.ptp(state.x.numpy()[:, 0])
    final = rollout(model, state, as_actuation(model, np.full((300, 1), 0.5)))
    assert np.ptp(final.x.numpy()[:, 0]) < width0 - 0.2 * model.dx
    F = final.F.numpy()
    assert np.median(F[:, 0, 0]) < 1.0


@pytest.mark.parametrize("material", ["fixed_corotated", "neo_hookean"])
def test_rest_state_is_stress_free_and_rotation_invariant(material):
    """A rigidly rotated, unstrained block stays unstrained: no spurious stress."""
    b = ModelBuilder(dim=3, res=16, gravity=(0.0, 0.0, 0.0))
    b.add_box((0.35, 0.35, 0.35), (0.6, 0.6, 0.6), material=material)
    model, state = b.finalize(precision="float64")
    th = 0.7
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    state.set_F(np.broadcast_to(R, (model.num_particles, 3, 3)))
    final = rollout(model, state, steps=20)
    assert np.abs(final.v.numpy()).max() < 1e-9


def test_two_materials_share_one_grid():
    """A soft block dropped on a 25x stiffer one comes to rest on it: the bodies interact only
    through the shared grid, so the soft one deforms more and neither passes the other.

    Grid-based contact acts wherever the two bodies' 3-node stencils overlap, so at rest the
    outermost particle rows sit about 1.5 cells apart (measured 1.4 cells at res 32, 1.8 at 64);
    we require 0 < gap < 2.5 cells: separated, yet supported."""
    b = ModelBuilder(dim=2, res=32, friction=0.8)
    g0 = b.ground_height
    stiff = b.add_box((0.3, g0), (0.6, g0 + 0.1), E=5e5)
    soft = b.add_box((0.35, g0 + 0.14), (0.55, g0 + 0.24), E=2e4)
    model, state = b.finalize(precision="float32")
    x0 = state.x.numpy()
    gap0 = x0[soft, 1].min() - x0[stiff, 1].max()
    final = rollout(model, state, steps=int(1.0 / model.dt))
    x, v, F = final.x.numpy(), final.v.numpy(), final.F.numpy()
    gap = x[soft, 1].min() - x[stiff, 1].max()
    assert 0 < gap < 2.5 * model.dx
    assert gap < gap0 - 0.25 * model.dx  # it did come down onto the stiff block
    assert np.abs(v[soft]).max() < 0.01  # and rests there
    # Vertical compression under the load: about rho g h / (2E) = 2.5% for the soft block on
    # top and rho g (h/2 + load) / E = 0.2% for the stiff one below it.
    compression = 1.0 - F[:, 1, 1]
    assert compression[soft].mean() > 3 * compression[stiff].mean() > 0


def test_non_finite_off_diagonal_affine_velocity_is_caught(dim):
    """G2P flags a particle whose new C has a non-finite *off-diagonal* entry while x, v and
    the trace of C stay finite, in 2D and in 3D alike (one finiteness rule: every entry)."""
    import warp as wp

    from softsense.sim import NonFiniteStateError
    from softsense.sim.solver import check_errors, step_launch_specs

    res = 16
    b = ModelBuilder(dim=dim, res=res, gravity=NO_GRAVITY[dim])
    b.add_particles(np.full((1, dim), 0.5))  # x / dx = 8: stencil base 7, fx = 1 on every axis
    model, state = b.finalize(precision="float32")
    out = empty_state_like(state)
    grid = Grid.allocate(model)
    # A grid velocity v_x = G (j - 7) along y: the particle gets v_x = G (finite in float32),
    # dv_x/dy = G / dx = 16 G overflows to inf, and dv_x/dx = 0 keeps the trace finite.
    big = 1e38
    v = np.zeros((res,) * dim + (dim,), np.float32)
    v[:, 7:10, ..., 0] = big * np.arange(3, dtype=np.float32).reshape((1, 3) + (1,) * (dim - 2))
    grid.v.assign(v.reshape(-1, dim))
    g2p = step_launch_specs(model, state, Control(zero_actuation(model)), out, grid)[2]
    wp.launch(g2p.kernel, dim=g2p.dim, inputs=g2p.inputs, outputs=g2p.outputs)
    C = out.C.numpy()[0]
    assert np.isinf(C[0, 1]) and np.isfinite(np.trace(C))
    assert np.all(np.isfinite(out.x.numpy())) and np.all(np.isfinite(out.v.numpy()))
    with pytest.raises(NonFiniteStateError) as info:
        check_errors(grid.err, 0, model.num_particles)
    assert info.value.particle == 0 and info.value.step == 0
