"""The independent Taichi implementation of the same equations agrees with softsense.sim."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from softsense.bench import taichi_peer
from softsense.bench.sim_bench import bench_scene
from softsense.sim import rollout

# Taichi publishes wheels up to Python 3.12; the [test] extra installs it wherever it exists.
pytestmark = pytest.mark.skipif(
    sys.version_info >= (3, 13) and not taichi_peer.available(),
    reason="Taichi has no wheels for this Python",
)


def test_taichi_peer_matches_warp_simulator():
    steps = 40
    model, state, actuation, scene = bench_scene(2, steps)
    ours = rollout(model, state, actuation).x.numpy()
    peer = taichi_peer.run_peer(scene, steps=steps, backward=False, repeats=1)
    assert np.all(np.isfinite(peer["final_x"]))
    moved = np.abs(ours - state.x.numpy()).max()
    assert moved > 1e-4  # the scene really moved (gravity + actuation)
    # float32 round-off over 40 steps (measured ~1e-7 m): 1e-5 m = 0.1% of a cell.
    assert np.abs(peer["final_x"] - ours).max() < 1e-5


def test_taichi_banner_stays_off_stdout():
    """`softsense bench sim --json` must print nothing but JSON on stdout."""
    import subprocess

    code = "from softsense.bench import taichi_peer as t; t.available(); t._fresh_taichi(); print('OK')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout == "OK\n"
