"""The README's sensing helpers: `sensor_readings(numpy=True)`, `record_readings` and the
public `Normalizer` (`softsense.sensing`)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import warp as wp

from softsense.sensing import (
    Normalizer,
    choose_candidates,
    record_readings,
    sensor_readings,
    sensor_readings_numpy,
)
from softsense.sim import ModelBuilder, as_actuation, rollout
from softsense.sim.adjoint import CheckpointedRollout

from .conftest import block_scene

STEPS = 12


def _actuation(steps: int = STEPS, scenes: int = 1) -> np.ndarray:
    """(steps, scenes, 2) smooth actuation of both halves of `block_scene`, one phase per
    scene (so batched scenes read differently)."""
    t = np.arange(steps)[:, None, None]
    phase = np.arange(scenes)[None, :, None]
    return np.concatenate([np.sin(0.3 * t + phase), np.cos(0.2 * t - phase)], axis=2) * 0.8


@pytest.fixture(scope="module")
def scene():
    """2D float64 block, 12 candidates, and its state after a few actuated steps (non-zero
    strain and rate)."""
    model, state0 = block_scene(2, res=12, dt=2e-4)
    cand = choose_candidates(model.num_particles, n=12, seed=1)
    moved = rollout(model, state0, as_actuation(model, _actuation(8)))
    return model, state0, cand, moved


def test_numpy_readings_equal_the_numpy_reference(scene):
    _, _, cand, moved = scene
    got = sensor_readings(moved, cand, numpy=True)
    assert isinstance(got, np.ndarray) and got.shape == (12, 4) and got.dtype == np.float64
    ref = sensor_readings_numpy(moved.F.numpy(), moved.C.numpy())[cand]
    assert np.abs(ref).max() > 1e-3  # the scene moved: the comparison is not of zeros
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(got, sensor_readings(moved, cand).numpy())
    # A caller's buffer is written, and the returned array is a copy of it.
    out = wp.zeros((12, 4), dtype=wp.float64)
    kept = sensor_readings(moved, cand, out=out, numpy=True)
    np.testing.assert_array_equal(out.numpy(), got)
    sensor_readings(moved, cand[::-1].copy(), out=out)
    np.testing.assert_array_equal(kept, got)


def test_numpy_readings_of_batched_scenes_keep_the_global_rows():
    """Two scenes: particle k of scene s is row s * P + k, as the Warp readings are."""
    b = ModelBuilder(dim=2, res=12, dt=2e-4)
    b.add_box(np.array([0.35, 0.3]), np.array([0.475, 0.5]), group=0)
    b.add_box(np.array([0.475, 0.3]), np.array([0.6, 0.5]), group=1)
    model, state0 = b.finalize(precision="float64", num_scenes=2)
    P = model.num_particles // 2
    moved = rollout(model, state0, as_actuation(model, _actuation(8, scenes=2)))
    rows = np.array([3, P + 3, 5, P + 5])
    got = sensor_readings(moved, rows, numpy=True)
    ref = sensor_readings_numpy(moved.F.numpy(), moved.C.numpy())[rows]
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-14)
    assert np.abs(got[0] - got[1]).max() > 1e-6  # the scenes differ, so the rows are told apart


def test_every_second_frame_of_every_step(scene):
    model, state0, cand, _ = scene
    act = _actuation()
    each = record_readings(model, state0, act, cand)
    assert each.shape == (STEPS, 12, 4) and each.dtype == np.float64
    second = record_readings(model, state0, act, cand, every=2)
    np.testing.assert_array_equal(second, each[1::2])
    # steps // every frames: 12 // 5 = 2, the states after steps 5 and 10.
    np.testing.assert_array_equal(record_readings(model, state0, act, cand, every=5), each[[4, 9]])
    assert state0.step == 0 and np.all(state0.F.numpy() == np.eye(2))  # the state is untouched


def test_recorded_readings_are_what_the_motion_data_records(scene):
    """The motion datasets observe the states after steps every, 2 every, ... of a
    `CheckpointedRollout` and read them with `sensor_readings` (`softsense.data.motion`)."""
    model, state0, cand, _ = scene
    act = _actuation()
    every = 3
    observe = list(range(every, STEPS + 1, every))
    frames = CheckpointedRollout(model).forward(state0, as_actuation(model, act), observe)
    idx = wp.array(cand.astype(np.int32), dtype=wp.int32)
    motion = np.stack([sensor_readings(frames[t], idx).numpy() for t in observe])
    got = record_readings(model, state0, as_actuation(model, act), idx, every=every)
    np.testing.assert_allclose(got, motion, rtol=1e-12, atol=1e-14)
    assert np.abs(motion).max() > 1e-3


@pytest.mark.parametrize(
    "every, match",
    [(0, "every must be a positive integer"), (2.0, "positive integer"), (13, "exceeds the 12")],
)
def test_bad_every_is_one_line(scene, every, match):
    model, state0, cand, _ = scene
    with pytest.raises(ValueError, match=match) as e:
        record_readings(model, state0, _actuation(), cand, every=every)
    assert "\n" not in str(e.value)


def test_candidates_outside_the_particles_are_refused(scene):
    model, state0, _, _ = scene
    with pytest.raises(ValueError, match="outside"):
        record_readings(model, state0, _actuation(), np.array([0, model.num_particles]))


def test_normalizer_standardises_per_channel_and_inverts():
    rng = np.random.default_rng(0)
    x = rng.normal([1.0, -2.0, 0.0], [3.0, 0.5, 0.0], size=(50, 7, 3))
    norm = Normalizer.fit(x)
    z = norm(x)
    assert z.dtype == np.float32 and norm.std[2] == 1e-12  # a dead channel is not divided by 0
    np.testing.assert_allclose(z[..., :2].reshape(-1, 2).mean(axis=0), 0, atol=1e-6)
    np.testing.assert_allclose(z[..., :2].reshape(-1, 2).std(axis=0), 1, rtol=1e-6)
    np.testing.assert_allclose(norm.inverse(z), x, rtol=1e-6, atol=1e-6)


def test_the_normaliser_imports_without_warp_or_torch():
    """``softsense.sensing`` loads its names on first use: the NumPy helpers need neither."""
    code = (
        "import sys; from softsense.sensing import Normalizer, scaled_rest; "
        "print('warp' in sys.modules, 'torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
