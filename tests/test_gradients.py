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


def _count_state_reads(monkeypatch) -> list:
    """Record the dtype of every ``wp.array.numpy()`` call on a vec/mat array (state data)."""
    reads = []
    original = wp.array.numpy

    def counting(self):
        if wp.types.type_is_vector(self.dtype) or wp.types.type_is_matrix(self.dtype):
            reads.append(self.dtype)
        return original(self)

    monkeypatch.setattr(wp.array, "numpy", counting)
    return reads


def test_adjoint_crosses_checkpoint_segments_on_the_device(monkeypatch):
    """With 6 checkpoint segments, backward reads state adjoints to the host only to add the
    NumPy seed and for its result (x, v, C, F once each), not once per segment;
    backward_arrays with a Warp seed not at all, and both give the same numbers."""
    model, state0 = block_scene(2, dt=2e-4)
    act = as_actuation(model, _actuation(STEPS))
    seed = np.random.default_rng(0).normal(size=(model.num_particles, 2))
    roll = CheckpointedRollout(model, checkpoint_every=7)
    roll.forward(state0, act, observe=[STEPS])
    reads = _count_state_reads(monkeypatch)
    on_host = roll.backward({STEPS: {"x": seed}})
    assert len(reads) == 1 + 4  # the seed's field, then the four fields of the result
    roll.forward(state0, act, observe=[STEPS])  # reads the initial state (its check)
    reads.clear()
    vec = wp.types.vector(length=2, dtype=wp.float64)
    seed_wp = wp.array(seed, dtype=vec, device=model.device)
    on_device = roll.backward_arrays({STEPS: {"x": seed_wp}})
    assert reads == []
    assert all(isinstance(a, wp.array) for a in on_device.state0.values())
    monkeypatch.undo()
    for f in ("x", "v", "C", "F"):
        np.testing.assert_array_equal(on_device.state0[f].numpy(), on_host.state0[f])
    np.testing.assert_array_equal(on_device.actuation.numpy(), on_host.actuation)
    # Fresh arrays: a later backward does not overwrite a result already handed out.
    before = on_device.state0["x"].numpy().copy()
    roll.forward(state0, act, observe=[STEPS])
    roll.backward({STEPS: {"x": 2 * seed}})
    np.testing.assert_array_equal(on_device.state0["x"].numpy(), before)


def test_torch_bridge_does_not_go_through_numpy(monkeypatch):
    """Tensors cross to Warp with wp.from_torch and back with wp.to_torch: neither the forward
    nor the backward pass of `simulate` calls ``Tensor.numpy``."""
    model, state0 = block_scene(2, dt=2e-4)
    s = state0.numpy()
    x0 = torch.tensor(s["x"], requires_grad=True)
    v0 = torch.tensor(s["v"])
    act = torch.full((STEPS, 1, 2), 0.3, dtype=torch.float64, requires_grad=True)

    def refuse(self, *args, **kwargs):
        raise AssertionError("the torch bridge called Tensor.numpy()")

    monkeypatch.setattr(torch.Tensor, "numpy", refuse)
    x, _, _, _ = simulate(model, x0, v0, act, checkpoint_every=8)
    (x[-1] ** 2).sum().backward()
    monkeypatch.undo()
    assert x0.grad.shape == x0.shape and act.grad.shape == act.shape
    assert torch.isfinite(act.grad).all() and act.grad.abs().max() > 0


def test_torch_bridge_converts_dtypes_and_keeps_its_own_inputs():
    """float32 tensors drive a float64 model (and the gradients come back as float32); the
    actuation changed in place after the forward pass does not change the gradient."""
    model, state0 = block_scene(2, dt=2e-4)
    s = state0.numpy()
    x0, v0 = torch.tensor(s["x"]), torch.tensor(s["v"])
    a64 = torch.tensor(_actuation(STEPS), requires_grad=True)
    x, _, _, _ = simulate(model, x0, v0, a64, checkpoint_every=8)
    (x[-1] ** 2).sum().backward()
    a32 = a64.detach().float().requires_grad_(True)
    x32, _, _, _ = simulate(model, x0.float(), v0.float(), a32, checkpoint_every=8)
    assert x32.dtype == torch.float32
    np.testing.assert_allclose(x32.detach().numpy(), x.detach().numpy(), rtol=1e-6)
    a_mut = a64.detach().clone().requires_grad_(True)
    x_mut, _, _, _ = simulate(model, x0, v0, a_mut, checkpoint_every=8)
    with torch.no_grad():
        a_mut.add_(0.5)  # in place, between forward and backward
    (x_mut[-1] ** 2).sum().backward()
    torch.testing.assert_close(a_mut.grad, a64.grad, rtol=0, atol=0)
    (x32[-1] ** 2).sum().backward()
    assert a32.grad.dtype == torch.float32
    np.testing.assert_allclose(a32.grad.numpy(), a64.grad.numpy(), rtol=1e-4, atol=1e-12)
