"""Motion datasets: controller gradients, layout, determinism and resume after kill -9."""

from __future__ import annotations

import numpy as np
import pytest

from softsense.cli import main
from softsense.control.open_loop import (
    BacktrackingAdam,
    Task,
    adam_moments,
    adam_step,
    loss_and_gradient,
)
from softsense.data import generate, open_dataset, verify
from softsense.data.motion import PROFILES
from softsense.robots import make_robot
from softsense.sim.adjoint import CheckpointedRollout

from .store_helpers import MOTION_ITEM_FIELDS, assert_stores_identical, kill_after_first_item

FIELDS = (*MOTION_ITEM_FIELDS, "checksum", "done")


@pytest.mark.parametrize("name", ["biped2d", "arm2d"])
def test_controller_gradient_matches_finite_differences(name):
    """dL/dW through tanh(basis W^T), the simulator adjoint and the task loss (float64)."""
    robot = make_robot(name, spacing=1 / 128)
    model, state = robot.finalize(res=64, precision="float64")
    task = Task(robot, model, state, np.random.default_rng(3))
    rng = np.random.default_rng(0)
    weights = rng.normal(0, 0.5, size=(robot.num_groups, 5))
    steps = 60
    roll = CheckpointedRollout(model)
    loss, grad, _ = loss_and_gradient(roll, state, task, weights, steps, robot.frequency, [steps])
    eps = 1e-5
    for g, k in [(0, 0), (1, 4)]:
        up, down = weights.copy(), weights.copy()
        up[g, k] += eps
        down[g, k] -= eps
        lu = loss_and_gradient(roll, state, task, up, steps, robot.frequency, [steps])[0]
        ld = loss_and_gradient(roll, state, task, down, steps, robot.frequency, [steps])[0]
        fd = (lu - ld) / (2 * eps)
        assert abs(fd) > 1e-9
        assert abs(fd - grad[g, k]) <= 1e-4 * abs(fd)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    path = tmp_path_factory.mktemp("motion") / "ref"
    generate("motion", str(path), profile="smoke", robot="biped2d", workers=1, progress=False)
    return path


def _arrays(path):
    store = open_dataset(path)
    return {n: store.load(n) for n in FIELDS}


def test_motion_store_layout(reference):
    prof = PROFILES["smoke"]
    a = _arrays(reference)
    n = prof.restarts * prof.iterations
    robot = make_robot("biped2d")
    assert a["readings"].shape == (n, prof.frames, prof.candidates, 4)
    assert a["target_x"].shape == (n, prof.frames, prof.candidates, 2)
    assert a["restart"].tolist() == [
        r for r in range(prof.restarts) for _ in range(prof.iterations)
    ]
    assert a["iteration"].tolist() == list(range(prof.iterations)) * prof.restarts
    assert np.all(np.diff(a["time"], axis=1) > 0)
    assert a["weights"].shape == (n, robot.num_groups, 5)
    # Different restarts start from different random controllers.
    assert not np.allclose(a["weights"][0], a["weights"][prof.iterations])
    store = open_dataset(reference)
    assert len(store.meta["candidates"]) == prof.candidates
    assert store.meta["robot"]["name"] == "biped2d"
    assert verify(str(reference))["verified"]


def test_motion_identical_for_any_number_of_workers(reference, tmp_path):
    path = tmp_path / "two"
    generate("motion", str(path), profile="smoke", robot="biped2d", workers=2, progress=False)
    assert_stores_identical(reference, path)


def test_motion_resume_after_kill_9(reference, tmp_path):
    path = tmp_path / "killed"
    args = [
        "data",
        "generate",
        "motion",
        "--robot",
        "biped2d",
        "--profile",
        "smoke",
        "--out",
        str(path),
        "--workers",
        "1",
    ]
    prof = PROFILES["smoke"]
    assert kill_after_first_item(args, path) < prof.restarts * prof.iterations
    assert main(args) == 0
    assert_stores_identical(reference, path)


def test_motion_needs_a_locomotion_or_arm_robot(tmp_path):
    with pytest.raises(ValueError, match="motion datasets need --robot"):
        generate("motion", str(tmp_path / "x"), profile="smoke", robot="gripper2d")


def test_motion_3d_robot_on_the_ground_has_finite_gradients(tmp_path):
    """Regression: 3D robots standing on the ground once produced NaN gradients (nodes with
    ~1e-25 of a particle's mass overflowed 1/m^2 in the adjoint of the grid update)."""
    path = tmp_path / "quad"
    generate("motion", str(path), profile="smoke", robot="quadruped3d", workers=1, progress=False)
    store = open_dataset(path)
    assert store.done_mask().all()
    assert np.all(np.isfinite(store.load("weights"))) and np.all(np.isfinite(store.load("loss")))
    assert not np.array_equal(store.load("weights")[0], store.load("weights")[1])  # Adam moved


def test_backtracking_adam_keeps_its_best_iterate_on_a_rough_loss():
    """On a rough 1-D loss the best loss never gets worse; a worse step is taken back and
    retried from the best iterate with half the step."""

    def rough(w):  # a bowl with ripples: plain Adam at this lr overshoots into the ripples
        return float(w[0] ** 2 + 0.3 * np.sin(25 * w[0])), 2 * w + 7.5 * np.cos(25 * w)

    search = BacktrackingAdam(np.array([1.5]), lr=0.4)
    best, rejected = [], 0
    for _ in range(30):
        w = search.weights
        loss, grad = rough(w)
        moments = adam_moments(search.moments, grad)
        previous, scale = search.best, search.scale
        search.update(loss, w, moments)
        best.append(search.best[0])
        if previous is not None and loss > previous[0]:  # rejected: half step from the best
            assert search.best is previous and search.scale == scale / 2
            expected = adam_step(previous[1], previous[2], 0.4 * scale / 2)
            np.testing.assert_array_equal(search.weights, expected)
            rejected += 1
    assert rejected > 0  # the ripples did trip plain steps
    assert all(b2 <= b1 for b1, b2 in zip(best, best[1:]))
    assert best[-1] < rough(np.array([1.5]))[0] - 1.0  # and it does make progress
