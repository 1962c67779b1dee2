"""Shared small scenes for the simulator tests (coarse grids keep the suite fast)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from softsense.data import generate
from softsense.sim import ModelBuilder

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING  # no per-module load messages


def block_scene(
    dim: int,
    res: int = 16,
    precision: str = "float64",
    gravity=None,
    dt: float | None = None,
    groups: bool = True,
    **builder_kwargs,
):
    """A block of soft material in the middle of the domain, two actuator groups (halves)."""
    b = ModelBuilder(dim=dim, res=res, dt=dt, gravity=gravity, **builder_kwargs)
    lo = np.array([0.35, 0.3] + [0.35] * (dim - 2))
    hi = np.array([0.6, 0.5] + [0.6] * (dim - 2))
    mid = (lo[0] + hi[0]) / 2
    left_hi = hi.copy()
    left_hi[0] = mid
    right_lo = lo.copy()
    right_lo[0] = mid
    b.add_box(lo, left_hi, group=0 if groups else -1)
    b.add_box(right_lo, hi, group=1 if groups else -1, fiber=np.eye(dim)[0])
    return b.finalize(precision=precision)


@pytest.fixture(params=[2, 3], ids=["2d", "3d"])
def dim(request) -> int:
    return request.param


@pytest.fixture(scope="module")
def motion_store(tmp_path_factory) -> str:
    """A biped2d motion store of the smoke profile (a test module with a ``motion_store`` of
    its own overrides it)."""
    path = tmp_path_factory.mktemp("data") / "biped2d-motion-smoke.zarr"
    generate("motion", str(path), profile="smoke", robot="biped2d", workers=1, progress=False)
    return str(path)
