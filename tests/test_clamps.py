"""Clamps: where a clamped body is effectively attached (``clamp_nodes``, docs/physics.md).

The span test measures a 2D cantilever (plane strain, float64) under gravity. Its reference is
the Timoshenko cantilever's static tip deflection, not Euler-Bernoulli: at a span of 5
thicknesses shear adds 4.6 % to the deflection, i.e. 0.2 cells of a 20-cell span, the size of
the tolerance. The static deflection is the mean level of the tip's oscillation about it
(fitted with the first mode over two of its periods), and the effective span is the length a
Timoshenko beam needs to deflect that much; the span error is nominal minus effective, in cells.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from softsense.sim import ModelBuilder, as_actuation, make_state
from softsense.sim.adjoint import CheckpointedRollout
from softsense.sim.model import check_clamp_nodes
from softsense.sim.solver import Grid, launch_step, rollout, zero_actuation
from softsense.sim.state import Control, empty_state_like

from .beam_helpers import cantilever

RES = 48  # dx = 1/48 m
SPAN, THICK, FACE = 20, 4, 8  # cells: beam span and thickness, clamp face on grid line 8
E, NU, RHO, G = 1e7, 0.3, 1000.0, 9.8  # Pa, -, kg/m^3, m/s^2 (tip sag ~ 0.3 cell: linear)


def _beam(
    clamp_nodes: str | None,
    dim: int = 2,
    precision: str = "float64",
    res: int = RES,
    span: int = SPAN,
):
    """The test cantilever (`beam_helpers.cantilever`), clamp face on grid line FACE."""
    return cantilever(dim, res, span, THICK, FACE, E, NU, RHO, precision, clamp_nodes)


def _timoshenko_tip(span_cells: float) -> float:
    """Static tip deflection (m) of the plane-strain Timoshenko cantilever under its weight."""
    dx = 1.0 / RES
    L, h = span_cells * dx, THICK * dx
    Ep, Gs, k = E / (1 - NU**2), E / (2 * (1 + NU)), 5.0 / 6.0
    q = RHO * G * h  # N/m per unit depth
    return q * L**4 / (8 * Ep * h**3 / 12) + q * L**2 / (2 * k * Gs * h)


def _span_error(clamp_nodes: str) -> float:
    """Nominal minus effective span (cells) of the measured beam."""
    model, state = _beam(clamp_nodes)
    x0 = state.x.numpy()
    tip = np.nonzero(x0[:, 0] > (FACE + SPAN - 1) / RES)[0]
    h = THICK / RES
    w_eb = 1.875104**2 * math.sqrt(E / (1 - NU**2) * h**2 / (12 * RHO)) / (SPAN / RES) ** 2
    steps = int(2 * (2 * math.pi / w_eb) / model.dt)
    ys = []
    rollout(model, state, steps=steps, callback=lambda s: ys.append(s.x.numpy()[tip, 1].mean()))
    y = np.array(ys) - x0[tip, 1].mean()
    t = model.dt * np.arange(1, steps + 1)

    def fit(w: float) -> tuple[float, float]:
        basis = np.stack([np.ones_like(t), np.cos(w * t), np.sin(w * t)], axis=1)
        coef, res, *_ = np.linalg.lstsq(basis, y, rcond=None)
        return float(res[0]), float(coef[0])

    ws = np.linspace(0.6 * w_eb, 1.4 * w_eb, 801)
    sag = -fit(ws[int(np.argmin([fit(w)[0] for w in ws]))])[1]
    assert sag > 0  # the beam sags under gravity
    lo, hi = SPAN - 3.0, SPAN + 3.0  # bisect _timoshenko_tip(L) = sag (increasing in L)
    assert _timoshenko_tip(lo) < sag < _timoshenko_tip(hi)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _timoshenko_tip(mid) < sag else (lo, mid)
    return SPAN - 0.5 * (lo + hi)


def test_touch_clamp_acts_about_a_cell_beyond_the_face_and_inside_at_it():
    touch = _span_error("touch")
    inside = _span_error("inside")
    print(f"span error (cells): touch {touch:+.3f}, inside {inside:+.3f}")
    assert touch > 0.4  # the default holds the nodes a cell beyond the face: beam too short
    assert abs(inside) < 0.25


def _final(model, state, steps: int = 60):
    f = rollout(model, state, steps=steps)
    return [a.numpy() for a in f.arrays()]


@pytest.mark.parametrize("dim", [2, 3])
def test_default_is_touch_bit_for_bit(dim):
    kw = {"dim": dim, "precision": "float32"} | ({"res": 24, "span": 8} if dim == 3 else {})
    unnamed, s0 = _beam(None, **kw)
    named, s1 = _beam("touch", **kw)
    inside, s2 = _beam("inside", **kw)
    assert unnamed.clamp_nodes == "touch"
    a, b, c = _final(unnamed, s0), _final(named, s1), _final(inside, s2)
    for u, n in zip(a, b):
        np.testing.assert_array_equal(u, n)
    # The rollout does depend on the rule (so the equality above is not vacuous).
    assert not np.array_equal(a[0], c[0])


def _held_nodes(model, state) -> np.ndarray:
    """Mask of the grid nodes with mass whose velocity the first step sets to zero."""
    grid = Grid.allocate(model)
    grid.clear()
    out = empty_state_like(state)
    launch_step(model, state, Control(zero_actuation(model)), out, grid)
    v = grid.v.numpy().reshape(grid.m.shape[0], -1)
    return (grid.m.numpy() > 0) & np.all(v == 0, axis=1)


@pytest.mark.parametrize("dim,precision", [(2, "float64"), (3, "float32")])
def test_held_nodes_end_at_the_face_with_inside_and_a_cell_beyond_with_touch(dim, precision):
    res, span = (24, 8) if dim == 3 else (RES, SPAN)
    for rule, last in (("touch", FACE + 1), ("inside", FACE)):
        model, state = _beam(rule, dim=dim, precision=precision, res=res, span=span)
        held = _held_nodes(model, state).reshape((res,) * dim)
        columns = np.nonzero(held.reshape(res, -1).any(axis=1))[0]
        assert columns.max() == last, rule
        final = rollout(model, state, steps=40)
        fixed = model.fixed.numpy() == 1
        np.testing.assert_array_equal(final.x.numpy()[fixed], state.x.numpy()[fixed])


@pytest.mark.parametrize("bad", ["inner", "", None, 0.25])
def test_unknown_clamp_rule_is_refused_in_one_line(bad):
    with pytest.raises(ValueError) as err:
        ModelBuilder(dim=2, res=16, clamp_nodes=bad)
    msg = str(err.value)
    assert "\n" not in msg and "clamp_nodes must be one of ['inside', 'touch']" in msg
    with pytest.raises(ValueError):
        check_clamp_nodes(bad)


STEPS, EPS = 30, 1e-5


def _tiny(clamp_nodes: str):
    b = ModelBuilder(dim=2, res=16, dt=2e-4, clamp_nodes=clamp_nodes)
    b.add_box((0.25, 0.375), (0.375, 0.5), fixed=True, group=0)
    b.add_box((0.375, 0.375), (0.75, 0.5), E=2e4, group=0)
    return b.finalize(precision="float64", device="cpu")


def _loss(model, state0, act, weights):
    roll = CheckpointedRollout(model, checkpoint_every=8)
    out = roll.forward(state0, as_actuation(model, act), observe=[STEPS])
    return float(np.sum(out[STEPS].x.numpy() * weights)), roll


def test_inside_gradients_match_finite_differences():
    model, state0 = _tiny("inside")
    model.requires_grad("E")
    rng = np.random.default_rng(7)
    weights = rng.normal(size=(model.num_particles, 2))
    act = 0.5 * np.sin(0.3 * np.arange(STEPS))[:, None, None]
    _, roll = _loss(model, state0, act, weights)
    grads = roll.backward({STEPS: {"x": weights}})
    s = state0.numpy()
    direction = rng.normal(size=s["v"].shape)
    E0 = model.E.numpy().copy()

    def f_v(e):
        st = make_state(2, model.scalar, s["x"], s["v"] + e * direction)
        return _loss(model, st, act, weights)[0]

    def f_E(e):
        model.E.assign(E0 * (1 + e))
        try:
            return _loss(model, state0, act, weights)[0]
        finally:
            model.E.assign(E0)

    def f_a(e):
        a = act.copy()
        a[10, 0, 0] += e
        return _loss(model, state0, a, weights)[0]

    checks = [
        (f_v, float(np.sum(grads.state0["v"] * direction))),
        (f_E, float(np.sum(grads.params["E"] * E0))),
        (f_a, float(grads.actuation[10, 0, 0])),
    ]
    for f, ad in checks:
        fd = (f(EPS) - f(-EPS)) / (2 * EPS)
        assert abs(fd) > 1e-8
        assert abs(fd - ad) <= 1e-4 * abs(fd), (fd, ad)
