"""Bad input fails loudly with a named error; identical inputs give identical outputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from softsense.sim import (
    Control,
    ModelBuilder,
    NonFiniteStateError,
    ParticleOutOfDomainError,
    as_actuation,
    rollout,
    step,
    zero_actuation,
)
from softsense.sim.state import empty_state_like

from .conftest import block_scene


def _builder(**kw):
    b = ModelBuilder(dim=2, res=32, **kw)
    return b


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"E": 0.0}, r"E of particle 0 is 0\.0; allowed range: E > 0"),
        ({"E": -5.0}, r"E of particle 0 .*E > 0"),
        ({"nu": 0.5}, r"nu of particle 0 is 0\.5; allowed range: -1 < nu < 0\.5"),
        ({"nu": -1.0}, r"nu .*-1 < nu < 0\.5"),
        ({"density": 0.0}, r"mass of particle 0 .*mass > 0"),
    ],
)
def test_non_physical_material_raises(kwargs, match):
    b = _builder()
    b.add_box((0.3, 0.3), (0.4, 0.4), **kwargs)
    with pytest.raises(ValueError, match=match):
        b.finalize()


def test_dt_above_cfl_bound_raises():
    b = _builder(dt=1.0)
    b.add_box((0.3, 0.3), (0.4, 0.4), E=1e5)
    with pytest.raises(
        ValueError, match=r"dt = 1 s is above the stability bound .*allowed range: 0 < dt <="
    ):
        b.finalize()
    # The bound scales with the stiffest material: a soft-only scene admits a larger dt.
    soft = _builder()
    soft.add_box((0.3, 0.3), (0.4, 0.4), E=1e3)
    stiff = _builder()
    stiff.add_box((0.3, 0.3), (0.4, 0.4), E=1e3)
    stiff.add_box((0.5, 0.3), (0.6, 0.4), E=1e6)
    assert soft.finalize()[0].max_stable_dt() > 10 * stiff.finalize()[0].max_stable_dt()


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"dim": 4}, "dim must be 2 or 3"),
        ({"dim": 2, "res": 4}, "res"),
        ({"dim": 2, "friction": -0.1}, "friction must be >= 0"),
        ({"dim": 2, "gravity": (0.0, 0.0, -9.8)}, "gravity must have 2 components"),
    ],
)
def test_bad_scene_settings_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ModelBuilder(**kwargs)


def test_particle_outside_domain_at_build_raises():
    b = _builder()
    b.add_box((0.3, 0.95), (0.4, 1.05))
    with pytest.raises(ValueError, match="outside the simulation domain"):
        b.finalize()


def test_particle_leaving_domain_names_step_and_particle():
    b = ModelBuilder(dim=2, res=32, bound=3, gravity=(0.0, 0.0))
    b.add_box((0.3, 0.3), (0.4, 0.4))
    b.add_particles(np.array([[0.5, 0.5]]), v=(0.0, 0.0))
    model, state = b.finalize()
    bullet = model.num_particles - 1
    v = np.zeros((model.num_particles, 2))
    v[bullet] = (0.0, 400.0)  # crosses the top wall's 3 cells within one step... or a few
    state.v.assign(v)
    with pytest.raises(ParticleOutOfDomainError) as info:
        rollout(model, state, steps=50)
    assert info.value.particle == bullet
    # The reported step is the first step whose input put the stencil off the grid.
    y0, dy = 0.5, 400.0 * model.dt
    hi = (model.res - 2) * model.dx  # base index res-2 is off the grid
    expected = math.ceil((hi - y0) / dy)
    assert info.value.step == expected
    assert f"particle {bullet}" in str(info.value) and f"step {expected}" in str(info.value)


def test_non_finite_state_raises_named_error():
    model, state = block_scene(2, precision="float32")
    v = state.v.numpy()
    v[7] = (np.nan, 0.0)
    state.v.assign(v)
    out = empty_state_like(state)
    with pytest.raises(NonFiniteStateError) as info:
        step(model, state, Control(zero_actuation(model)), out)
    assert info.value.particle == 7 and info.value.step == 0


def test_bad_actuation_shape_raises():
    model, state = block_scene(2)
    with pytest.raises(ValueError, match="actuation sequence must have shape"):
        as_actuation(model, np.zeros((10, 5)))


def test_same_inputs_bit_identical(dim):
    model, state = block_scene(dim, precision="float32")
    act = as_actuation(model, 0.5 * np.sin(0.1 * np.arange(100)[:, None] * np.ones((1, 2))))
    a = rollout(model, state, act).numpy()
    b = rollout(model, state, act).numpy()
    for f in "xvCF":
        assert a[f].tobytes() == b[f].tobytes()


def test_batched_scenes_match_individual_runs():
    """B copies with different initial velocities and actuation in one launch equal B runs."""
    b = ModelBuilder(dim=2, res=32)
    b.add_box((0.3, 0.2), (0.5, 0.35), group=0)
    b.add_box((0.5, 0.2), (0.7, 0.35), group=1, E=8e4)
    single, s1 = b.finalize()
    batch, sb = b.finalize(num_scenes=3)
    P = single.num_particles
    rng = np.random.default_rng(0)
    v = rng.normal(scale=0.2, size=(3, P, 2))
    acts = rng.uniform(-1, 1, size=(3, 60, 2))
    sb.v.assign(v.reshape(-1, 2))
    batch_act = as_actuation(batch, np.transpose(acts, (1, 0, 2)))
    out = rollout(batch, sb, batch_act).x.numpy().reshape(3, P, 2)
    for k in range(3):
        s1.v.assign(v[k])
        ref = rollout(single, s1, as_actuation(single, acts[k])).x.numpy()
        np.testing.assert_array_equal(out[k], ref)
