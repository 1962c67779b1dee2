"""Robots from TOML/YAML spec files and from triangle meshes (`softsense.robots.spec`)."""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path

import numpy as np
import pytest

# trimesh and PyYAML are dependencies of softsense: a missing one is a failure, not a skip.
import trimesh  # noqa: E402

from softsense.robots import Box, Material
from softsense.robots.spec import (
    Intersection,
    RobotSpecError,
    RobotSpecWarning,
    load_robot_spec,
    mesh_robot,
    read_robot_spec,
    robot_from_spec,
)
from softsense.sim import as_actuation, rollout

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "robots"

TOML_SPEC = """
name = "twin"
dim = 2
spacing = 0.01
frequency = 3.0
amplitude = 0.4
actuation_strength = 1.5e4
phases = [0, 180]
meta = { note = "test" }

[material]
E = 5e4
nu = 0.25
model = "neo_hookean"

[[regions]]
union = [
  { type = "box", lo = [0, 0], hi = [0.2, 0.05] },
  { type = "ball", center = [0.1, 0.05], radius = 0.04 },
  { type = "box", lo = [0.2, 0], hi = [0.26, 0.02], rotate = 30 },
]

[[regions]]
shape = { type = "box", lo = [-1, -1], hi = [0.05, 0.05] }
group = 0
fiber = [0, 1]
paint_only = true

[[regions]]
shape = { type = "polygon", vertices = [[0.15, 0], [0.2, 0], [0.2, 0.05]] }
rotate = 10
about = [0.175, 0.025]
group = 1
fiber = [1, 0]
material = { E = 1e5 }

[[regions]]
shape = { type = "box", lo = [0.08, 0.0], hi = [0.12, 0.02] }
clamped = true
"""

YAML_SPEC = """
name: twin
dim: 2
spacing: 0.01
frequency: 3
amplitude: 0.4
actuation_strength: 1.5e4   # YAML 1.1 would read this as a string; the loader fixes that
phases: [0, 180]
meta: {note: test}
material: {E: 5e4, nu: 0.25, model: neo_hookean}
regions:
  - union:
      - {type: box, lo: [0, 0], hi: [0.2, 0.05]}
      - {type: ball, center: [0.1, 0.05], radius: 0.04}
      - {type: box, lo: [0.2, 0], hi: [0.26, 0.02], rotate: 30}
  - shape: {type: box, lo: [-1, -1], hi: [0.05, 0.05]}
    group: 0
    fiber: [0, 1]
    paint_only: true
  - shape:
      type: polygon
      vertices: [[0.15, 0], [0.2, 0], [0.2, 0.05]]
    rotate: 10
    about: [0.175, 0.025]
    group: 1
    fiber: [1, 0]
    material: {E: 1e5}
  - shape: {type: box, lo: [0.08, 0.0], hi: [0.12, 0.02]}
    clamped: true
"""

ROBOT_ARRAYS = ("x", "group", "fiber", "E", "nu", "density", "material_model", "clamped", "phases")


def _assert_same_robot(a, b) -> None:
    assert (a.name, a.dim, a.spacing) == (b.name, b.dim, b.spacing)
    assert (a.frequency, a.amplitude, a.actuation_strength) == (
        b.frequency,
        b.amplitude,
        b.actuation_strength,
    )
    for field in ROBOT_ARRAYS:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert a.meta == b.meta


def test_toml_and_yaml_specs_give_identical_robots(tmp_path):
    (tmp_path / "twin.toml").write_text(TOML_SPEC)
    (tmp_path / "twin.yml").write_text(YAML_SPEC)
    a = load_robot_spec(tmp_path / "twin.toml")
    b = load_robot_spec(str(tmp_path / "twin.yml"))
    _assert_same_robot(a, b)
    # ... and the robot is the one described, so the comparison is not vacuous.
    assert a.num_groups == 2 and min(a.group_sizes()) > 0
    np.testing.assert_allclose(a.phases, [0.0, math.pi])
    assert a.actuation_strength == 1.5e4 and a.frequency == 3.0
    assert set(a.material_model) == {"neo_hookean"}
    assert set(np.unique(a.E)) == {5e4, 1e5}
    assert np.all(a.E[a.group == 1] == 1e5) and a.clamped.any()
    assert not np.any(a.clamped & (a.group >= 0))
    np.testing.assert_allclose(a.fiber[a.group == 0], [[0.0, 1.0]] * a.group_sizes()[0])
    # The region's rotate (10 degrees) also turns its fiber.
    ang = math.radians(10)
    np.testing.assert_allclose(a.fiber[a.group == 1][0], [math.cos(ang), math.sin(ang)])
    assert a.meta == {"note": "test"}


def test_paint_only_region_adds_no_particles():
    spec = robot_spec_dict()
    plain = copy.deepcopy(spec)
    plain["regions"] = plain["regions"][:1]
    painted = copy.deepcopy(spec)
    painted["regions"] = [spec["regions"][0]] + [
        {"shape": {"type": "box", "lo": [-1, -1], "hi": [0.05, 1]}, "group": 0, "paint_only": True}
    ]
    a, b = robot_from_spec(plain), robot_from_spec(painted)
    np.testing.assert_array_equal(a.x, b.x)  # the huge box did not add particles
    assert b.num_groups == 1 and 0 < b.group_sizes()[0] < b.num_particles
    # Without paint_only the same box fills its whole (much larger) extent.
    painted["regions"][1]["paint_only"] = False
    assert robot_from_spec(painted).num_particles > 10 * a.num_particles


def test_starfish_example_has_its_documented_arms():
    robot = load_robot_spec(EXAMPLES / "starfish.toml")
    assert robot.name == "starfish" and robot.dim == 2
    assert robot.num_groups == 5
    sizes = robot.group_sizes()
    assert min(sizes) > 100 and max(sizes) - min(sizes) <= 0.05 * max(sizes)
    np.testing.assert_allclose(robot.phases, np.radians([0, 72, 144, 216, 288]))
    centre = robot.x.mean(axis=0)
    for k in range(5):
        sel = robot.group == k
        d = robot.x[sel].mean(axis=0) - centre
        heading = math.radians(90 + 72 * k)
        direction = np.array([math.cos(heading), math.sin(heading)])
        # Arm k points at 90 + 72 k degrees, its muscle fibers along it.
        assert np.dot(d, direction) / np.linalg.norm(d) > math.cos(math.radians(3))
        np.testing.assert_allclose(robot.fiber[sel], np.tile(direction, (sel.sum(), 1)), atol=1e-12)
    # The passive disc is twice as stiff as the arms.
    assert np.all(robot.E[robot.group == -1] == 1e5) and np.all(robot.E[robot.group >= 0] == 5e4)
    assert robot.meta == {"arms": 5}


def test_readme_examples_load(tmp_path):
    """The TOML and YAML versions of the README's crawler build the same robot."""
    text = (EXAMPLES / "README.md").read_text()
    toml = re.findall(r"```toml\n(.*?)```", text, re.S)[-1]  # the last one (no mesh file)
    yaml = re.findall(r"```yaml\n(.*?)```", text, re.S)[-1]
    (tmp_path / "r.toml").write_text(toml)
    (tmp_path / "r.yaml").write_text(yaml)
    a, b = load_robot_spec(tmp_path / "r.toml"), load_robot_spec(tmp_path / "r.yaml")
    _assert_same_robot(a, b)
    assert a.num_groups >= 1


# ---------------------------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------------------------


def robot_spec_dict() -> dict:
    """A valid 2D spec to break in the error tests."""
    return {
        "name": "block",
        "dim": 2,
        "spacing": 0.01,
        "material": {"E": 5e4, "model": "fixed_corotated"},
        "regions": [
            {"shape": {"type": "box", "lo": [0, 0], "hi": [0.2, 0.05]}},
            {"shape": {"type": "ball", "center": [0.05, 0.05], "radius": 0.03}, "group": 0},
            {"shape": {"type": "box", "lo": [0.15, 0], "hi": [0.2, 0.05]}, "group": 1},
        ],
    }


def _set(spec: dict, path: str, value) -> None:
    """Set ``spec[a][b][i]...`` from a dotted path like ``regions.1.shape.radius``."""
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]
    target = spec
    for k in keys[:-1]:
        target = target[k]
    if value is _DELETE:
        del target[keys[-1]]
    else:
        target[keys[-1]] = value


_DELETE = object()

BAD_SPECS = [
    # (id, dotted path to change, new value, expected message start)
    ("missing-name", "name", _DELETE, "name: required field is missing"),
    ("dim-4", "dim", 4, "dim: must be 2 or 3, got 4"),
    ("dim-float", "dim", 2.0, "dim: expected an integer, got float"),
    ("spacing-str", "spacing", "fine", "spacing: expected a number, got str"),
    ("spacing-tiny", "spacing", 1e-6, "spacing: 1e-06 m would sample"),
    ("huge-ball", "regions.1.shape.radius", 1e3, "spacing: 0.01 m would sample"),
    ("unknown-top", "spacng", 0.01, "spacng: unknown field (did you mean 'spacing'?"),
    (
        "unknown-region",
        "regions.1.grop",
        0,
        "regions[1].grop: unknown field (did you mean 'group'?",
    ),
    ("unknown-shape-field", "regions.1.shape.radios", 1, "regions[1].shape.radios: unknown field"),
    (
        "negative-radius",
        "regions.1.shape.radius",
        -1,
        "regions[1].shape.radius: must be > 0, got -1",
    ),
    ("radius-bool", "regions.1.shape.radius", True, "regions[1].shape.radius: expected a number"),
    (
        "vector-length",
        "regions.1.shape.center",
        [0.1, 0.1, 0.1],
        "regions[1].shape.center: expected 2 numbers (dim = 2), got 3",
    ),
    ("vector-entry", "regions.0.shape.hi", [0.2, "x"], "regions[0].shape.hi[1]: expected a number"),
    ("box-inverted", "regions.0.shape.hi", [0.2, -0.05], "regions[0].shape.hi: must be > lo"),
    (
        "unknown-shape",
        "regions.0.shape.type",
        "circle",
        "regions[0].shape.type: unknown shape type 'circle'",
    ),
    ("missing-type", "regions.0.shape.type", _DELETE, "regions[0].shape.type: required field"),
    (
        "mesh-in-2d",
        "regions.0.shape",
        {"type": "mesh", "path": "a.stl"},
        "regions[0].shape.type: 'mesh' is 3D only",
    ),
    (
        "polygon-few",
        "regions.0.shape",
        {"type": "polygon", "vertices": [[0, 0], [1, 0]]},
        "regions[0].shape.vertices: a polygon needs >= 3 vertices",
    ),
    (
        "unknown-model",
        "material.model",
        "rubber",
        "material.model: unknown material model 'rubber'",
    ),
    (
        "region-model",
        "regions.2.material",
        {"model": "jelly"},
        "regions[2].material.model: unknown material model 'jelly'",
    ),
    ("nu-range", "material.nu", 0.5, "material.nu: must lie in (-1, 0.5)"),
    ("material-typo", "material.Young", 1e5, "material.Young: unknown field"),
    (
        "group-gap",
        "regions.2.group",
        2,
        "regions[2].group: actuator groups must be numbered 0..G-1 without gaps: group 1 is missing",
    ),
    ("group-negative", "regions.2.group", -3, "regions[2].group: must be -1 (passive) or >= 0"),
    ("zero-fiber", "regions.1.fiber", [0, 0], "regions[1].fiber: must be a non-zero vector"),
    ("clamped-int", "regions.0.clamped", 1, "regions[0].clamped: expected true or false"),
    ("phases-count", "phases", [0], "phases: expected 2 values (one per actuator group"),
    ("about-alone", "regions.1.about", [0, 0], "regions[1].about: given without 'rotate'"),
    ("rotate-vector-2d", "regions.1.rotate", [0, 0, 1], "regions[1].rotate: expected a number"),
    ("no-shape", "regions.0.shape", _DELETE, "regions[0]: needs exactly one of 'shape' or 'union'"),
    (
        "paint-first",
        "regions.0.paint_only",
        True,
        "regions[0].paint_only: a paint_only region needs an earlier region",
    ),
    ("regions-str", "regions", "box", "regions: expected a list, got str"),
    ("regions-empty", "regions", [], "regions: needs at least one region"),
    ("region-not-table", "regions.1", 5, "regions[1]: expected a table/mapping, got int"),
    ("shape-not-table", "regions.1.shape", [1, 2], "regions[1].shape: expected a table/mapping"),
    (
        "group-painted-over",
        "regions.2.shape",
        {"type": "box", "lo": [0, 0], "hi": [0.2, 0.1]},
        "regions: robot 'block': actuator groups must be 0..G-1 with no gaps",
    ),
]


@pytest.mark.parametrize(
    ("path", "value", "message"), [c[1:] for c in BAD_SPECS], ids=[c[0] for c in BAD_SPECS]
)
def test_bad_spec_names_the_field(path, value, message):
    spec = robot_spec_dict()
    robot_from_spec(spec)  # the unbroken spec is fine
    _set(spec, path, value)
    with pytest.raises(RobotSpecError) as info:
        robot_from_spec(spec)
    assert isinstance(info.value, ValueError)
    assert str(info.value).startswith(message), str(info.value)


def test_missing_mesh_file_names_the_field(tmp_path):
    spec = {
        "name": "blob",
        "dim": 3,
        "spacing": 0.01,
        "regions": [{"shape": {"type": "mesh", "path": "meshes/nothing.stl"}}],
    }
    with pytest.raises(RobotSpecError, match=r"^regions\[0\]\.shape\.path: mesh file not found"):
        robot_from_spec(spec, base_dir=tmp_path)
    spec["regions"][0]["shape"]["type"] = "polygon"
    with pytest.raises(RobotSpecError, match=r"^regions\[0\]\.shape\.type: 'polygon' is 2D only"):
        robot_from_spec(spec, base_dir=tmp_path)


def test_bad_spec_files(tmp_path):
    (tmp_path / "r.json").write_text("{}")
    with pytest.raises(RobotSpecError, match="unknown spec file type '.json'"):
        load_robot_spec(tmp_path / "r.json")
    (tmp_path / "r.toml").write_text("name = \n")
    with pytest.raises(RobotSpecError, match="invalid TOML"):
        load_robot_spec(tmp_path / "r.toml")
    (tmp_path / "r.yaml").write_text("- just\n- a list\n")
    with pytest.raises(RobotSpecError, match="top level must be a table"):
        load_robot_spec(tmp_path / "r.yaml")
    (tmp_path / "s.yaml").write_text("name: [unclosed\n")
    with pytest.raises(RobotSpecError, match="invalid YAML"):
        read_robot_spec(tmp_path / "s.yaml")
    with pytest.raises(FileNotFoundError):
        load_robot_spec(tmp_path / "absent.toml")


MINI_SPEC = {
    "toml": 'name = "caf{}"\ndim = 2\nspacing = 0.01\n'
    '[[regions]]\nshape = {{ type = "box", lo = [0, 0], hi = [0.1, 0.1] }}\n',
    "yaml": 'name: "caf{}"\ndim: 2\nspacing: 0.01\n'
    "regions:\n  - shape: {{type: box, lo: [0, 0], hi: [0.1, 0.1]}}\n",
}


@pytest.mark.parametrize("ext", ["toml", "yaml"])
def test_spec_that_is_not_utf8_names_the_file_and_byte_offset(tmp_path, ext):
    good = tmp_path / f"good.{ext}"
    good.write_text(MINI_SPEC[ext].format("\u00e9"), encoding="utf-8")  # UTF-8 is fine
    assert load_robot_spec(good).name == "caf\u00e9"
    bad = tmp_path / f"latin1.{ext}"
    bad.write_bytes(MINI_SPEC[ext].format("\u00e9").encode("latin-1"))  # e-acute = 0xe9
    offset = bad.read_bytes().index(b"\xe9")
    with pytest.raises(RobotSpecError) as e:
        load_robot_spec(bad)
    msg = str(e.value)
    assert str(bad) in msg and f"byte offset {offset}" in msg and "0xe9" in msg
    assert "line 1" in msg and "\n" not in msg


@pytest.mark.parametrize("ext", ["toml", "yaml"])
def test_spec_file_above_the_size_cap_is_refused_before_parsing(tmp_path, ext):
    from softsense.robots.spec import MAX_SPEC_BYTES

    path = tmp_path / f"huge.{ext}"
    # A valid spec padded with a comment: parsing it would succeed, so only the cap refuses.
    text = MINI_SPEC[ext].format("e") + "# " + "x" * MAX_SPEC_BYTES + "\n"
    path.write_text(text)
    with pytest.raises(RobotSpecError) as e:
        load_robot_spec(path)
    msg = str(e.value)
    assert str(path) in msg and f"{len(text):,} bytes" in msg and "1 MiB" in msg
    # Just under the cap it loads.
    path.write_text(MINI_SPEC[ext].format("e") + "# " + "x" * (MAX_SPEC_BYTES // 2) + "\n")
    assert load_robot_spec(path).name == "cafe"


@pytest.mark.parametrize(
    "name,text,match",
    [
        ("deep.toml", "name = " + "[" * 30000 + "]" * 30000 + "\n", "nested too deeply"),
        ("deep.yaml", "name: " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply"),
        ("deep40.toml", "meta = " + "[" * 40 + "]" * 40 + "\n", "nested deeper than 32 levels"),
        (
            "bomb.yaml",
            "name: x\na: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n"
            + "".join(
                f"{c}: &{c} [{', '.join(['*' + p] * 10)}]\n" for p, c in zip("abcdef", "bcdefg")
            )
            + "meta: {x: *g}\n",
            "more than 1,000,000 values",
        ),
    ],
    ids=["toml-30000-deep", "yaml-5000-deep", "toml-40-deep-meta", "yaml-alias-bomb"],
)
def test_hostile_spec_structure_is_one_clean_error(tmp_path, name, text, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(RobotSpecError, match=match) as e:
        read_robot_spec(path)
    assert str(e.value).startswith(f"{path}: ") and "\n" not in str(e.value)


# ---------------------------------------------------------------------------------------------
# Meshes
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("ext", ["stl", "obj"])
def test_box_mesh_robot_fills_the_mesh(tmp_path, ext):
    extents = np.array([0.1, 0.08, 0.06])
    mesh = trimesh.creation.box(extents=extents)
    path = tmp_path / f"box.{ext}"
    mesh.export(path)
    h = 0.01
    robot = mesh_robot(path, h)
    assert robot.dim == 3 and robot.name == "box"
    assert abs(robot.num_particles - mesh.volume / h**3) <= 0.1 * mesh.volume / h**3
    # Every particle lies inside the mesh's bounds (the robot frame is shifted, not scaled).
    assert np.all(np.ptp(robot.x, axis=0) + h <= extents + 1e-9)
    assert np.all(robot.x.min(axis=0) > 0)


def test_sphere_mesh_robot_volume_and_bounds(tmp_path):
    r = 0.05
    h = 2 * r / 13  # a whole number of lattice steps across, so the lattice is centred
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=r)
    mesh.export(tmp_path / "ball.stl")
    robot = mesh_robot(tmp_path / "ball.stl", h)
    expected = mesh.volume / h**3
    assert abs(robot.num_particles - expected) <= 0.1 * expected
    centre = (robot.x.min(axis=0) + robot.x.max(axis=0)) / 2
    assert np.all(np.linalg.norm(robot.x - centre, axis=1) <= r + 1e-9)
    # A scaled copy (a mesh "in millimetres") gives the same particle count.
    mesh.apply_scale(1000.0)
    mesh.export(tmp_path / "ball_mm.stl")
    assert mesh_robot(tmp_path / "ball_mm.stl", h, scale=1e-3).num_particles == robot.num_particles


def test_mesh_spec_with_paint_only_actuator(tmp_path):
    extents = (0.1, 0.08, 0.06)  # centred on the origin: y in [-0.04, 0.04]
    trimesh.creation.box(extents=extents).export(tmp_path / "body.stl")
    spec = {
        "name": "brick",
        "dim": 3,
        "spacing": 0.01,
        "regions": [
            {"shape": {"type": "mesh", "path": "body.stl"}},
            {  # the top half of the mesh, drawn much larger than the mesh itself
                "shape": {"type": "box", "lo": [-1, 0, -1], "hi": [1, 1, 1]},
                "group": 0,
                "fiber": [1, 0, 0],
                "paint_only": True,
            },
        ],
    }
    (tmp_path / "brick.toml").write_text(
        'name = "brick"\ndim = 3\nspacing = 0.01\n'
        '[[regions]]\nshape = { type = "mesh", path = "body.stl" }\n'
        '[[regions]]\nshape = { type = "box", lo = [-1, 0, -1], hi = [1, 1, 1] }\n'
        "group = 0\nfiber = [1, 0, 0]\npaint_only = true\n"
    )
    robot = load_robot_spec(tmp_path / "brick.toml")  # mesh path relative to the spec file
    _assert_same_robot(robot, robot_from_spec(spec, base_dir=tmp_path))
    assert robot.num_particles == 10 * 8 * 6  # nothing added outside the mesh
    top = robot.group == 0
    assert top.sum() == robot.num_particles // 2
    assert robot.x[top, 1].min() > robot.x[~top, 1].max()  # exactly the upper half
    np.testing.assert_allclose(robot.fiber[top], [[1.0, 0.0, 0.0]] * int(top.sum()))
    # The Python API builds the same robot.
    same = mesh_robot(
        tmp_path / "body.stl", 0.01, name="brick", groups=[(Box((-1, 0, -1), (1, 1, 1)), (1, 0, 0))]
    )
    np.testing.assert_array_equal(same.x, robot.x)
    np.testing.assert_array_equal(same.group, robot.group)


def test_mesh_robot_clamp_and_material(tmp_path):
    trimesh.creation.box(extents=(0.1, 0.08, 0.06)).export(tmp_path / "b.stl")
    robot = mesh_robot(
        tmp_path / "b.stl", 0.01, material=Material(E=1e5), clamp=Box((-1, -1, -1), (1, -0.03, 1))
    )
    assert robot.clamped.sum() == 10 * 6  # the bottom layer only
    assert np.all(robot.E == 1e5)


def test_open_mesh_warns_or_errors(tmp_path):
    mesh = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    open_mesh = trimesh.Trimesh(mesh.vertices, mesh.faces[:-1], process=False)
    open_mesh.export(tmp_path / "open.stl")
    with pytest.warns(RobotSpecWarning, match="not watertight"):
        mesh_robot(tmp_path / "open.stl", 0.02)
    spec = {
        "name": "open",
        "dim": 3,
        "spacing": 0.02,
        "regions": [{"shape": {"type": "mesh", "path": "open.stl", "require_watertight": True}}],
    }
    with pytest.raises(RobotSpecError, match=r"^regions\[0\]\.shape\.path: .*not watertight"):
        robot_from_spec(spec, base_dir=tmp_path)


def test_intersection_shape():
    a, b = Box((0, 0), (2, 2)), Box((1, 1), (3, 3))
    both = Intersection([a, b])
    lo, hi = both.bounds()
    np.testing.assert_array_equal(lo, [1, 1])
    np.testing.assert_array_equal(hi, [2, 2])
    pts = np.array([[0.5, 0.5], [1.5, 1.5], [2.5, 2.5]])
    np.testing.assert_array_equal(both.contains(pts), [False, True, False])
    assert Intersection([Box((0, 0), (1, 1)), Box((2, 2), (3, 3))]).is_empty()


# ---------------------------------------------------------------------------------------------
# Simulation
# ---------------------------------------------------------------------------------------------


def test_spec_robot_simulates():
    robot = load_robot_spec(EXAMPLES / "starfish.toml")
    model, state = robot.finalize(res=64)
    assert model.num_groups == 5
    act = as_actuation(model, robot.periodic_actuation(10, model.dt, amplitude=1.0))
    x0 = state.x.numpy().copy()
    out = rollout(model, state, act).x.numpy()
    passive = rollout(model, state, steps=10).x.numpy()
    assert np.all(np.isfinite(out))
    assert not np.allclose(out, x0)  # it moved
    assert not np.allclose(out, passive)  # and the actuation changed the motion


def _leaf_paths(node, prefix=""):
    """Dotted paths of every value in a nested spec (tables, lists and leaves)."""
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for k, v in items:
        path = f"{prefix}.{k}" if prefix else str(k)
        yield path
        if isinstance(v, (dict, list)):
            yield from _leaf_paths(v, path)


@pytest.mark.parametrize("junk", [None, "x", [], {}, True, -1, 1e9, [1, 2, 3], {"a": 1}])
def test_junk_anywhere_gives_a_spec_error(junk):
    """Whatever a field holds, the result is a robot or a RobotSpecError, never a raw
    KeyError/TypeError/IndexError."""
    spec = robot_spec_dict()
    spec["phases"] = [0, 90]
    spec["regions"][2]["rotate"] = 15
    errors = 0
    for path in _leaf_paths(spec):
        broken = copy.deepcopy(spec)
        _set(broken, path, junk)
        try:
            robot_from_spec(broken)
        except RobotSpecError as e:
            errors += 1
            assert e.path and str(e).startswith(e.path), path  # names a field
    assert errors > 0


def test_module_docstring_example_builds(tmp_path):
    import textwrap

    from softsense.robots import spec as spec_module

    block = spec_module.__doc__.split("nesting)::\n")[1].split("\nEach region")[0]
    (tmp_path / "doc.toml").write_text(textwrap.dedent(block))
    robot = load_robot_spec(tmp_path / "doc.toml")
    assert robot.num_groups == 1 and robot.meta == {"author": "me"}
    assert set(np.unique(robot.E)) == {5e4, 1e5}


# ---------------------------------------------------------------------------------------------
# The schema (issue 16): pydantic models with the messages above, and a few more cases
# ---------------------------------------------------------------------------------------------

ALLOWED_TOP = (
    "name, dim, spacing, regions, frequency, amplitude, actuation_strength, material, phases, meta"
)

MORE_BAD_SPECS = [
    # (id, dotted path to change, new value, the whole expected message)
    (
        "unknown-top-lists-allowed",
        "spacng",
        0.01,
        f"spacng: unknown field (did you mean 'spacing'? allowed: {ALLOWED_TOP})",
    ),
    (
        "unknown-shape-lists-allowed",
        "regions.1.shape.radios",
        1,
        "regions[1].shape.radios: unknown field (did you mean 'radius'? allowed: center, radius,"
        " type, rotate, about)",
    ),
    (
        "length-before-entries",
        "regions.1.shape.center",
        [0.1, "x", 0.3],
        "regions[1].shape.center: expected 2 numbers (dim = 2), got 3",
    ),
    (
        "polygon-count-before-vertices",
        "regions.0.shape",
        {"type": "polygon", "vertices": [[0, 0], [1, "x"]]},
        "regions[0].shape.vertices: a polygon needs >= 3 vertices, got 2",
    ),
    (
        "polygon-zero-area",
        "regions.0.shape",
        {"type": "polygon", "vertices": [[0, 0], [0.1, 0], [0.2, 0]]},
        "regions[0].shape.vertices: the polygon has zero area",
    ),
    (
        "type-null",
        "regions.0.shape.type",
        None,
        "regions[0].shape.type: unknown shape type None (expected one of box, ball, polygon, mesh)",
    ),
    (
        "shape-key-not-a-string",
        "regions.0.shape",
        {5: 1},
        "regions[0].shape: keys must be strings, got int 5",
    ),
    ("meta-key-not-a-string", "meta", {5: 1}, "meta: keys must be strings, got int 5"),
    ("described-as-given", "spacing", (1, 2), "spacing: expected a number, got tuple (1, 2)"),
    ("name-blank", "name", "  ", "name: expected a non-empty string, got str '  '"),
    ("group-float", "regions.1.group", 1.0, "regions[1].group: expected an integer, got float 1.0"),
    ("E-bool", "material.E", True, "material.E: expected a number, got bool True"),
    ("union-empty", "regions.0", {"union": []}, "regions[0].union: needs at least one shape"),
    (
        "shape-and-union",
        "regions.0.union",
        [{"type": "ball", "center": [0, 0], "radius": 0.1}],
        "regions[0]: needs exactly one of 'shape' or 'union'",
    ),
    (
        "shape-about-alone",
        "regions.0.shape.about",
        [0, 0],
        "regions[0].shape.about: given without 'rotate'",
    ),
]


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [c[1:] for c in MORE_BAD_SPECS],
    ids=[c[0] for c in MORE_BAD_SPECS],
)
def test_more_bad_specs_give_the_whole_message(path, value, message):
    spec = robot_spec_dict()
    _set(spec, path, value)
    with pytest.raises(RobotSpecError) as info:
        robot_from_spec(spec)
    assert str(info.value) == message


def robot_spec_3d() -> dict:
    """A valid 3D spec with a mesh region whose file does not exist (checked after the spec's
    own tables, so a table error is always the one reported)."""
    return {
        "name": "cube",
        "dim": 3,
        "spacing": 0.02,
        "regions": [
            {"shape": {"type": "box", "lo": [0, 0, 0], "hi": [0.1, 0.1, 0.1]}},
            {"shape": {"type": "mesh", "path": "none.stl", "scale": [1, 1, 1]}, "paint_only": True},
        ],
    }


BAD_SPECS_3D = [
    (
        "rotate-number",
        "regions.0.rotate",
        30,
        "regions[0].rotate: in 3D, expected an axis-angle vector [x, y, z] in degrees (direction"
        " = axis, length = angle), got int 30",
    ),
    (
        "polygon",
        "regions.0.shape",
        {"type": "polygon", "vertices": [[0, 0], [1, 0], [1, 1]]},
        "regions[0].shape.type: 'polygon' is 2D only; this robot has dim = 3",
    ),
    (
        "vector-short",
        "regions.0.shape.lo",
        [0, 0],
        "regions[0].shape.lo: expected 3 numbers (dim = 3), got 2",
    ),
    (
        "scale-entry",
        "regions.1.shape.scale",
        [1, -1, 1],
        "regions[1].shape.scale: must be > 0, got [1.0, -1.0, 1.0]",
    ),
    ("scale-number", "regions.1.shape.scale", 0, "regions[1].shape.scale: must be > 0, got 0"),
    (
        "watertight-str",
        "regions.1.shape.require_watertight",
        "yes",
        "regions[1].shape.require_watertight: expected true or false, got str 'yes'",
    ),
    ("mesh-file", "regions.1.shape.scale", 2, "regions[1].shape.path: mesh file not found: "),
]


@pytest.mark.parametrize(
    ("path", "value", "message"), [c[1:] for c in BAD_SPECS_3D], ids=[c[0] for c in BAD_SPECS_3D]
)
def test_bad_3d_spec_names_the_field(tmp_path, path, value, message):
    spec = robot_spec_3d()
    _set(spec, path, value)
    with pytest.raises(RobotSpecError) as info:
        robot_from_spec(spec, base_dir=tmp_path)
    assert str(info.value).startswith(message), str(info.value)


def test_first_error_in_reading_order():
    """With several mistakes the one reported is the first a reader meets: a table's unknown
    key before its values, an earlier region before a later one, `dim` before the vectors."""
    spec = robot_spec_dict()
    spec["regions"][1]["shape"]["radios"] = 1
    spec["regions"][1]["shape"]["radius"] = -1
    with pytest.raises(RobotSpecError, match=r"^regions\[1\]\.shape\.radios: unknown field"):
        robot_from_spec(spec)
    spec = robot_spec_dict()
    spec["regions"][2]["group"] = "one"
    spec["regions"][0]["shape"]["hi"] = [0.2, "x"]
    with pytest.raises(RobotSpecError, match=r"^regions\[0\]\.shape\.hi\[1\]: expected a number"):
        robot_from_spec(spec)
    spec = robot_spec_3d()
    spec["dim"] = 4
    with pytest.raises(RobotSpecError, match=r"^dim: must be 2 or 3, got 4$"):
        robot_from_spec(spec)
    spec = robot_spec_dict()
    del spec["name"]
    spec["spacing"] = "fine"
    with pytest.raises(RobotSpecError, match=r"^name: required field is missing$"):
        robot_from_spec(spec)


def test_spec_written_in_python_with_numpy_and_tuples():
    """Tuples, NumPy arrays and NumPy scalars build the robot their plain values build; a 3D
    `rotate` may be an array too."""
    plain = robot_spec_dict()
    plain["regions"][1]["rotate"] = 20
    numpyish = copy.deepcopy(plain)
    numpyish["spacing"] = np.float64(0.01)
    numpyish["material"]["E"] = np.float32(5e4)
    numpyish["dim"] = np.int64(2)
    numpyish["regions"][0]["shape"]["hi"] = np.array([0.2, 0.05])
    numpyish["regions"][1]["shape"]["center"] = (0.05, 0.05)
    numpyish["regions"][1]["group"] = np.int32(0)
    numpyish["regions"][1]["rotate"] = np.float64(20)
    numpyish["meta"] = {"kept": (1, 2)}
    a, b = robot_from_spec(plain), robot_from_spec(numpyish)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.group, b.group)
    np.testing.assert_array_equal(a.E, b.E)
    assert b.meta == {"kept": (1, 2)}  # meta is kept as given
    cube = robot_spec_3d()
    cube["regions"] = cube["regions"][:1]
    turned = copy.deepcopy(cube)
    cube["regions"][0]["rotate"] = [0, 0, 30]
    turned["regions"][0]["rotate"] = np.array([0.0, 0.0, 30.0])
    np.testing.assert_array_equal(robot_from_spec(cube).x, robot_from_spec(turned).x)


def test_schema_is_pydantic_and_imported_only_for_a_spec():
    import subprocess
    import sys

    import pydantic

    from softsense.robots.spec_schema import schema

    for dim in (2, 3):
        model = schema(dim)
        assert issubclass(model, pydantic.BaseModel)
        assert model.model_config["extra"] == "forbid" and model.model_config["strict"]
    code = (
        "import sys, softsense.robots; assert 'pydantic' not in sys.modules; "
        "from softsense.robots.spec import robot_from_spec; "
        "robot_from_spec({'name': 'b', 'dim': 2, 'spacing': 0.05, 'regions': "
        "[{'shape': {'type': 'box', 'lo': [0, 0], 'hi': [0.2, 0.2]}}]}); "
        "print('pydantic' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"
