"""The examples double as smoke tests of the public API; the benchmark entry points say what
they are doing while they run (and only where someone is watching)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from softsense.bench.sim_bench import run_sim_benchmark

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_gradient_descent_on_actuation_makes_the_crawler_walk():
    history = _load("differentiable_rollout").main(iterations=4)
    assert history[-1] > history[0] + 0.01  # at least 1 cm further after 3 Adam steps


def _phase_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("bench sim 2D:")]


def test_bench_sim_announces_each_phase_on_stderr(capsys):
    r = run_sim_benchmark(dim=2, steps=2, backward_steps=2, repeats=1, peer=False, progress=True)
    out, err = capsys.readouterr()
    lines = _phase_lines(err)
    assert [line.split(" ", 4)[3] for line in lines[:-1]] == ["[1/4]", "[2/4]", "[3/4]", "[4/4]"]
    assert "compiling" in lines[0] and "forward: best of 1 runs of 2 steps" in lines[1]
    assert "forward+backward" in lines[2] and "forward+backward" in lines[3]
    assert lines[-1].startswith("bench sim 2D: done")
    assert not _phase_lines(out)  # stdout stays the result's (e.g. --json)
    assert r["forward_pps"] > 0 and r["backward_pps"] > 0


def test_bench_sim_is_quiet_when_stderr_is_not_a_terminal(capsys):
    run_sim_benchmark(dim=2, steps=2, backward_steps=2, repeats=1, peer=False)  # progress=None
    out, err = capsys.readouterr()
    assert not _phase_lines(err) and not _phase_lines(out)


def test_own_robot_finger_is_a_clamped_two_chamber_finger_that_bends_both_ways():
    """examples/own_robot/finger.toml (the robot `softsense place` is shown on): clamped at its
    base, two chambers of the same size, and each chamber alone bends the tip to its own side,
    by the same amount, with a finite state."""
    import numpy as np

    from softsense.control.open_loop import is_clamped
    from softsense.robots import is_library_robot, resolve_robot
    from softsense.sim.solver import as_actuation, rollout

    robot = resolve_robot(EXAMPLES / "own_robot" / "finger.toml")
    assert robot.name == "finger" and robot.dim == 2 and not is_library_robot(robot)
    assert 600 <= robot.num_particles <= 1000 and robot.num_groups == 2
    assert is_clamped(robot)  # a fixed-base robot: its motion data reaches
    x0 = robot.x
    clamped_y, free_y = x0[robot.clamped, 1], x0[~robot.clamped, 1]
    assert clamped_y.max() < free_y.min() and clamped_y.max() - clamped_y.min() < 0.02  # a base
    left, right = robot.group == 0, robot.group == 1
    assert left.sum() == right.sum()
    assert x0[left, 0].max() < x0[right, 0].min()  # group 0 is the left chamber
    model, state = robot.finalize()
    x0 = state.x.numpy()
    tip = x0[:, 1] > x0[:, 1].max() - 0.02
    assert (robot.group[tip] == -1).all()  # a passive tip
    steps = int(0.25 / model.dt)
    shift = []
    for group in (0, 1):
        act = np.zeros((steps, model.num_groups))
        act[:, group] = robot.amplitude
        x = rollout(model, state, as_actuation(model, act)).x.numpy()
        assert np.isfinite(x).all()
        shift.append(float((x[tip, 0] - x0[tip, 0]).mean()))
    assert shift[0] < -0.03 and shift[1] > 0.03  # left chamber: tip left; right: right
    assert abs(shift[0] + shift[1]) < 0.1 * abs(shift[0])  # mirror images
