"""Checkpointing bounds memory: 10,000 differentiated 2D steps of 5,000 particles in < 2 GiB."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import json, resource
    import numpy as np
    import warp as wp
    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    from softsense.sim import ModelBuilder, as_actuation
    from softsense.sim.adjoint import CheckpointedRollout

    b = ModelBuilder(dim=2, res=128, gravity=(0.0, -9.8))
    h = b.dx / 2
    b.add_box((0.3, 0.1), (0.3 + 100 * h, 0.1 + 50 * h), group=0)  # 100 x 50 = 5,000 particles
    model, state = b.finalize(precision="float32")
    T = 10_000
    act = as_actuation(model, 0.3 * np.sin(np.arange(T) * 0.01)[:, None])
    roll = CheckpointedRollout(model)
    roll.forward(state, act, observe=[T])
    g = roll.backward({T: {"x": np.ones((model.num_particles, 2), np.float32)}})
    print(json.dumps({
        "particles": model.num_particles,
        "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        "estimate_bytes": roll.peak_bytes_estimate(),
        "segment": roll.segment_length,
        "finite": bool(np.all(np.isfinite(g.actuation))),
        "nonzero": bool(np.abs(g.actuation).max() > 0),
    }))
    """
)


@pytest.mark.slow
def test_10k_step_gradient_fits_in_2_gib():
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], capture_output=True, text=True, check=True, timeout=900
    )
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["particles"] == 5000
    assert r["finite"] and r["nonzero"]
    assert r["peak_rss_bytes"] < 2 * 1024**3
    # A full tape would hold 10,000 steps of grid + state (~6 GiB); the checkpoints hold far less.
    assert r["estimate_bytes"] < 512 * 1024**2
    assert 1 < r["segment"] < 10_000
