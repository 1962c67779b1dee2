"""Physical ranges (issue 15): a value outside its admitted range is refused where it enters
(a spec file, `Material`, `RobotBuilder`, `ModelBuilder`) with the range in the message, and a
value at either end of a range builds a scene that simulates with finite results."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from softsense.cli import main
from softsense.robots import Box, Material
from softsense.robots.builder import RobotBuilder
from softsense.robots.spec import RobotSpecError, load_robot_spec
from softsense.sim import ModelBuilder, as_actuation, rollout
from softsense.sim.model import (
    ACTUATION_STRENGTH_RANGE,
    DENSITY_RANGE,
    E_RANGE,
    MAX_AMPLITUDE,
    MAX_GRAVITY_NUMBER,
    NU_RANGE,
)

RES = 32
SPEC = """
name = "slab"
dim = 2
spacing = {spacing}
amplitude = {amplitude}
actuation_strength = {actuation_strength}

[material]
E = {E}
nu = {nu}
density = {density}

[[regions]]
shape = {{ type = "box", lo = [0, 0], hi = [0.2, 0.1] }}

[[regions]]
shape = {{ type = "box", lo = [0, 0], hi = [0.1, 0.1] }}
group = 0
fiber = [1, 0]
"""
DEFAULTS = dict(
    spacing=1 / (2 * RES), amplitude=0.5, actuation_strength=2.0e4, E=5.0e4, nu=0.3, density=1e3
)


def _spec_file(tmp_path, **values) -> str:
    path = tmp_path / "robot.toml"
    path.write_text(SPEC.format(**{**DEFAULTS, **values}))
    return str(path)


# (field, bad value as written in TOML, the range the message must give)
BAD_SPEC = [
    ("E", "1e300", r"material\.E: must lie in \[1, 1e\+12\] Pa"),
    ("E", "1e-300", r"material\.E: must lie in \[1, 1e\+12\] Pa"),
    ("E", "0.5", r"material\.E: must lie in \[1, 1e\+12\] Pa"),
    ("E", "-5e4", r"material\.E: must lie in \[1, 1e\+12\] Pa"),
    ("E", "nan", r"material\.E: must be finite"),
    ("nu", "0.5", r"material\.nu: must lie in \(-1, 0\.5\)"),
    ("nu", "-1.0", r"material\.nu: must lie in \(-1, 0\.5\)"),
    ("nu", "0.49999", r"material\.nu: must lie in \[-0\.999, 0\.4999\]"),
    ("nu", "-0.9999", r"material\.nu: must lie in \[-0\.999, 0\.4999\]"),
    ("density", "1e-300", r"material\.density: must lie in \[0\.1, 100000\] kg/m\^3"),
    ("density", "1e300", r"material\.density: must lie in \[0\.1, 100000\] kg/m\^3"),
    ("density", "0.0", r"material\.density: must lie in \[0\.1, 100000\] kg/m\^3"),
    ("amplitude", "1e30", r"amplitude: must lie in \[-1, 1\]"),
    ("amplitude", "-1.5", r"amplitude: must lie in \[-1, 1\]"),
    ("amplitude", "inf", r"amplitude: must be finite"),
    ("actuation_strength", "1e30", r"actuation_strength: must lie in \[0, 1e\+12\] Pa"),
    ("actuation_strength", "0.0", r"actuation_strength: must be > 0"),
]


@pytest.mark.parametrize("field,value,match", BAD_SPEC, ids=[f"{f}={v}" for f, v, _ in BAD_SPEC])
def test_spec_value_out_of_range_is_refused_with_the_range(tmp_path, field, value, match):
    path = _spec_file(tmp_path, **{field: value})
    with pytest.raises(RobotSpecError, match=match) as e:
        load_robot_spec(path)
    assert isinstance(e.value, ValueError) and "\n" not in str(e.value)


@pytest.mark.parametrize(
    "field,value", [("E", "1e300"), ("E", "1e-300"), ("amplitude", "1e30"), ("nu", "0.5")]
)
def test_simulate_with_an_out_of_range_spec_is_one_line_and_exit_2(tmp_path, capsys, field, value):
    path = _spec_file(tmp_path, **{field: value})
    out = tmp_path / "run.gif"
    code = main(["simulate", path, "--steps", "2", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("softsense: error: ") and "must" in err[0]
    assert not out.exists()


def test_simulate_amplitude_flag_out_of_range_is_one_line(tmp_path, capsys):
    path = _spec_file(tmp_path)
    code = main(["simulate", path, "--steps", "2", "--amplitude", "1e30"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "allowed -1 <= amplitude <= 1" in err[0]


# Python use: (what is built, the range the message must give)
BAD_PYTHON = [
    ("Material(E=1e300)", lambda: Material(E=1e300), r"1 <= Material E <= 1e\+12 Pa"),
    ("Material(E=1e-300)", lambda: Material(E=1e-300), r"1 <= Material E <= 1e\+12 Pa"),
    ("Material(E=nan)", lambda: Material(E=math.nan), r"1 <= Material E <= 1e\+12 Pa"),
    ("Material(nu=0.5)", lambda: Material(nu=0.5), r"must lie in \(-1, 0\.5\)"),
    ("Material(nu=0.49999)", lambda: Material(nu=0.49999), r"-0\.999 <= Material nu <= 0\.4999"),
    (
        "Material(density=1e-300)",
        lambda: Material(density=1e-300),
        r"0\.1 <= Material density <= 100000 kg/m\^3",
    ),
    (
        "RobotBuilder(amplitude=1e30)",
        lambda: RobotBuilder("r", 2, 0.01, amplitude=1e30),
        r"allowed -1 <= amplitude <= 1",
    ),
    (
        "RobotBuilder(actuation_strength=1e30)",
        lambda: RobotBuilder("r", 2, 0.01, actuation_strength=1e30),
        r"allowed 0 <= actuation_strength <= 1e\+12 Pa",
    ),
    (
        "ModelBuilder(actuation_strength=-1)",
        lambda: ModelBuilder(2, RES, actuation_strength=-1.0),
        r"allowed 0 <= actuation_strength <= 1e\+12 Pa",
    ),
    (
        "ModelBuilder(domain_size=inf)",
        lambda: ModelBuilder(2, RES, domain_size=math.inf),
        r"domain_size must be a finite length > 0 m",
    ),
    (
        "ModelBuilder(gravity=nan)",
        lambda: ModelBuilder(2, RES, gravity=(0.0, math.nan)),
        r"gravity must be finite",
    ),
]


@pytest.mark.parametrize("what,build,match", BAD_PYTHON, ids=[b[0] for b in BAD_PYTHON])
def test_python_value_out_of_range_is_refused_with_the_range(what, build, match):
    with pytest.raises(ValueError, match=match):
        build()


def _add_box(b: ModelBuilder, **kw) -> ModelBuilder:
    b.add_box((0.3, 0.1), (0.5, 0.2), **kw)
    return b


# ModelBuilder takes per-particle arrays without a Material: finalize checks them.
BAD_PARTICLES = [
    ({"E": 1e300}, r"E of particle 0 is 1e\+300; allowed range: 1 <= E <= 1e\+12 Pa"),
    ({"E": 1e-300}, r"E of particle 0 is 1e-300; allowed range: 1 <= E <= 1e\+12 Pa"),
    ({"nu": 0.4999999}, r"allowed range: -0\.999 <= nu <= 0\.4999"),
    ({"density": 1e-300}, r"allowed range: 0\.1 <= density <= 100000 kg/m\^3"),
    ({"density": 1e300}, r"allowed range: 0\.1 <= density <= 100000 kg/m\^3"),
]


@pytest.mark.parametrize("kw,match", BAD_PARTICLES, ids=[str(k) for k, _ in BAD_PARTICLES])
def test_model_builder_particles_out_of_range(kw, match):
    b = _add_box(ModelBuilder(2, RES), **kw)
    with pytest.raises(ValueError, match=match):
        b.finalize(device="cpu")


def _tiny_scene(domain: float) -> ModelBuilder:
    b = ModelBuilder(2, RES, domain_size=domain, gravity=(0.0, 0.0))
    b.add_box((0.3 * domain, 0.1 * domain), (0.5 * domain, 0.2 * domain))
    return b


@pytest.mark.parametrize("precision,domain", [("float32", 1e-15), ("float64", 1e-150)])
def test_derived_scalars_outside_the_working_range_are_refused(precision, domain):
    # Every value is positive and finite, but the particle masses (and dt vol 4 / dx^2) of a
    # domain this small fall below what the precision can hold.
    with pytest.raises(ValueError, match=rf"outside the {precision} working range \["):
        _tiny_scene(domain).finalize(precision=precision, device="cpu")


def test_working_range_follows_the_precision():
    model, _ = _tiny_scene(1e-15).finalize(precision="float64", device="cpu")
    assert model.precision == "float64" and model.dt > 0


def test_too_soft_for_gravity_is_refused_with_the_dt_range():
    b = _add_box(ModelBuilder(2, RES), E=1.0)
    with pytest.raises(ValueError, match=r"too long for gravity .*allowed range: 0 < dt <= "):
        b.finalize(device="cpu")
    given = _add_box(ModelBuilder(2, RES, dt=0.05), E=1.0)
    with pytest.raises(ValueError, match=r"\(the given dt\)"):
        given.finalize(device="cpu")


def _gravity_dt(res: int = RES) -> float:
    """The longest dt `MAX_GRAVITY_NUMBER` admits under 9.8 m/s^2 on a unit domain."""
    return math.sqrt(MAX_GRAVITY_NUMBER * (1.0 / res) / 9.8)


# Each end of each range, the other values at their defaults (or, where the physics needs a
# partner, stated): (id, Material kwargs, RobotBuilder kwargs, ModelBuilder kwargs).
BOUNDARIES = [
    # The softest material only stands with an active stress below its modulus and a dt that
    # gravity admits; with them it simulates.
    ("E-min", dict(E=E_RANGE[0]), dict(actuation_strength=1.0), dict(dt=_gravity_dt())),
    ("E-max", dict(E=E_RANGE[1]), {}, {}),
    ("nu-min", dict(nu=NU_RANGE[0]), {}, {}),
    ("nu-max", dict(nu=NU_RANGE[1]), {}, {}),
    ("density-min", dict(density=DENSITY_RANGE[0]), {}, {}),
    ("density-max", dict(density=DENSITY_RANGE[1]), {}, {}),
    ("amplitude-max", {}, dict(amplitude=MAX_AMPLITUDE), {}),
    ("amplitude-min", {}, dict(amplitude=-MAX_AMPLITUDE), {}),
    ("strength-zero", {}, dict(actuation_strength=ACTUATION_STRENGTH_RANGE[0]), {}),
    # The strongest actuation only means something on the stiffest material.
    (
        "strength-max",
        dict(E=E_RANGE[1]),
        dict(actuation_strength=ACTUATION_STRENGTH_RANGE[1], amplitude=MAX_AMPLITUDE),
        {},
    ),
]


def _slab(material: dict, robot_kw: dict) -> object:
    rb = RobotBuilder("slab", 2, 1 / (2 * RES), Material(**material), **robot_kw)
    rb.add(Box((0, 0), (0.2, 0.1)))
    rb.add(Box((0, 0), (0.1, 0.1)), group=0, fiber=(1, 0))
    return rb.build()


@pytest.mark.parametrize("precision", ["float32", "float64"])
@pytest.mark.parametrize(
    "name,material,robot_kw,model_kw", BOUNDARIES, ids=[b[0] for b in BOUNDARIES]
)
def test_range_ends_simulate_with_finite_results(name, material, robot_kw, model_kw, precision):
    robot = _slab(material, robot_kw)
    model, state = robot.finalize(res=RES, device="cpu", precision=precision, **model_kw)
    steps = 8
    # A quarter of a period over the steps, so the actuation reaches its amplitude.
    act = robot.periodic_actuation(steps, model.dt, frequency=1 / (4 * steps * model.dt))
    assert np.abs(act).max() == pytest.approx(abs(robot.amplitude), rel=0.05)
    out = rollout(model, state, as_actuation(model, act))
    x, v, F = out.x.numpy(), out.v.numpy(), out.F.numpy()
    assert np.isfinite(x).all() and np.isfinite(v).all() and np.isfinite(F).all()
    lo, hi = model.dx, model.dx * (model.res - 2)
    assert np.all((x >= lo) & (x < hi)), "a particle left the domain"


# The spec admits the same ends (the softest with a weak enough muscle).
@pytest.mark.parametrize(
    "values",
    [
        dict(E="1.0", actuation_strength="1.0"),
        dict(E="1e12"),
        dict(nu="-0.999"),
        dict(nu="0.4999"),
        dict(density="0.1"),
        dict(density="1e5"),
        dict(amplitude="1"),
        dict(amplitude="-1"),
        dict(E="1e12", actuation_strength="1e12"),
    ],
    ids=lambda d: ",".join(f"{k}={v}" for k, v in d.items()),
)
def test_range_ends_load_from_a_spec_file(tmp_path, values):
    robot = load_robot_spec(_spec_file(tmp_path, **values))
    assert robot.num_particles > 0
    for k, v in values.items():  # E, nu, density per particle; the others per robot
        assert np.all(np.asarray(getattr(robot, k)) == float(v)), k


@pytest.mark.parametrize("case", ["too-soft-for-gravity", "not-utf8", "above-1-MiB"])
def test_simulate_bad_spec_file_is_one_line_and_exit_2(tmp_path, capsys, case):
    path = tmp_path / "robot.toml"
    if case == "too-soft-for-gravity":  # every value in range, but the scene is not
        path = Path(_spec_file(tmp_path, E="2.0", actuation_strength="1.0"))
        expect = "too long for gravity"
    elif case == "not-utf8":
        path.write_bytes(SPEC.format(**DEFAULTS).replace("slab", "caf\xe9").encode("latin-1"))
        expect = "byte offset"
    else:
        path.write_text(SPEC.format(**DEFAULTS) + "#" * (1 << 20) + "\n")
        expect = "1 MiB"
    out = tmp_path / "run.gif"
    code = main(["simulate", str(path), "--steps", "2", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("softsense: error: ") and expect in err[0], err
    if case != "too-soft-for-gravity":  # a file problem names the file
        assert str(path) in err[0]
    assert not out.exists()


def test_spec_schema_bounds_are_the_sim_ranges():
    """The spec schema's bounds are the constants of `softsense.sim.model`, not copies."""
    from softsense.robots.spec_schema import MaterialTable, schema

    def bounds(field) -> tuple[float | None, float | None]:
        lo = [getattr(m, "ge", None) for m in field.metadata if getattr(m, "ge", None) is not None]
        hi = [getattr(m, "le", None) for m in field.metadata if getattr(m, "le", None) is not None]
        return (lo[0] if lo else None), (hi[0] if hi else None)

    fields = MaterialTable.model_fields
    assert bounds(fields["E"]) == E_RANGE
    assert bounds(fields["nu"]) == NU_RANGE
    assert bounds(fields["density"]) == DENSITY_RANGE
    for dim in (2, 3):
        top = schema(dim).model_fields
        assert bounds(top["amplitude"]) == (-MAX_AMPLITUDE, MAX_AMPLITUDE)
        # A spec's actuation_strength must be > 0 (as before): its lower bound is gt=0, not ge.
        assert bounds(top["actuation_strength"]) == (None, ACTUATION_STRENGTH_RANGE[1])
