"""Autodiff through the simulator against central finite differences (float64)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import warp as wp

from softsense.sim import Control, Grid, ModelBuilder, as_actuation, make_state
from softsense.sim.adjoint import CheckpointedRollout
from softsense.sim.solver import launch_step
from softsense.sim.state import empty_state_like
from softsense.sim.torch_bridge import simulate

from .conftest import block_scene

STEPS = 40
EPS = 1e-5


def _actuation(steps: int) -> np.ndarray:
    t = np.arange(steps)[:, None]
    return np.concatenate([0.6 * np.sin(0.2 * t), 0.4 * np.cos(0.15 * t)], axis=1)[:, None, :]


def _loss(model, state0, act_np, weights, k=None):
    roll = CheckpointedRollout(model, checkpoint_every=k)
    out = roll.forward(state0, as_actuation(model, act_np), observe=[STEPS])
    return float(np.sum(out[STEPS].x.numpy() * weights)), roll


@pytest.fixture
def setup(dim):
    model, state0 = block_scene(dim, dt=2e-4)
    model.requires_grad("E")
    rng = np.random.default_rng(dim)
    weights = rng.normal(size=(model.num_particles, dim))
    act = _actuation(STEPS)
    _, roll = _loss(model, state0, act, weights, k=7)
    grads = roll.backward({STEPS: {"x": weights}})
    return model, state0, act, weights, grads, rng


def _rel(fd: float, ad: float) -> float:
    return abs(fd - ad) / max(abs(fd), 1e-300)


def test_gradient_initial_velocity(setup):
    model, state0, act, weights, grads, rng = setup
    s = state0.numpy()
    direction = rng.normal(size=s["v"].shape)

    def f(e):
        st = make_state(model.dim, model.scalar, s["x"], s["v"] + e * direction)
        return _loss(model, st, act, weights)[0]

    fd = (f(EPS) - f(-EPS)) / (2 * EPS)
    ad = float(np.sum(grads.state0["v"] * direction))
    assert abs(fd) > 1e-6  # the loss really depends on v0
    assert _rel(fd, ad) < 1e-4


def test_gradient_youngs_modulus(setup):
    model, state0, act, weights, grads, _ = setup
    E0 = model.E.numpy().copy()

    def f(e):
        model.E.assign(E0 * (1 + e))
        try:
            return _loss(model, state0, act, weights)[0]
        finally:
            model.E.assign(E0)

    fd = (f(EPS) - f(-EPS)) / (2 * EPS)
    ad = float(np.sum(grads.params["E"] * E0))
    assert abs(fd) > 1e-8
    assert _rel(fd, ad) < 1e-4


@pytest.mark.parametrize("t,g", [(3, 0), (25, 1)])
def test_gradient_actuation(setup, t, g):
    model, state0, act, weights, grads, _ = setup

    def f(e):
        a = act.copy()
        a[t, 0, g] += e
        return _loss(model, state0, a, weights)[0]

    fd = (f(EPS) - f(-EPS)) / (2 * EPS)
    ad = float(grads.actuation[t, 0, g])
    assert abs(fd) > 1e-8
    assert _rel(fd, ad) < 1e-4


def test_checkpointed_equals_full_tape(setup):
    model, state0, act, weights, grads, _ = setup
    _, full = _loss(model, state0, act, weights, k=STEPS)
    assert full.segment_length == STEPS
    g_full = full.backward({STEPS: {"x": weights}})
    for f in "xvCF":
        np.testing.assert_allclose(grads.state0[f], g_full.state0[f], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(grads.actuation, g_full.actuation, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(grads.params["E"], g_full.params["E"], rtol=1e-12, atol=1e-20)


def test_checkpointed_equals_plain_warp_tape(setup):
    """Against an independent reference: one `wp.Tape` over every step, no recorded launches."""
    model, state0, act, weights, grads, _ = setup
    act_wp = as_actuation(model, act, requires_grad=True)
    states = [empty_state_like(state0, requires_grad=True) for _ in range(STEPS + 1)]
    states[0].assign(state0)
    grids = [Grid.allocate(model, requires_grad=True) for _ in range(STEPS)]
    model.E.grad.zero_()
    tape = wp.Tape()
    with tape:
        for t in range(STEPS):
            launch_step(model, states[t], Control(act_wp[t]), states[t + 1], grids[t])
    states[-1].x.grad.assign(weights)
    tape.backward()
    np.testing.assert_allclose(grads.state0["v"], states[0].v.grad.numpy(), rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(grads.actuation, act_wp.grad.numpy(), rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(grads.params["E"], model.E.grad.numpy(), rtol=1e-10, atol=1e-20)


def test_intermediate_observations_match_split_loss(setup):
    """A loss on an intermediate state gets the same gradient as the loss on a shorter run."""
    model, state0, act, weights, _, _ = setup
    roll = CheckpointedRollout(model, checkpoint_every=6)
    roll.forward(state0, as_actuation(model, act), observe=[15, STEPS])
    g = roll.backward({15: {"x": weights}})
    short = CheckpointedRollout(model, checkpoint_every=15)
    short.forward(state0, as_actuation(model, act[:15]), observe=[15])
    g_short = short.backward({15: {"x": weights}})
    np.testing.assert_allclose(g.state0["v"], g_short.state0["v"], rtol=1e-10, atol=1e-14)
    assert np.all(g.actuation[15:] == 0)


def test_torch_bridge_gradient_and_optimizer():
    """The torch bridge gives the adjoint's gradient and lets Adam lower a loss."""
    model, state0 = block_scene(2, dt=2e-4)
    s = state0.numpy()
    x0 = torch.tensor(s["x"])
    v0 = torch.tensor(s["v"])
    # Internal forces cannot move the centre of mass, but actuation changes the block's width.
    target = float(np.std(s["x"][:, 0])) - 0.002
    act = torch.zeros(STEPS, 1, 2, dtype=torch.float64, requires_grad=True)

    def loss_fn():
        x, _, _, _ = simulate(model, x0, v0, act, checkpoint_every=8)
        return (x[-1, :, 0].std(unbiased=False) - target) ** 2

    loss = loss_fn()
    loss.backward()
    # Same gradient as the adjoint called directly.
    x_final = simulate(model, x0, v0, act.detach())[0][-1]
    xs = x_final[:, 0].numpy()
    std = float(xs.std())
    roll = CheckpointedRollout(model, checkpoint_every=8)
    roll.forward(state0, as_actuation(model, np.zeros((STEPS, 1, 2))), observe=[STEPS])
    seed = np.zeros((model.num_particles, 2))
    # d/dx_i of (std - target)^2 = 2 (std - target) (x_i - mean) / (P std)
    seed[:, 0] = 2 * (std - target) * (xs - xs.mean()) / (model.num_particles * std)
    g = roll.backward({STEPS: {"x": seed}})
    np.testing.assert_allclose(act.grad.numpy(), g.actuation, rtol=1e-9, atol=1e-18)
    assert np.abs(g.actuation).max() > 0

    opt = torch.optim.Adam([act], lr=0.5)
    first = float(loss.detach())
    for _ in range(6):
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        opt.step()
    assert float(loss_fn().detach()) < 0.5 * first


def test_torch_controller_inside_rollout_gets_exact_gradients():
    """A torch MLP reads the state every 10 steps and sets the actuation: the gradient of a loss
    on the final state w.r.t. a controller weight matches central finite differences."""
    model, state0 = block_scene(2, dt=2e-4)
    s = state0.numpy()
    x0, v0 = torch.tensor(s["x"]), torch.tensor(s["v"])
    torch.manual_seed(0)
    ctrl = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2))
    ctrl = ctrl.double()
    centre = x0.mean(0)

    def loss_fn():
        x, v, C, F = x0, v0, None, None
        for _ in range(4):
            obs = torch.cat([(x.mean(0) - centre) * 100.0, v.mean(0)])
            act = ctrl(obs).reshape(1, 1, 2).expand(10, 1, 2)
            xs, vs, Cs, Fs = simulate(model, x, v, act, C0=C, F0=F)
            x, v, C, F = xs[-1], vs[-1], Cs[-1], Fs[-1]
        return x[:, 0].std(unbiased=False) + 0.3 * x[:, 1].std(unbiased=False)

    loss = loss_fn()
    loss.backward()
    weight = ctrl[2].weight
    ad = float(weight.grad[1, 3])
    with torch.no_grad():
        w0 = float(weight[1, 3])
        weight[1, 3] = w0 + EPS
        up = float(loss_fn())
        weight[1, 3] = w0 - EPS
        down = float(loss_fn())
        weight[1, 3] = w0
    fd = (up - down) / (2 * EPS)
    assert abs(fd) > 1e-10
    assert _rel(fd, ad) < 1e-4


@pytest.mark.parametrize("dim", [2, 3])
def test_gradients_finite_and_exact_with_ground_contact(dim):
    """A block resting on a frictional ground: tangential velocities are exactly zero at many
    nodes (the 3D friction uses |v_t| = sqrt(vx^2 + vz^2), whose derivative is infinite at 0),
    yet gradients stay finite and match finite differences."""
    b = ModelBuilder(dim=dim, res=16, friction=0.5, dt=2e-4)
    g0 = b.ground_height
    lo = [0.35, g0] + [0.35] * (dim - 2)
    hi = [0.6, g0 + 0.15] + [0.6] * (dim - 2)
    b.add_box(lo, hi, group=0)
    model, state0 = b.finalize(precision="float64")
    act = 0.5 * np.ones((STEPS, 1, 1))
    rng = np.random.default_rng(0)
    weights = rng.normal(size=(model.num_particles, dim))
    _, roll = _loss(model, state0, act, weights)
    grads = roll.backward({STEPS: {"x": weights}})
    assert np.all(np.isfinite(grads.actuation)) and np.all(np.isfinite(grads.state0["v"]))

    def f(e):
        a = act.copy()
        a[10, 0, 0] += e
        return _loss(model, state0, a, weights)[0]

    fd = (f(EPS) - f(-EPS)) / (2 * EPS)
    assert abs(fd) > 1e-10
    assert _rel(fd, float(grads.actuation[10, 0, 0])) < 1e-4
