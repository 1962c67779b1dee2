"""The robot library: every morphology builds, rests stably, and moves under its actuation."""

from __future__ import annotations

import numpy as np
import pytest

from softsense.robots import (
    ARMS,
    LEGGED,
    ROBOTS,
    Ball,
    Box,
    Material,
    Polygon,
    RobotBuilder,
    Rotated,
    TriangleMesh,
    make_robot,
)
from softsense.robots.objects import OBJECT_KINDS, grasp_object
from softsense.sim import as_actuation, rollout


@pytest.fixture(scope="module")
def robots():
    return {name: make_robot(name) for name in ROBOTS}


@pytest.mark.parametrize("name", list(ROBOTS))
def test_robot_builds_with_documented_structure(robots, name):
    r = robots[name]
    assert r.name == name and r.dim == (2 if name.endswith("2d") else 3)
    if r.dim == 2:
        assert 2000 <= r.num_particles <= 10_000  # "several thousand"
    else:
        assert 5000 <= r.num_particles <= 20_000
    assert np.sum(~r.clamped) >= 400  # enough candidate sensor particles
    assert r.num_groups >= 4 and min(r.group_sizes()) > 50
    assert len(r.phases) == r.num_groups
    np.testing.assert_allclose(np.linalg.norm(r.fiber, axis=1), 1.0, rtol=1e-12)
    assert r.x[:, 1].min() == pytest.approx(r.spacing / 2)  # standing at y = 0
    assert r.clamped.any() == (name in ARMS or name == "gripper2d")


SECONDS = 1.0  # >= 2000 steps for every robot (dt <= 3.8e-4 s)


@pytest.fixture(scope="module")
def runs(robots):
    """Per robot, lazily: (model, steps, x0, x after SECONDS at rest, x after SECONDS actuated)."""
    cache = {}

    def get(name):
        if name not in cache:
            r = robots[name]
            model, state = r.finalize()
            steps = int(SECONDS / model.dt)
            rest = rollout(model, state, steps=steps).x.numpy()
            act = as_actuation(model, r.periodic_actuation(steps, model.dt))
            moved = rollout(model, state, act).x.numpy()
            cache[name] = (model, steps, state.x.numpy(), rest, moved)
        return cache[name]

    return get


@pytest.mark.parametrize("name", list(ROBOTS))
def test_robot_rests_stably_for_2000_steps(runs, name):
    """No actuation: stays finite (rollout raises otherwise) and does not sink through the
    ground."""
    model, steps, _, rest, _ = runs(name)
    assert steps >= 2000
    assert np.all(np.isfinite(rest))
    assert rest[:, 1].min() >= model.ground_height - model.dx


@pytest.mark.parametrize("name", LEGGED)
def test_legged_robot_moves_its_centre_of_mass(runs, name):
    """Its default actuation moves the centre of mass well beyond where passive settling
    takes it in the same time (measured in 1 s: biped 3.5 cm, elephant 2.2 cm beyond its
    1.9 cm forward lean at rest, quadruped 1.1 cm, hexapod 1.2 cm)."""
    model, _, x0, rest, moved = runs(name)
    passive = rest[:, 0].mean() - x0[:, 0].mean()
    active = moved[:, 0].mean() - x0[:, 0].mean()
    assert abs(active - passive) > 5e-3
    assert moved[:, 1].min() >= model.ground_height - model.dx


@pytest.mark.parametrize("name", ARMS)
def test_arm_deflects(robots, runs, name):
    r = robots[name]
    _, _, x0, rest, x1 = runs(name)
    top = x0[:, 1] > np.quantile(x0[:, 1], 0.95)
    tip_motion = np.linalg.norm(x1[top] - x0[top], axis=1).mean()
    assert tip_motion > 0.02  # the free end swings by centimetres
    assert tip_motion > 5 * np.linalg.norm(rest[top] - x0[top], axis=1).mean()
    assert np.array_equal(x1[r.clamped], x0[r.clamped])  # the base holds


def test_gripper_fingers_close_when_the_inner_muscles_contract(robots):
    r = robots["gripper2d"]
    model, state = r.finalize()
    steps = int(0.25 / model.dt)  # a quarter period: the inner muscles at full contraction
    final = rollout(model, state, as_actuation(model, r.periodic_actuation(steps, model.dt)))
    x0, x1 = state.x.numpy(), final.x.numpy()
    tips = x0[:, 1] < np.quantile(x0[:, 1], 0.05)
    left, right = tips & (x0[:, 0] < x0[:, 0].mean()), tips & (x0[:, 0] > x0[:, 0].mean())
    gap0 = x0[right, 0].mean() - x0[left, 0].mean()
    gap1 = x1[right, 0].mean() - x1[left, 0].mean()
    assert gap1 < gap0 - 0.01


def test_shapes_membership():
    pts = np.array([[0.5, 0.5], [1.5, 0.5], [0.05, 0.5]])
    assert Box((0, 0), (1, 1)).contains(pts).tolist() == [True, False, True]
    assert Ball((0.5, 0.5), 0.3).contains(pts).tolist() == [True, False, False]
    tri = Polygon([[0, 0], [1, 0], [0, 1]])
    assert tri.contains(np.array([[0.2, 0.2], [0.8, 0.8]])).tolist() == [True, False]
    diamond = Rotated(Box((0, 0), (1, 1)), np.pi / 4)
    assert diamond.contains(np.array([[0.5, 1.1], [0.05, 0.05]])).tolist() == [True, False]
    lo, hi = diamond.bounds()
    np.testing.assert_allclose(hi - lo, [np.sqrt(2)] * 2)
    u = Box((0, 0), (1, 1)) | Ball((2, 0.5), 0.6)
    assert u.contains(pts).tolist() == [True, True, True]


def test_triangle_mesh_winding_number():
    # A unit cube as 12 outward triangles.
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    cube = TriangleMesh(v, faces)
    w = cube.winding_number(np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [0.9, 0.1, 0.5]]))
    np.testing.assert_allclose(np.abs(w), [1, 0, 1], atol=1e-9)


def test_builder_samples_volume_and_paints_regions():
    rb = RobotBuilder("test", 2, spacing=0.01, material=Material(E=1e4))
    rb.add(Box((0, 0), (0.4, 0.2)))
    rb.add(Box((0, 0), (0.1, 0.2)), group=0, fiber=(1, 0), material=Material(E=3e4))
    r = rb.build(phases=[0.0])
    assert r.num_particles == 40 * 20
    muscle = r.group == 0
    assert muscle.sum() == 10 * 20
    assert np.all(r.E[muscle] == 3e4) and np.all(r.E[~muscle] == 1e4)
    np.testing.assert_allclose(r.fiber[muscle], [[1, 0]] * int(muscle.sum()))


@pytest.mark.parametrize(
    "build,match",
    [
        (lambda rb: rb.build(), "has no regions"),
        (lambda rb: rb.add(Box((0, 0), (1, 1)), group=1).build(), "groups must be 0..G-1"),
        (lambda rb: rb.add(Box((0, 0, 0), (1, 1, 1))), "3D shape cannot be added"),
        (lambda rb: rb.add(Box((0, 0), (1, 1)), fiber=(0, 0)), "non-zero 2-vector"),
        (lambda rb: rb.add(Box((0, 0), (1, 1)), group=0).build(phases=[0, 1]), "2 phases for 1"),
    ],
)
def test_builder_errors_name_the_problem(build, match):
    with pytest.raises(ValueError, match=match):
        build(RobotBuilder("bad", 2, spacing=0.1))


def test_unknown_robot_lists_the_library():
    with pytest.raises(ValueError, match="available: biped2d, arm2d"):
        make_robot("octopus")


@pytest.mark.parametrize("kind", OBJECT_KINDS)
def test_grasp_objects(kind):
    o = grasp_object(kind, size=0.1, center=(0.5, 0.1), E=123.0)
    assert o.num_particles > 100 and o.num_groups == 0
    np.testing.assert_allclose((o.x.min(0) + o.x.max(0)) / 2, (0.5, 0.1), atol=0.01)
    assert np.all(o.E == 123.0)
    width = np.ptp(o.x[:, 0])
    if kind == "diamond":
        assert width == pytest.approx(0.1 * np.sqrt(2), abs=0.01)
    else:
        assert width == pytest.approx(0.1, abs=0.01)


def test_gripper_and_object_share_the_grid(robots):
    """The gripper and a softer ball it will squeeze build into one model."""
    ball = grasp_object("ball", size=0.1, center=(0.5, 0.07), E=1e3)
    model, state = robots["gripper2d"].to_builder(extra=[ball]).finalize()
    assert model.num_particles == robots["gripper2d"].num_particles + ball.num_particles
    E = model.E.numpy()
    assert set(np.unique(E)) == {1e3, 5e4}
    final = rollout(model, state, steps=200)
    assert np.all(np.isfinite(final.x.numpy()))
