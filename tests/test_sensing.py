"""Strain sensors (`softsense.sensing`): readings, their derivatives, candidates and noise."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from softsense.sensing import (
    CHANNEL_NAMES,
    NoiseModel,
    candidate_rest_positions,
    channel_names,
    channel_std,
    choose_candidates,
    launch_sensor_readings,
    num_channels,
    sensor_readings,
    sensor_readings_numpy,
)
from softsense.sim import Control, Grid, as_actuation, make_state, rollout
from softsense.sim.solver import launch_step
from softsense.sim.state import empty_state_like
from softsense.sim.types import scalar_type

from .conftest import block_scene

EPS64 = float(np.finfo(np.float64).eps)


def _paper_formulas(F: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Independent float64 reference: the paper's formulas verbatim, diagonals concatenated."""
    F = np.asarray(F, np.float64)
    C = np.asarray(C, np.float64)
    d = F.shape[-1]
    Ft = np.swapaxes(F, -1, -2)
    S = 0.5 * (Ft @ F - np.eye(d))
    dS = 0.5 * Ft @ (np.swapaxes(C, -1, -2) + C) @ F
    return np.concatenate(
        [np.diagonal(S, axis1=-2, axis2=-1), np.diagonal(dS, axis1=-2, axis2=-1)], axis=-1
    )


def _rotation(dim: int, rng: np.random.Generator) -> np.ndarray:
    if dim == 2:
        a = rng.uniform(0, 2 * np.pi)
        return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _skew(dim: int, rng: np.random.Generator) -> np.ndarray:
    A = rng.normal(size=(dim, dim))
    return A - A.T


def _random_state(dim, precision, num, seed, requires_grad=False):
    rng = np.random.default_rng(seed)
    F = np.eye(dim) + 0.3 * rng.normal(size=(num, dim, dim))
    C = 5.0 * rng.normal(size=(num, dim, dim))
    x = rng.uniform(0.3, 0.6, size=(num, dim))
    st = make_state(dim, scalar_type(precision), x, F=F, C=C, requires_grad=requires_grad)
    return st, F, C


# --------------------------------------------------------------------------------------------
# Channel layout


def test_channel_layout_names():
    assert channel_names(2) == ["strain_xx", "strain_yy", "rate_xx", "rate_yy"]
    assert channel_names(3) == [
        "strain_xx",
        "strain_yy",
        "strain_zz",
        "rate_xx",
        "rate_yy",
        "rate_zz",
    ]
    assert CHANNEL_NAMES[2] == tuple(channel_names(2))
    assert num_channels(2) == 4 and num_channels(3) == 6
    with pytest.raises(ValueError, match="dim must be 2 or 3"):
        channel_names(4)


def test_channel_order_strain_first_then_rate(dim):
    """A pure stretch of 10% along x with a stretch rate along y lands in the named slots."""
    n = 3
    F = np.broadcast_to(np.eye(dim), (n, dim, dim)).copy()
    F[:, 0, 0] = 1.1
    C = np.zeros((n, dim, dim))
    C[:, 1, 1] = 2.0  # 1/s
    st = make_state(dim, wp.float64, np.full((n, dim), 0.5), F=F, C=C)
    r = sensor_readings(st).numpy()
    assert r.shape == (n, 2 * dim)
    names = channel_names(dim)
    expected = dict.fromkeys(names, 0.0)
    expected["strain_xx"] = 0.5 * (1.1**2 - 1)  # Green strain of a 10% stretch: 0.105
    expected["rate_yy"] = 2.0  # F = I: dS/dt = sym(C)
    np.testing.assert_allclose(r, np.tile([expected[k] for k in names], (n, 1)), atol=1e-15)


# --------------------------------------------------------------------------------------------
# Zero readings at rest and under rigid motion


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_block_at_rest_reads_zero(dim, precision):
    model, state = block_scene(dim, precision=precision)
    r = sensor_readings(state)
    assert r.shape == (model.num_particles, 2 * dim)
    assert r.dtype == model.scalar
    # F = I and C = 0 exactly, and S is computed from H = F - I = 0: exactly zero, not ~eps.
    assert np.all(r.numpy() == 0.0)


def test_rigid_rotation_and_spin_read_zero(dim):
    """F = R (a rotation), C = W (skew: a rigid spin): S = 1/2 (R^T R - I) = 0 and
    dS/dt = 1/2 R^T (W^T + W) R = 0, to rounding (1e-12 in float64)."""
    model, state = block_scene(dim, precision="float64")
    rng = np.random.default_rng(7)
    R = _rotation(dim, rng)
    W = 3.0 * _skew(dim, rng)  # 1/s
    p = model.num_particles
    s = state.numpy()
    rigid = make_state(
        dim,
        wp.float64,
        s["x"],
        F=np.broadcast_to(R, (p, dim, dim)),
        C=np.broadcast_to(W, (p, dim, dim)),
    )
    r = sensor_readings(rigid).numpy()
    assert r.shape == (p, 2 * dim)
    assert np.abs(r).max() < 1e-12
    assert np.abs(sensor_readings_numpy(rigid.F.numpy(), rigid.C.numpy())).max() < 1e-12
    # Material-frame invariance: a stretch U followed by the rotation reads like U alone, and
    # it is not zero (so the check above is not vacuous).
    U = np.diag([1.2] + [0.9] * (dim - 1))
    stretched = make_state(dim, wp.float64, s["x"], F=np.broadcast_to(R @ U, (p, dim, dim)))
    got = sensor_readings(stretched).numpy()
    want = np.concatenate([0.5 * (np.diag(U) ** 2 - 1), np.zeros(dim)])
    np.testing.assert_allclose(got, np.tile(want, (p, 1)), atol=1e-12)
    assert np.abs(got).max() > 0.1


# --------------------------------------------------------------------------------------------
# Kernel against the formulas


@pytest.mark.parametrize("precision", ["float32", "float64"])
def test_kernel_matches_numpy_formulas(dim, precision):
    """Warp kernel, NumPy implementation and the paper's formulas agree on random F, C.

    Tolerance: each output is a short sum of products; its rounding error in precision ``eps``
    is at most ~n eps times the sum of the absolute values of its terms (n = number of
    operations in the chain, <= 4 d + 4 here), so the bound is scaled per entry by that sum.
    """
    st, F, C = _random_state(dim, precision, 257, seed=dim)
    # The reference uses the values the kernel sees (rounded to the precision): H = F - I, as
    # the state stores it.
    Fq = st.H.numpy().astype(np.float64) + np.eye(dim)
    Cq = st.C.numpy().astype(np.float64)
    ref = _paper_formulas(Fq, Cq)
    absF = np.abs(Fq)
    abs_terms = np.concatenate(
        [
            0.5 * (np.einsum("pka,pka->pa", absF, absF) + 1.0),
            np.einsum("pka,pkl,pla->pa", absF, np.abs(Cq) + np.abs(np.swapaxes(Cq, 1, 2)), absF),
        ],
        axis=1,
    )
    eps = float(np.finfo(precision).eps)
    tol = (4 * dim + 4) * eps * abs_terms

    got = sensor_readings(st).numpy()
    assert got.dtype == np.dtype(precision)
    assert np.all(np.abs(got - ref) <= tol)
    npy = sensor_readings_numpy(None, st.C.numpy(), H=st.H.numpy())
    assert npy.dtype == np.dtype(precision) and npy.shape == (257, 2 * dim)
    assert np.all(np.abs(npy - ref) <= tol)
    # From F = I + H (rounded once more to the precision) within the same bound.
    npy_F = sensor_readings_numpy(st.F.numpy(), st.C.numpy())
    assert npy_F.dtype == np.dtype(precision)
    assert np.all(np.abs(npy_F - ref) <= tol)
    # The check has teeth: the rate with C instead of its symmetric part is far off.
    wrong = _paper_formulas(Fq, 2 * Cq)
    assert np.abs(got - wrong).max() > 1e3 * tol.max()


def test_numpy_readings_keep_leading_axes():
    st, F, C = _random_state(3, "float64", 10, seed=3)
    frames_F = np.stack([F, F[::-1]])  # (T=2, P, 3, 3)
    frames_C = np.stack([C, C[::-1]])
    r = sensor_readings_numpy(frames_F, frames_C)
    assert r.shape == (2, 10, 6)
    np.testing.assert_allclose(r[1], sensor_readings_numpy(F[::-1], C[::-1]), rtol=0, atol=0)
    with pytest.raises(ValueError, match="C must have the shape of F"):
        sensor_readings_numpy(F, C[:, :2, :2])


# --------------------------------------------------------------------------------------------
# Indices and output arrays


def test_indices_select_the_right_particles(dim):
    st, F, C = _random_state(dim, "float64", 40, seed=11)
    full = sensor_readings(st).numpy()
    idx = np.array([17, 0, 39, 17, 5])
    np.testing.assert_array_equal(sensor_readings(st, idx).numpy(), full[idx])
    idx_wp = wp.array(idx.astype(np.int32), dtype=wp.int32)
    out = wp.zeros((5, 2 * dim), dtype=wp.float64)
    ret = sensor_readings(st, idx_wp, out=out)
    assert ret is out
    np.testing.assert_array_equal(out.numpy(), full[idx])
    # The low-level launch writes the same rows.
    out2 = wp.zeros((5, 2 * dim), dtype=wp.float64)
    launch_sensor_readings(st.H, st.C, out2, idx_wp)
    np.testing.assert_array_equal(out2.numpy(), full[idx])
    # A recorded launch (for replay loops) runs only when launched.
    out3 = wp.zeros((5, 2 * dim), dtype=wp.float64)
    cmd = launch_sensor_readings(st.H, st.C, out3, idx_wp, record_cmd=True)
    assert np.all(out3.numpy() == 0)
    cmd.launch()
    np.testing.assert_array_equal(out3.numpy(), full[idx])
    with pytest.raises(ValueError, match="outside"):
        sensor_readings(st, np.array([0, 40]))
    with pytest.raises(ValueError, match="out must be a 2-D array of shape"):
        sensor_readings(st, idx, out=wp.zeros((4, 2 * dim), dtype=wp.float64))
    with pytest.raises(ValueError, match="dtype"):
        sensor_readings(st, idx, out=wp.zeros((5, 2 * dim), dtype=wp.float32))


# --------------------------------------------------------------------------------------------
# Strain rate = time derivative of strain along a simulated trajectory


def test_strain_rate_is_time_derivative_of_strain(dim):
    """Along an actuated float64 rollout, the analytic rate is the derivative of the strain.

    MLS-MPM advances ``F_{n+1} = (I + dt C_n) F_n``, hence exactly
    ``(S_{n+1} - S_n) / dt = 1/2 F_n^T (C_n^T + C_n) F_n + dt/2 F_n^T C_n^T C_n F_n``, i.e.
    per channel ``fwd_n = r_n + dt/2 q_n`` with ``q_n,a = |C_n F_n e_a|^2 >= 0``. So
    (1) the forward difference exceeds the rate by ``dt/2 q_n`` to rounding, and
    (2) ``0 <= fwd_n - r_n <= dt/2 |C_n|^2 |F_n e_a|^2``: the relative error to the rate's scale
        ``|C| |F e_a|^2`` is at most ``dt |C| / 2`` (a few 1e-3 here).
    (3) The central difference ``(S_{n+1} - S_{n-1}) / (2 dt)`` is the mean of two forward
        differences, ``(r_n + r_{n-1}) / 2 + dt/4 (q_n + q_{n-1})``: it differs from the rate at
        ``t_n`` by at most ``|r_n - r_{n-1}| / 2 + dt/4 (q_n + q_{n-1})`` (both O(dt): the
        explicit update makes the rate of step n the slope over [t_n, t_{n+1}]).
    Rounding: a strain difference carries ~4 eps (1 + |S|) of error, divided by dt.
    """
    steps = 300
    model, state = block_scene(dim, precision="float64", gravity=(0.0,) * dim)
    t = np.arange(steps) * model.dt
    act = np.stack([0.5 * np.sin(2 * np.pi * 3 * t), 0.5 * np.cos(2 * np.pi * 2 * t)], axis=1)
    Fs, Cs = [state.F.numpy().copy()], [state.C.numpy().copy()]

    def record(s):
        Fs.append(s.F.numpy().copy())
        Cs.append(s.C.numpy().copy())

    rollout(model, state, as_actuation(model, act), callback=record)
    F, C = np.array(Fs), np.array(Cs)  # (T + 1, P, d, d)
    readings = sensor_readings_numpy(F, C)
    S, r = readings[..., :dim], readings[..., dim:]
    assert np.abs(r).max() > 1.0  # the block really deforms (1/s)
    dt = model.dt
    rounding = 8 * EPS64 * (1 + np.abs(S).max()) / dt

    q = np.sum(np.einsum("npkl,npla->npka", C, F) ** 2, axis=-2)  # |C F e_a|^2, (T + 1, P, d)
    fwd = (S[1:] - S[:-1]) / dt
    excess = fwd - r[:-1]
    np.testing.assert_allclose(excess, 0.5 * dt * q[:-1], rtol=0, atol=rounding)  # (1)
    c_norm2 = np.sum(C**2, axis=(-2, -1))[..., None]  # Frobenius >= spectral norm, squared
    col2 = np.sum(F**2, axis=-2)
    assert np.all(excess >= -rounding)  # (2)
    assert np.all(excess <= 0.5 * dt * (c_norm2 * col2)[:-1] + rounding)
    assert np.abs(excess).max() > 1e3 * rounding  # the O(dt) term is resolved, not noise

    central = (S[2:] - S[:-2]) / (2 * dt)
    bound = 0.5 * np.abs(r[1:-1] - r[:-2]) + 0.25 * dt * (q[1:-1] + q[:-2]) + rounding  # (3)
    assert np.all(np.abs(central - r[1:-1]) <= bound)
    # Measured on this coarse scene: bound and error ~7% of |r| globally (rms), i.e. the rate
    # changes ~15% per step; the forward-difference excess is <= dt |C| / 2 ~ 2% of the scale.


# --------------------------------------------------------------------------------------------
# Gradients


def test_gradient_matches_finite_differences(dim):
    """d(sum(readings * W))/dF and /dC through a wp.Tape equal central differences (the tape
    gives the adjoint of the stored H = F - I, which is dL/dF).

    The readings are quadratic in F and linear in C, so central differences have no truncation
    error: only rounding, ~eps |L| / h = 1e-16 * 1e2 / 1e-4 ~ 1e-10; tolerance 1e-7.
    """
    n = 4
    st, F, C = _random_state(dim, "float64", n, seed=5, requires_grad=True)
    idx = wp.array(np.array([3, 1, 2], np.int32), dtype=wp.int32)
    W = np.random.default_rng(1).normal(size=(3, 2 * dim))
    out = wp.zeros((3, 2 * dim), dtype=wp.float64, requires_grad=True)
    tape = wp.Tape()
    with tape:
        launch_sensor_readings(st.H, st.C, out, idx)
    tape.backward(grads={out: wp.array(W, dtype=wp.float64)})
    gF, gC = st.H.grad.numpy(), st.C.grad.numpy()
    assert sensor_readings(st).requires_grad  # allocated outputs can join a tape
    assert np.all(gF[0] == 0) and np.all(gC[0] == 0)  # particle 0 has no sensor

    def loss(Fv, Cv):
        s = make_state(dim, wp.float64, st.x.numpy(), F=Fv, C=Cv)
        o = wp.zeros((3, 2 * dim), dtype=wp.float64)
        launch_sensor_readings(s.H, s.C, o, idx)
        return float(np.sum(o.numpy() * W))

    h = 1e-4
    for name, grad in (("F", gF), ("C", gC)):
        fd = np.zeros_like(grad)
        for k in np.ndindex(grad.shape):
            plus, minus = (F.copy(), C.copy()), (F.copy(), C.copy())
            i = 0 if name == "F" else 1
            plus[i][k] += h
            minus[i][k] -= h
            fd[k] = (loss(*plus) - loss(*minus)) / (2 * h)
        assert np.abs(fd).max() > 0.1
        np.testing.assert_allclose(grad, fd, rtol=0, atol=1e-7)


def test_readings_inside_taped_rollout_give_actuation_gradients():
    """Readings launched between simulator steps on one wp.Tape: d(loss)/d(actuation) matches
    central differences of the same rollout (relative 1e-5; the simulator's own gradient tests
    measure ~1e-8 at this step size)."""
    steps, observe = 30, (10, 20, 30)
    model, state0 = block_scene(2, dt=2e-4)
    sensors = choose_candidates(model.num_particles, n=12, seed=3)
    sensors_wp = wp.array(sensors.astype(np.int32), dtype=wp.int32)
    rng = np.random.default_rng(2)
    weights = {t: rng.normal(size=(12, 4)) for t in observe}
    tt = np.arange(steps)[:, None]
    act_np = np.concatenate([0.6 * np.sin(0.2 * tt), 0.4 * np.cos(0.15 * tt)], axis=1)

    act = as_actuation(model, act_np, requires_grad=True)
    states = [empty_state_like(state0, requires_grad=True) for _ in range(steps + 1)]
    states[0].assign(state0)
    grids = [Grid.allocate(model, requires_grad=True) for _ in range(steps)]
    outs = {t: wp.zeros((12, 4), dtype=wp.float64, requires_grad=True) for t in observe}
    tape = wp.Tape()
    with tape:
        for t in range(steps):
            launch_step(model, states[t], Control(act[t]), states[t + 1], grids[t])
            if t + 1 in outs:
                launch_sensor_readings(states[t + 1].H, states[t + 1].C, outs[t + 1], sensors_wp)
    tape.backward(grads={outs[t]: wp.array(weights[t], dtype=wp.float64) for t in observe})
    grad = act.grad.numpy()

    def loss(a_np):
        frames = {}

        def record(s):
            if s.step in weights:
                frames[s.step] = sensor_readings_numpy(s.F.numpy(), s.C.numpy())[sensors]

        rollout(model, state0, as_actuation(model, a_np), callback=record)
        return sum(float(np.sum(frames[t] * weights[t])) for t in observe)

    h = 1e-5
    for t, g in ((3, 0), (15, 1), (25, 0)):
        a_plus, a_minus = act_np.copy(), act_np.copy()
        a_plus[t, g] += h
        a_minus[t, g] -= h
        fd = (loss(a_plus) - loss(a_minus)) / (2 * h)
        assert abs(fd) > 1e-6
        assert abs(grad[t, 0, g] - fd) <= 1e-5 * abs(fd)


# --------------------------------------------------------------------------------------------
# Candidates


def test_candidates_seeded_sorted_unique():
    a = choose_candidates(1000, n=400, seed=4)
    b = choose_candidates(1000, n=400, seed=4)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (400,) and a.dtype == np.int64
    assert np.all(np.diff(a) > 0)  # sorted ascending, hence no duplicates
    assert a.min() >= 0 and a.max() < 1000
    assert not np.array_equal(a, choose_candidates(1000, n=400, seed=5))
    assert choose_candidates(1000).shape == (400,)  # the paper's default


def test_candidates_respect_exclusion():
    fixed = np.zeros(500, dtype=bool)
    fixed[:100] = True  # e.g. the clamped base of an arm
    c = choose_candidates(500, n=400, seed=0, exclude=fixed)
    assert c.min() >= 100 and len(np.unique(c)) == 400
    np.testing.assert_array_equal(c, np.arange(100, 500))  # all of the 400 available
    c2 = choose_candidates(500, n=50, seed=1, exclude=np.array([1, 3, 5, 7]))
    assert not np.isin(c2, [1, 3, 5, 7]).any()
    # An index list and the equivalent mask give the same draw.
    mask = np.zeros(500, bool)
    mask[[1, 3, 5, 7]] = True
    np.testing.assert_array_equal(c2, choose_candidates(500, n=50, seed=1, exclude=mask))


def test_candidates_too_many_says_how_many_are_available():
    fixed = np.zeros(300, dtype=bool)
    fixed[:50] = True
    with pytest.raises(ValueError, match="only 250 of 300 particles are available"):
        choose_candidates(300, n=400, exclude=fixed)
    with pytest.raises(ValueError, match="outside"):
        choose_candidates(10, n=2, exclude=np.array([10]))
    with pytest.raises(ValueError, match="shape"):
        choose_candidates(10, n=2, exclude=np.zeros(9, bool))


def test_candidate_rest_positions():
    model, state = block_scene(2)
    x = state.x.numpy()
    idx = choose_candidates(model.num_particles, n=10, seed=0)
    np.testing.assert_array_equal(candidate_rest_positions(x, idx), x[idx])


# --------------------------------------------------------------------------------------------
# Noise


def _fake_readings(rng, shape, scales):
    return np.asarray(scales) * rng.normal(size=(*shape, len(scales))) + 3.0 * np.asarray(scales)


def test_channel_std_pools_all_leading_axes():
    rng = np.random.default_rng(0)
    r = _fake_readings(rng, (6, 20, 8), [1e-3, 1e-2, 10.0, 100.0])  # (B, T, N, K)
    std = channel_std(r)
    assert std.shape == (4,)
    np.testing.assert_allclose(std, r.reshape(-1, 4).std(axis=0), rtol=1e-14)
    per = channel_std(r, per_sensor=True)
    assert per.shape == (8, 4)
    np.testing.assert_allclose(per[2], r[:, :, 2].reshape(-1, 4).std(axis=0), rtol=1e-14)


def test_gaussian_noise_has_the_requested_std_and_zero_mean():
    """sigma = 0.01: (noisy - clean) / std has sample std 0.01 and mean 0 per channel.

    With M iid samples the standard error of the sample std is sigma / sqrt(2 M) and of the
    mean sigma / sqrt(M); the tolerances are 5 standard errors.
    """
    rng = np.random.default_rng(1)
    scales = [1e-3, 1e-2, 10.0, 100.0]  # strain and rate channels differ by orders of magnitude
    clean = _fake_readings(rng, (400, 250), scales)  # (T, N, K), M = 1e5 per channel
    std = channel_std(clean)
    noisy = NoiseModel().apply(clean, std, rng=42)
    assert noisy.shape == clean.shape and noisy.dtype == clean.dtype
    z = ((noisy - clean) / std).reshape(-1, 4)
    m = z.shape[0]
    np.testing.assert_allclose(z.std(axis=0), 0.01, atol=5 * 0.01 / np.sqrt(2 * m))
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=5 * 0.01 / np.sqrt(m))
    # Noise is independent between channels and frames (not one draw broadcast).
    assert abs(np.corrcoef(z[:, 0], z[:, 1])[0, 1]) < 5 / np.sqrt(m)


def test_noise_is_seeded_and_leaves_input_alone():
    rng = np.random.default_rng(2)
    clean = _fake_readings(rng, (30, 10), [0.1, 0.1, 1.0, 1.0])
    before = clean.copy()
    model = NoiseModel(sigma=0.02, bias=0.01, dropout=0.2)
    std = channel_std(clean)
    a = model.apply(clean, std, rng=7)
    b = model.apply(clean, std, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, model.apply(clean, std, rng=8))
    np.testing.assert_array_equal(clean, before)
    f32 = model.apply(clean.astype(np.float32), std, rng=7)
    assert f32.dtype == np.float32


def test_bias_is_constant_per_sensor_channel():
    rng = np.random.default_rng(3)
    clean = _fake_readings(rng, (20, 500), [0.01, 0.02, 5.0, 7.0])  # (T, N, K)
    std = channel_std(clean)
    offset = NoiseModel(sigma=0.0, bias=0.05).apply(clean, std, rng=0) - clean
    # Same offset in every frame (to float64 rounding of the readings' magnitude).
    spread = offset.max(axis=0) - offset.min(axis=0)
    assert np.all(spread <= 8 * EPS64 * np.abs(clean).max(axis=0))
    b = offset[0] / std  # (N, K) draws of N(0, 0.05^2)
    n = b.shape[0]
    np.testing.assert_allclose(b.std(axis=0), 0.05, atol=5 * 0.05 / np.sqrt(2 * n))
    np.testing.assert_allclose(b.mean(axis=0), 0.0, atol=5 * 0.05 / np.sqrt(n))


def test_dropout_per_sequence_kills_whole_sensors():
    rng = np.random.default_rng(4)
    clean = _fake_readings(rng, (40, 30, 100), [0.1, 0.1, 1.0, 1.0])  # (B, T, N, K), all != 0
    std = channel_std(clean)
    noisy = NoiseModel(sigma=0.01, dropout=0.25).apply(clean, std, rng=1, sequence_axes=1)
    zero = noisy == 0.0
    dead = zero.all(axis=(1, 3))  # (B, N): dead for every frame and channel
    assert np.array_equal(zero.any(axis=(1, 3)), dead)  # no partially dead sensor
    frac = dead.mean()
    assert abs(frac - 0.25) < 5 * np.sqrt(0.25 * 0.75 / dead.size)
    # Different sequences lose different sensors.
    assert not np.all(dead == dead[0])
    alive = ~zero
    assert np.abs((noisy - clean)[alive] / np.broadcast_to(std, clean.shape)[alive]).max() < 0.1
    # Without sequence axes the whole array is one sequence: one dead set for all of it.
    one = NoiseModel(sigma=0.0, dropout=0.5).apply(clean, std, rng=2) == 0.0
    assert np.all(one == one[:1, :1])


def test_dropout_per_frame_is_independent_per_frame():
    rng = np.random.default_rng(5)
    clean = _fake_readings(rng, (200, 50), [0.1, 0.1, 1.0, 1.0])  # (T, N, K)
    std = channel_std(clean)
    model = NoiseModel(sigma=0.0, dropout=0.3, dropout_mode="frame")
    zero = model.apply(clean, std, rng=3) == 0.0
    dead = zero.all(axis=-1)  # (T, N)
    assert np.array_equal(zero.any(axis=-1), dead)  # a frame drops a sensor's every channel
    assert abs(dead.mean() - 0.3) < 5 * np.sqrt(0.3 * 0.7 / dead.size)
    assert np.all(dead.any(axis=0) & ~dead.all(axis=0))  # every sensor both drops and reads
    assert np.all(NoiseModel(sigma=0.0, dropout=1.0).apply(clean, std, rng=0) == 0.0)
    np.testing.assert_array_equal(NoiseModel(sigma=0.0).apply(clean, std, rng=0), clean)


def test_per_sensor_std_scales_the_noise():
    rng = np.random.default_rng(6)
    clean = _fake_readings(rng, (4000, 2), [1.0, 1.0, 1.0, 1.0])
    std = np.array([[1.0] * 4, [100.0] * 4])  # sensor 1 is 100x noisier
    d = NoiseModel(sigma=0.01).apply(clean, std, rng=0) - clean
    ratio = d[:, 1].std() / d[:, 0].std()
    assert abs(ratio - 100.0) < 100.0 * 5 / np.sqrt(4000 * 4)


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"sigma": -0.01}, "sigma"),
        ({"sigma": float("nan")}, "sigma"),
        ({"bias": -1.0}, "bias"),
        ({"bias": float("inf")}, "bias"),
        ({"dropout": 1.5}, "dropout"),
        ({"dropout": -0.1}, "dropout"),
        ({"dropout_mode": "step"}, "dropout_mode"),
    ],
)
def test_noise_model_rejects_bad_fields(kwargs, field):
    with pytest.raises(ValueError, match=rf"NoiseModel\.{field} "):
        NoiseModel(**kwargs)


def test_noise_apply_rejects_bad_arguments():
    clean = np.ones((5, 3, 4))
    m = NoiseModel()
    with pytest.raises(ValueError, match="channel_std must have shape"):
        m.apply(clean, np.ones(3), rng=0)
    with pytest.raises(ValueError, match="channel_std must be finite and >= 0"):
        m.apply(clean, -np.ones(4), rng=0)
    with pytest.raises(ValueError, match="sequence_axes"):
        m.apply(clean, np.ones(4), rng=0, sequence_axes=2)
    with pytest.raises(ValueError, match="rng must be"):
        m.apply(clean, np.ones(4), rng=0.5)
