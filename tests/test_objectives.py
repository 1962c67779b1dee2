"""Motion objectives chosen by the robot's kind (clamped or free), not its name: the library
robots keep their tuples, a user's clamped robot reaches, ``explore`` spreads the deformation,
every loss's gradient is its finite difference, and ``--objective`` reaches the store."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from softsense.cli import main
from softsense.control.open_loop import (
    ARM_OBJECTIVES,
    LEGGED_OBJECTIVES,
    Task,
    default_tip,
    explore_loss,
    is_clamped,
    objective_by_name,
    objective_names,
    objectives,
)
from softsense.data import generate, open_dataset
from softsense.data.motion import PROFILES
from softsense.robots import make_robot
from softsense.robots.spec import robot_from_spec

WALK = ("walk +x", "walk -x", "raise", "stay")
REACH = ("reach", "reach low")
#: Today's tuples, written out: the heldout profile cycles through them by index
#: (``restart % len``), so stores depend on their length and order.
LIBRARY = {
    "biped2d": WALK,
    "arm2d": REACH,
    "elephant2d": WALK,
    "gripper2d": WALK,  # clamped over its top: its default tip (the palm) cannot move
    "arm3d": REACH,
    "quadruped3d": WALK,
    "hexapod3d": WALK,
}


def finger_spec(clamp_top: bool = False) -> dict:
    """A 2D soft finger (a 4 x 20 cm column of two muscles), clamped over 2 cm at its base (or
    its top), not a library robot."""
    clamp = [0, 0.18] if clamp_top else [0, 0]
    return {
        "name": "finger",
        "dim": 2,
        "spacing": 0.01,
        "material": {"E": 5e4},
        "regions": [
            {"shape": {"type": "box", "lo": [0, 0], "hi": [0.02, 0.2]}, "group": 0},
            {"shape": {"type": "box", "lo": [0.02, 0], "hi": [0.04, 0.2]}, "group": 1},
            {
                "shape": {"type": "box", "lo": clamp, "hi": [0.04, clamp[1] + 0.02]},
                "clamped": True,
            },
        ],
    }


@pytest.mark.parametrize("name", list(LIBRARY))
def test_library_objective_tuples_are_unchanged(name):
    robot = make_robot(name)
    assert objectives(robot) == LIBRARY[name]
    assert objective_names(robot) == (*LIBRARY[name], "explore")  # new names come after
    assert LEGGED_OBJECTIVES == WALK and ARM_OBJECTIVES == REACH


def test_a_clamped_spec_robot_gets_the_clamped_objectives():
    finger = robot_from_spec(finger_spec())
    assert finger.name == "finger" and finger.clamped.any()
    assert is_clamped(finger)
    assert objectives(finger) == REACH
    assert objective_by_name(finger, "reach") == 0
    assert objective_by_name(finger, "explore") == 2
    with pytest.raises(ValueError, match="unknown objective 'locomotion' for finger"):
        objective_by_name(finger, "locomotion")  # walking is for free robots
    # Its default task reaches with its tip to a target above its clamp.
    model, state = finger.finalize()
    task = Task(finger, model, state, np.random.default_rng(0))
    assert task.name == "reach" and task.arm
    base = state.x.numpy()[finger.clamped].mean(axis=0)
    assert task.target[1] > base[1]
    # Without the clamp the same shape is free: it walks.
    free = finger_spec()
    free["regions"] = free["regions"][:2]
    assert objectives(robot_from_spec(free)) == WALK
    assert objective_by_name(robot_from_spec(free), "locomotion") == 0


def test_a_robot_clamped_at_its_top_reaches_with_a_given_tip_below_its_clamp():
    hanging = robot_from_spec(finger_spec(clamp_top=True))
    assert objectives(hanging) == WALK  # the top 5 % are clamped: nothing to reach with
    low = hanging.x[:, 1] < 0.02
    assert objectives(hanging, tip=low) == REACH
    model, state = hanging.finalize()
    task = Task(hanging, model, state, np.random.default_rng(1), objective="reach", tip=low)
    assert task.tip.sum() == low.sum()
    base = state.x.numpy()[hanging.clamped].mean(axis=0)
    assert task.target[1] < base[1]  # on the tip's side of the clamp
    with pytest.raises(ValueError, match="tip of finger holds clamped particles"):
        Task(hanging, model, state, np.random.default_rng(1), tip=hanging.clamped)


def _all_tasks():
    cases = [(name, o) for name in ("biped2d", "arm2d") for o in objective_names(make_robot(name))]
    return cases + [("finger", o) for o in objective_names(robot_from_spec(finger_spec()))]


def _robot(name: str):
    if name == "finger":
        return robot_from_spec(finger_spec())
    return make_robot(name, spacing=1 / 64)


@pytest.mark.parametrize("name,objective", _all_tasks())
def test_every_objective_gradient_matches_central_differences(name, objective):
    """dL/dx of `Task.__call__` on random positions near rest, float64, along random
    directions and per coordinate, to rtol 1e-5."""
    robot = _robot(name)
    model, state = robot.finalize(precision="float64")
    tip = robot.x[:, 1] > 0.15 if name == "finger" else None  # a named particle set
    task = Task(robot, model, state, np.random.default_rng(3), objective=objective, tip=tip)
    rng = np.random.default_rng(0)
    x0 = state.x.numpy().astype(np.float64)
    theta = 0.3  # turned and moved, then deformed: the rigid fit has work to do
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    x = x0 @ rot.T + [0.05, -0.02] + rng.normal(0, 0.01, x0.shape)
    loss, grad = task(x)
    assert grad.shape == x.shape and np.isfinite(loss)
    eps = 1e-6
    for _ in range(3):
        d = rng.normal(size=x.shape)
        fd = (task(x + eps * d)[0] - task(x - eps * d)[0]) / (2 * eps)
        assert abs(fd) > 1e-9
        assert abs(fd - np.sum(grad * d)) <= 1e-5 * abs(fd)
    for p, k in zip(rng.choice(len(x), 8, replace=False), rng.integers(0, 2, 8), strict=True):
        e = np.zeros_like(x)
        e[p, k] = eps
        fd = (task(x + e)[0] - task(x - e)[0]) / (2 * eps)
        assert abs(fd - grad[p, k]) <= 1e-5 * max(abs(fd), 1e-9)


def test_explore_rewards_spread_deformation_and_ignores_rigid_motion():
    rng = np.random.default_rng(0)
    x0 = rng.uniform(0, 0.2, (300, 3))
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot *= np.sign(np.linalg.det(rot))  # a rotation
    rigid = x0 @ rot.T + [0.3, 0.1, -0.2]
    assert abs(explore_loss(rigid, x0, clamped=False)[0]) < 1e-12  # walking is no deformation
    assert abs(explore_loss(x0, x0, clamped=True)[0]) == 0.0
    # A planted deformation: stretch along x about the centre; more spread, lower loss.
    c = x0.mean(axis=0)
    losses = []
    for s in (0.0, 0.05, 0.1, 0.2):
        x = x0.copy()
        x[:, 0] = c[0] + (1 + s) * (x0[:, 0] - c[0])
        losses.append(explore_loss(x @ rot.T, x0, clamped=False)[0])
    assert losses[0] == pytest.approx(0.0, abs=1e-12)
    assert all(b < a for a, b in zip(losses, losses[1:], strict=False))
    # The stretch by s moves particle p by s (x_p - c_x) along x: minus s^2 var(x0_x), m^2,
    # less the little a best-fit turn takes away from a sample that is not quite symmetric.
    bound = -(0.1**2) * x0[:, 0].var()
    assert bound <= losses[2] <= 0.99 * bound
    clamped = [explore_loss(x0 + [s, 0, 0], x0, clamped=True)[0] for s in (0.01, 0.02)]
    assert clamped[1] < clamped[0] < 0  # a clamped robot's displacement is all deformation


def test_objective_flag_reaches_the_store(tmp_path):
    out = tmp_path / "explore"
    args = ["data", "generate", "motion", "--robot", "arm2d", "--profile", "smoke"]
    assert main([*args, "--objective", "explore", "--out", str(out), "--workers", "1"]) == 0
    store = open_dataset(out)
    assert store.settings["objective"] == "explore" and store.meta["objective"] == "explore"
    loss = store.load("loss")
    assert (loss <= 0).all() and (loss > -1e-2).all()  # minus a spread (m^2), not a distance
    # The default objective, named or not, is the default store (nothing recorded).
    default = tmp_path / "reach"
    assert main([*args, "--objective", "reach", "--out", str(default), "--workers", "1"]) == 0
    store = open_dataset(default)
    assert "objective" not in store.settings and "objective" not in store.meta
    assert (store.load("loss") > 0).all()  # squared tip-to-target distances
    assert main([*args, "--objective", "walk +x", "--out", str(tmp_path / "x")]) == 2


def test_objective_with_a_varied_profile_is_every_restarts(tmp_path):
    """With a ``vary`` profile the chosen objective replaces the cycle (its draws of frequency
    and weight scale stay those of the restart)."""
    tiny = replace(PROFILES["smoke"], name="tiny-vary", restarts=3, iterations=1, vary=True)
    store = generate(
        "motion",
        str(tmp_path / "v"),
        tiny,
        robot="biped2d",
        workers=1,
        progress=False,
        objective="locomotion",
    )
    assert store.settings["objective"] == "walk +x"
    assert store.meta["objectives"] == ["walk +x"]
    assert store.load("objective").tolist() == [0, 0, 0]
    com = store.load("com")
    assert np.allclose(store.load("loss"), -com[:, -1, 0], atol=1e-5)  # -x of the centre


def test_the_flag_help_names_every_objective():
    import argparse

    from softsense.cli import build_parser
    from softsense.control.open_loop import ALIASES, EXTRA_OBJECTIVES

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    data = next(
        a for a in sub.choices["data"]._actions if isinstance(a, argparse._SubParsersAction)
    )
    help_text = next(
        a.help for a in data.choices["generate"]._actions if "--objective" in a.option_strings
    )
    for name in (*LEGGED_OBJECTIVES, *ARM_OBJECTIVES, *EXTRA_OBJECTIVES, *ALIASES):
        assert name in help_text


def test_default_tip_is_the_top_row_of_a_small_lattice():
    """A 12 x 12 lattice: its top row is 8 % of the particles, so the 95 % quantile is the
    row's own height and 'above it' is empty; the tip is then that row. A cloud with no ties
    keeps the strict top 5 %; arm2d's tip is what it was (the strict rule found particles)."""
    g = np.stack(np.meshgrid(np.arange(12.0), np.arange(12.0)), -1).reshape(-1, 2) * 0.005
    tip = default_tip(g)
    assert tip.sum() == 12 and np.all(g[tip, 1] == g[:, 1].max())
    cloud = np.random.default_rng(0).uniform(size=(1000, 2))
    assert default_tip(cloud).sum() == 50
    x = np.asarray(make_robot("arm2d").x, np.float64)
    np.testing.assert_array_equal(default_tip(x), x[:, 1] > np.quantile(x[:, 1], 0.95))
