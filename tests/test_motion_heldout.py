"""The held-out motion profile: varied controllers per restart, recorded per item, resumable;
the fixed-controller profiles (smoke, quick, paper) unchanged."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, replace

import numpy as np
import pytest
import zarr

from softsense.control.open_loop import (
    ARM_OBJECTIVES,
    BASIS,
    LEGGED_OBJECTIVES,
    Task,
    loss_and_gradient,
    objectives,
)
from softsense.data import generate, open_dataset, verify
from softsense.data.motion import (
    PROFILES,
    VARY_FIELDS,
    dataset_meta,
    draw_restart,
    fields,
    profile_settings,
)
from softsense.robots import make_robot
from softsense.sim.adjoint import CheckpointedRollout

from .store_helpers import MOTION_ITEM_FIELDS, assert_stores_identical

#: The per-item fields of a motion store before varied controllers (and still without them).
OLD_FIELDS = MOTION_ITEM_FIELDS
#: The keys of a profile in a fixed-controller store's settings (``asdict`` of the old class).
OLD_PROFILE_KEYS = {
    "name",
    "restarts",
    "iterations",
    "duration_s",
    "frames",
    "candidates",
    "lr",
    "init_scale",
}
#: A tiny varied profile: 4 restarts cover the 4 legged objectives (2 for arms, twice).
TINY = replace(PROFILES["smoke"], name="tiny-vary", restarts=4, vary=True)


def _tiny_store(path, robot: str):
    return generate("motion", str(path), profile=TINY, robot=robot, workers=1, progress=False)


@pytest.fixture(scope="module")
def biped_vary(tmp_path_factory):
    path = tmp_path_factory.mktemp("heldout") / "biped"
    _tiny_store(path, "biped2d")
    return path


def test_heldout_profile_splits_by_restart_at_about_quicks_size():
    held, quick = PROFILES["heldout"], PROFILES["quick"]
    assert held.vary and not quick.vary
    assert held.restarts >= 12  # disjoint train / validation / test restarts
    frames = held.restarts * held.iterations * held.frames
    assert 0.8 <= frames / (quick.restarts * quick.iterations * quick.frames) <= 1.5
    assert held.duration_s == quick.duration_s


def test_draws_differ_between_restarts_and_repeat_for_the_same_seed_and_restart():
    robot = make_robot("biped2d")
    prof = PROFILES["heldout"]
    draws = [draw_restart(robot, prof, 7, r) for r in range(prof.restarts)]
    assert draws == [draw_restart(robot, prof, 7, r) for r in range(prof.restarts)]
    freqs = [d.frequency_hz for d in draws]
    scales = [d.init_scale for d in draws]
    assert len(set(freqs)) == len(draws) and len(set(scales)) == len(draws)
    low, high = prof.frequency_factor
    assert all(low * robot.frequency <= f <= high * robot.frequency for f in freqs)
    assert min(freqs) < robot.frequency < max(freqs)  # both sides of the robot's own frequency
    assert all(prof.init_scale_range[0] <= s <= prof.init_scale_range[1] for s in scales)
    # Every objective, each on as many restarts as possible (18 over 4: 5, 5, 4, 4).
    counts = np.bincount([d.objective for d in draws], minlength=len(LEGGED_OBJECTIVES))
    assert counts.tolist() == [5, 5, 4, 4]
    # Another base seed draws other controllers for the same restarts.
    other = [draw_restart(robot, prof, 8, r) for r in range(prof.restarts)]
    assert all(a.frequency_hz != b.frequency_hz for a, b in zip(draws, other))
    arm = make_robot("arm2d")
    assert {draw_restart(arm, prof, 7, r).objective for r in range(4)} == {0, 1}
    assert objectives(arm) == ARM_OBJECTIVES


@pytest.mark.parametrize("name", ["smoke", "quick", "paper"])
def test_fixed_controller_profiles_are_unchanged(name):
    """Nothing is drawn, no field or setting is added: those stores stay bit-identical."""
    prof = PROFILES[name]
    robot = make_robot("biped2d")
    assert not prof.vary
    assert tuple(fields(robot, prof)) == OLD_FIELDS
    settings = profile_settings(prof)
    assert set(settings) == OLD_PROFILE_KEYS
    assert settings == {k: v for k, v in asdict(prof).items() if k in OLD_PROFILE_KEYS}
    assert "objectives" not in dataset_meta(robot, prof)
    for r in range(3):
        d = draw_restart(robot, prof, 0, r)
        assert (d.objective, d.frequency_hz, d.init_scale) == (0, robot.frequency, 0.5)


def test_smoke_store_has_the_old_fields(tmp_path):
    store = generate(
        "motion", str(tmp_path / "s"), profile="smoke", robot="biped2d", workers=1, progress=False
    )
    assert tuple(store.fields) == OLD_FIELDS
    assert set(store.settings["profile"]) == OLD_PROFILE_KEYS


def test_varied_store_records_what_was_drawn(biped_vary):
    store = open_dataset(biped_vary)
    robot = make_robot("biped2d")
    assert tuple(store.fields) == OLD_FIELDS + tuple(VARY_FIELDS)
    assert store.meta["objectives"] == list(LEGGED_OBJECTIVES)
    assert store.settings["profile"]["vary"] is True
    restart = store.load("restart")
    draws = [draw_restart(robot, TINY, 0, int(r)) for r in restart]
    assert store.load("objective").tolist() == [d.objective for d in draws]
    assert store.load("frequency_hz").tolist() == [d.frequency_hz for d in draws]
    assert store.load("init_scale").tolist() == [d.init_scale for d in draws]
    assert sorted(set(store.load("objective").tolist())) == [0, 1, 2, 3]
    # The first controller of each restart is drawn with that restart's own weight scale.
    first = store.load("iteration") == 0
    for r, w in zip(restart[first], store.load("weights")[first]):
        rng = np.random.default_rng([0, int(r)])
        expected = rng.normal(0.0, draws[int(r) * TINY.iterations].init_scale, size=w.shape)
        np.testing.assert_array_equal(w, expected)
    assert verify(str(biped_vary))["verified"]


def test_varied_store_losses_are_the_drawn_objectives(biped_vary):
    """The stored loss is each restart's own objective, evaluated at its drawn frequency."""
    store = open_dataset(biped_vary)
    loss, com, objective = store.load("loss"), store.load("com"), store.load("objective")
    end = com[:, -1].astype(np.float64)  # centre of mass at the end of the rollout
    for i, o in enumerate(objective):
        name = LEGGED_OBJECTIVES[o]
        if name == "walk +x":
            assert loss[i] == pytest.approx(-end[i, 0], abs=1e-6)
        elif name == "walk -x":
            assert loss[i] == pytest.approx(end[i, 0], abs=1e-6)
        elif name == "raise":
            assert loss[i] == pytest.approx(-end[i, 1], abs=1e-6)
        else:
            assert 0.0 <= loss[i] < 1e-4  # squared drift (m^2) over 0.02 s
    # Recomputing item 2 (restart 1) at the stored frequency gives the stored loss exactly; at
    # the robot's own frequency it does not.
    robot = make_robot("biped2d")
    model, state = robot.finalize()
    task = Task(robot, model, state, np.random.default_rng([0, 1]), objective=int(objective[2]))
    steps = int(store.load("time")[2, -1] / model.dt + 0.5)
    every = steps // TINY.frames
    observe = list(range(every, steps + 1, every))
    roll = CheckpointedRollout(model)
    w = store.load("weights")[2]
    again = loss_and_gradient(roll, state, task, w, steps, store.load("frequency_hz")[2], observe)
    assert again[0] == loss[2]
    assert loss_and_gradient(roll, state, task, w, steps, robot.frequency, observe)[0] != loss[2]


def test_arm_reach_low_targets_sit_lower_and_further_to_the_side():
    robot = make_robot("arm2d")
    model, state = robot.finalize()
    base = state.x.numpy()[robot.clamped].mean(axis=0)
    for seed in range(5):
        for objective, (r_lo, r_hi), (a_lo, a_hi) in [
            (0, (0.6, 0.6), (0.0, 0.9)),
            (1, (0.3, 0.5), (0.8, 1.6)),
        ]:
            task = Task(robot, model, state, np.random.default_rng(seed), objective=objective)
            offset = task.target - base
            reach = np.hypot(*offset) / robot.extent[1]
            angle = abs(np.arctan2(offset[0], offset[1]))
            assert r_lo - 1e-6 <= reach <= r_hi + 1e-6
            assert a_lo - 1e-6 <= angle <= a_hi + 1e-6
    with pytest.raises(ValueError, match="objective 2 out of range for arm2d"):
        Task(robot, model, state, np.random.default_rng(0), objective=2)


@pytest.mark.parametrize(
    "name,objective",
    [("biped2d", o) for o in range(len(LEGGED_OBJECTIVES))]
    + [("arm2d", o) for o in range(len(ARM_OBJECTIVES))],
)
def test_every_objective_gradient_matches_a_finite_difference(name, objective):
    """dL/dW along one random direction, at a frequency other than the robot's (float64)."""
    robot = make_robot(name, spacing=1 / 128)
    model, state = robot.finalize(res=64, precision="float64")
    task = Task(robot, model, state, np.random.default_rng(3), objective=objective)
    rng = np.random.default_rng(0)
    weights = rng.normal(0, 0.5, size=(robot.num_groups, BASIS + 1))
    direction = rng.normal(size=weights.shape)
    direction /= np.linalg.norm(direction)
    steps, frequency = 60, 1.37 * robot.frequency
    roll = CheckpointedRollout(model)
    _, grad, _ = loss_and_gradient(roll, state, task, weights, steps, frequency, [steps])
    eps = 1e-5
    up = loss_and_gradient(roll, state, task, weights + eps * direction, steps, frequency, [steps])
    down = loss_and_gradient(
        roll, state, task, weights - eps * direction, steps, frequency, [steps]
    )
    fd = (up[0] - down[0]) / (2 * eps)
    assert np.isfinite(grad).all()
    assert abs(fd) > 1e-9
    assert abs(fd - np.sum(grad * direction)) <= 1e-4 * abs(fd)


def test_a_corrupted_draw_field_is_regenerated_to_the_same_store(biped_vary, tmp_path):
    """The new fields are under the item checksum: a flipped frequency is found and redone."""
    path = tmp_path / "damaged"
    shutil.copytree(biped_vary, path)
    g = zarr.open_group(str(path), mode="r+")
    g["frequency_hz"][2] = 1.0
    g["objective"][5] = 3
    generate("motion", str(path), profile=TINY, robot="biped2d", workers=1, progress=False)
    assert_stores_identical(biped_vary, path)


_GENERATE = """
import sys
from dataclasses import replace
from softsense.data import generate
from softsense.data.motion import PROFILES
profile = replace(PROFILES["smoke"], name="tiny-vary", restarts=4, vary=True)
generate("motion", sys.argv[1], profile=profile, robot="biped2d", workers=1, progress=False)
"""


def test_varied_store_resumes_after_kill_9_to_the_same_store(biped_vary, tmp_path):
    path = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-c", _GENERATE, str(path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    done = 0
    deadline = time.time() + 180
    try:
        while time.time() < deadline and proc.poll() is None and done < 1:
            try:
                done = int(np.asarray(zarr.open_group(str(path), mode="r")["done"][:]).sum())
            except Exception:  # the store is still being created
                done = 0
            time.sleep(0.005)
        assert proc.poll() is None, "the generation finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert 1 <= done < TINY.restarts * TINY.iterations
    _tiny_store(path, "biped2d")
    assert_stores_identical(biped_vary, path)


def test_a_larger_varied_store_begins_with_the_smaller_ones_restarts(tmp_path, biped_vary):
    """heldout-large is heldout with more restarts: restart r of a store does not depend on
    how many restarts the store has (the draws, weights and rollouts depend on (seed, r)
    only), so the learning curve's store holds the evaluation store's motions."""
    large, held = PROFILES["heldout-large"], PROFILES["heldout"]
    assert large.restarts > held.restarts
    assert replace(large, name=held.name, restarts=held.restarts) == held
    smaller = replace(TINY, restarts=3)
    generate(
        "motion", str(tmp_path / "s"), profile=smaller, robot="biped2d", workers=1, progress=False
    )
    small, big = open_dataset(str(tmp_path / "s")), open_dataset(str(biped_vary))
    n = smaller.restarts * smaller.iterations
    assert big.items > n
    for name in ("readings", "target_x", "restart", "objective", "frequency_hz", "loss"):
        np.testing.assert_array_equal(np.asarray(small[name][:n]), np.asarray(big[name][:n]))


@pytest.mark.parametrize("name", ["heldout", "heldout-large"])
def test_the_heldout_profiles_are_unchanged_by_the_disturbed_one(name):
    """heldout-disturbed adds a setting, a field and meta of its own; the varied profiles
    record none of them, so their stores stay bit-identical (the store itself: the smaller
    varied store above is checked item for item against heldout-disturbed's nominal
    restarts in tests/test_domain_randomisation.py)."""
    from softsense.data.motion import VARY_SETTINGS

    prof = PROFILES[name]
    robot = make_robot("biped2d")
    assert prof.vary and not prof.disturbed
    assert tuple(fields(robot, prof)) == OLD_FIELDS + tuple(VARY_FIELDS)
    assert set(profile_settings(prof)) == OLD_PROFILE_KEYS | set(VARY_SETTINGS)
    meta = dataset_meta(robot, prof)
    assert "scenarios" not in meta and "restart_scenarios" not in meta
    disturbed = PROFILES["heldout-disturbed"]
    assert replace(disturbed, name=name, disturbed=False, restarts=prof.restarts) == prof
