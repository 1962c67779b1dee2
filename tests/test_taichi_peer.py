"""The independent Taichi implementations agree with softsense.sim: the block peer (the same
equations) and the DiffTaichi-style walker peer run at softsense's walker dt (the same physics in
DiffTaichi's units), forward and gradient."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest

from softsense.bench import taichi_peer
from softsense.bench.sim_bench import WALKER_DT, bench_scene, walker_contender, walker_scene
from softsense.bench.taichi_peer.walker import DiffTaichi
from softsense.sim import as_actuation, rollout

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


#: Steps of the short walker rollouts: long enough for the actuated legs to deform the body
#: (~1 cm), short enough that float32 round-off stays far below the tolerances.
WALKER_STEPS = 40


@pytest.fixture(scope="module")
def walker_pair():
    """The walker with strong actuation (weights ~ N(0, 1)): ours, and the DiffTaichi-style peer
    built from the same particles and controller at ours' dt."""
    ws = walker_scene(WALKER_STEPS, weight_scale=1.0, seed=1)
    peer = taichi_peer.walker_session(
        ws.x, ws.actuator, WALKER_STEPS, ws.weights, ws.bias, _difftaichi_at(WALKER_DT)
    )
    return ws, peer


def _difftaichi_at(dt: float) -> DiffTaichi:
    return dataclasses.replace(DiffTaichi(), dt=dt)


def test_difftaichi_style_walker_follows_softsense_on_a_short_rollout(walker_pair):
    ws, peer = walker_pair
    act = as_actuation(ws.model, ws.actuation())
    ours = rollout(ws.model, ws.state, act).x.numpy()
    passive = rollout(ws.model, ws.state, as_actuation(ws.model, 0 * ws.actuation())).x.numpy()
    peer.forward()
    theirs = peer.sim.final_x()
    assert np.all(np.isfinite(theirs))
    # the legs' actuation really moved the body: ~1 cm beyond the passive fall
    assert np.abs(ours - passive).max() > 5e-3
    # float32 round-off over 40 steps (measured ~3e-8 m): 1e-6 m = 0.01% of a cell
    assert np.abs(theirs - ours).max() < 1e-6
    assert peer.sim.loss_value() == pytest.approx(-float(ours[:, 0].mean()), abs=1e-6)


def test_difftaichi_style_walker_gradient_matches_softsense(walker_pair):
    """d(-mean x) / d(controller weights, biases) through ti.ad.Tape equals softsense's adjoint
    chained through the same controller."""
    ws, peer = walker_pair
    ours_W, ours_b = walker_contender(ws, WALKER_STEPS).gradient()
    peer.gradient()
    peer_W, peer_b = peer.sim.controller_grads()
    scale = max(np.abs(ours_W).max(), np.abs(ours_b).max())
    assert scale > 1e-6  # the gradient is not trivially zero
    # measured ~2e-6 of the largest entry in float32
    np.testing.assert_allclose(peer_W, ours_W, rtol=0, atol=1e-4 * scale)
    np.testing.assert_allclose(peer_b, ours_b, rtol=0, atol=1e-4 * scale)


def test_difftaichi_style_walker_at_difftaichis_constants_stays_on_the_grid():
    """At DiffTaichi's own dt (1e-3 s, above softsense's bound) the peer runs the walker as
    DiffTaichi does: finite, falling onto the sticky ground and staying inside the walls."""
    ws = walker_scene(2)
    steps = 200
    peer = taichi_peer.walker_session(ws.x, ws.actuator, steps, ws.weights, ws.bias)
    peer.forward()
    x = peer.sim.final_x()
    dx = 1 / 128
    assert np.all(np.isfinite(x))
    assert x[:, 1].min() >= 3 * dx - 0.5 * dx  # on the ground (nodes below 3 dx stop)
    assert x[:, 1].min() < ws.x[:, 1].min() - 0.5 * dx  # it fell (0.03 m start, ground 0.023)
    assert 3 * dx < x[:, 0].min() and x[:, 0].max() < 1 - 3 * dx


def test_taichi_banner_stays_off_stdout():
    """`softsense bench sim --json` must print nothing but JSON on stdout."""
    import subprocess

    code = "from softsense.bench import taichi_peer as t; t.available(); t._fresh_taichi(); print('OK')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout == "OK\n"
