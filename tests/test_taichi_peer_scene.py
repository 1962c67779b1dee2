"""The Taichi peer's scene setup (NumPy only) checks and converts a scene without Taichi."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from softsense.bench.sim_bench import bench_scene
from softsense.bench.taichi_peer.scene import prepare_scene
from softsense.bench.taichi_peer.smoke import block_scene_2d, box_scene_3d
from softsense.bench.taichi_peer.walker import (
    controller,
    controller_gradient,
    initial_weights,
    sine_basis,
)


def test_prepare_scene_converts_the_bench_scene_to_float32_and_kernel_constants():
    _, _, _, scene = bench_scene(2, 6)
    sc = prepare_scene(scene, 5)
    n = sc.n_particles
    assert n == 6400 and sc.dim == 2 and sc.res == 128
    assert sc.x.dtype == np.float32 and sc.x.shape == (n, 2)
    assert sc.group.dtype == np.int32 and sc.fixed.dtype == np.int32
    assert sc.actuation.shape == (5, 4) and sc.n_groups == 4  # (T, 1, G) -> first T rows
    assert sc.low_wall == (sc.bound, 0)  # the floor is the ground plane, not a wall
    assert sc.tangent_mask == (1.0, 0.0)
    assert sc.gravity == (0.0, pytest.approx(-9.8))
    assert sc.inv_dx == float(np.float32(1.0) / np.float32(sc.dx))
    assert not sc.sticky and sc.mu_f == 0.5


def test_prepare_scene_sticky_ground_and_no_groups():
    scene = block_scene_2d(3)
    scene["friction"] = float("inf")
    scene["actuation"] = np.zeros((3, 0), np.float32)
    scene["group"] = np.full(len(scene["x"]), -1, np.int32)
    sc = prepare_scene(scene, 3)
    assert sc.sticky and sc.mu_f == 0.0
    assert sc.actuation.shape == (3, 1) and not sc.actuation.any()


@pytest.mark.parametrize(
    "change, message",
    [
        ({"dim": 4}, "dim must be 2 or 3"),
        ({"actuation": np.zeros((2, 4), np.float32)}, "actuation has 2 steps, 3 are simulated"),
        ({"actuation": np.zeros((3, 2), np.float32)}, "group index exceeds"),
    ],
)
def test_prepare_scene_refuses_inconsistent_scenes(change, message):
    scene = {**block_scene_2d(3), **change}
    with pytest.raises(ValueError, match=message):
        prepare_scene(scene, 3)


def test_smoke_scenes_are_the_documented_blocks():
    s2, s3 = block_scene_2d(4), box_scene_3d(4)
    assert s2["x"].shape == (6400, 2) and s3["x"].shape == (32 * 30 * 32, 3)
    for s in (s2, s3):
        assert np.bincount(s["group"]).tolist() == [len(s["x"]) // 4] * 4  # quadrants
        assert s["actuation"].shape == (4, 4) and s["actuation"].dtype == np.float32
        assert np.all(s["fiber"][:, 1] == 1.0) and np.all(s["fiber"].sum(axis=1) == 1.0)
    assert s2["gravity"].tolist() == [0.0, np.float32(-9.8)]
    assert s3["gravity"].tolist() == [0.0, np.float32(-9.8), 0.0]


def test_walker_controller_gradient_matches_finite_differences():
    """The chain rule through DiffTaichi's controller (NumPy) that ours' walker gradient uses."""
    W, b = initial_weights(seed=3, scale=0.7)
    b = b + 0.2
    basis = sine_basis(50, 1e-3)
    g_act = np.random.default_rng(4).standard_normal((50, 4))

    def loss(W_, b_):
        return float((controller(W_, b_, basis) * g_act).sum())

    gW, gb = controller_gradient(controller(W, b, basis), g_act, basis)
    eps = 1e-6
    for i, j in [(0, 0), (1, 3), (3, 2)]:
        d = np.zeros_like(W)
        d[i, j] = eps
        assert gW[i, j] == pytest.approx((loss(W + d, b) - loss(W - d, b)) / (2 * eps), rel=1e-6)
    for i in range(4):
        d = np.zeros_like(b)
        d[i] = eps
        assert gb[i] == pytest.approx((loss(W, b + d) - loss(W, b - d)) / (2 * eps), rel=1e-6)
    assert basis[10, 1] == pytest.approx(np.sin(20 * 10e-3 + np.pi / 2))


def test_importing_the_peer_does_not_import_taichi():
    code = (
        "import sys, softsense.bench.taichi_peer as t, softsense.bench.taichi_peer.smoke; "
        "import softsense.bench.taichi_peer.difftaichi_style, softsense.bench.taichi_peer.pairs; "
        "print('taichi' in sys.modules, callable(t.run_peer) and callable(t.walker_session))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout == "False True\n"
