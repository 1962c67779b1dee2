"""The disturbance suite (issue 20, item 1): what each scenario changes in the built scene, the
push in the rollouts, seeded realisations, the evaluation's outputs and the CLI's errors.

The scenes are biped2d at a quarter of its resolution (spacing 1/64 m: 180 particles on a 32^2
grid), float64, walks of a few control intervals."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from softsense.cli import main
from softsense.control import LatentController, closed_loop_rollout, open_loop_rollout
from softsense.control.scenarios import (
    GRAVITY,
    SCENARIOS,
    TRAINING_FRICTION,
    Payload,
    Push,
    Realised,
    Scenario,
    build,
    scenario_names,
    select,
)
from softsense.robots.library import biped2d

from .control_helpers import tiny_observer

INTERVAL = 10  # control interval (steps) of the small scenes


def _robot():
    return biped2d(spacing=1 / 64)


def _scene(realised: Realised):
    return build(_robot(), realised, precision="float64")


SENSORS = np.array([5, 60, 120, 170])  # of the small biped's 180 particles


def _controller(groups: int, blind: bool = False) -> LatentController:
    torch.manual_seed(1)
    return LatentController(8, groups, blind=blind).double()


def _recorded(model, state, steps, disturbance, kind="closed"):
    """The (step, x, v) of every interval start and the end, of a closed or open loop."""
    trace = []

    def record(step, x, v):
        trace.append((step, x.detach().clone(), v.detach().clone()))

    if kind == "closed":
        ctrl = _controller(model.num_groups)
        obs = tiny_observer(len(SENSORS))
        closed_loop_rollout(
            model, state, obs, ctrl, SENSORS, steps, INTERVAL, disturbance=disturbance,
            on_interval=record,
        )  # fmt: skip
    else:
        t = np.arange(steps)[:, None] * model.dt
        act = 0.5 * np.sin(2 * np.pi * 4.0 * t + np.arange(model.num_groups)[None, :])
        open_loop_rollout(model, state, act, INTERVAL, disturbance, record)
    return trace


def test_nominal_is_the_training_scene_and_friction_changes_the_ground():
    robot = _robot()
    model0, state0 = robot.finalize(precision="float64")
    model, state, steps, disturbance = _scene(SCENARIOS["nominal"].realise(0))
    assert disturbance is None and steps == round(0.5 / model0.dt)
    assert (model.friction, model.gravity, model.dt) == (model0.friction, model0.gravity, model0.dt)
    assert model.friction == TRAINING_FRICTION
    for a, b in zip(state.arrays(), state0.arrays()):
        assert np.array_equal(a.numpy(), b.numpy())
    assert np.array_equal(model.mass.numpy(), model0.mass.numpy())
    for name, mu in (("friction-0.2", 0.2), ("friction-1.0", 1.0)):
        model, state, _, _ = _scene(SCENARIOS[name].realise(0))
        assert model.friction == mu and model.gravity == model0.gravity
        assert np.array_equal(state.x.numpy(), state0.x.numpy())


@pytest.mark.parametrize("name, sign", [("slope-up-5", -1.0), ("slope-down-5", 1.0)])
def test_slope_rotates_gravity_by_the_angle_with_its_size_kept(name, sign):
    model, *_ = _scene(SCENARIOS[name].realise(0))
    g = np.asarray(model.gravity)
    assert np.linalg.norm(g) == pytest.approx(GRAVITY, rel=1e-12)
    angle = math.degrees(math.acos(-g[1] / np.linalg.norm(g)))
    assert angle == pytest.approx(5.0, rel=1e-9)
    assert np.sign(g[0]) == sign  # uphill towards +x: gravity pulls back along the ground


def test_a_passive_body_on_a_frictionless_slope_slides_downhill_at_g_sin_a():
    """Conservation law: with friction 0 the ground pushes only along its normal (y), so the
    body's x momentum grows by exactly M g_x t -- towards -x on the way uphill."""
    realised = Realised("slide", None, friction=0.0, slope_deg=5.0, seconds=0.06)
    model, state, steps, _ = _scene(realised)
    mass = model.mass.numpy()
    trace = []
    open_loop_rollout(
        model, state, np.zeros((steps, model.num_groups)), INTERVAL, None,
        lambda s, x, v: trace.append((s, v)),
    )  # fmt: skip
    expected = -GRAVITY * math.sin(math.radians(5.0))
    for step, v in trace[1:]:
        vx = float((mass * v[:, 0].numpy()).sum() / mass.sum())
        assert vx == pytest.approx(expected * step * model.dt, rel=1e-6)


def test_a_push_adds_its_velocity_change_at_the_start_of_its_interval_and_nothing_else():
    push_step = 25  # in interval 2, which starts at step 20
    dt = _robot().finalize(precision="float64")[0].dt
    push = Push((push_step + 0.5) * dt, (-0.4, 0.1, 0.0))
    model, state, steps, disturbance = _scene(Realised("push", 0, push=push, seconds=40 * dt))
    assert steps == 40
    assert disturbance.step == push_step and disturbance.push_interval(INTERVAL) == 2
    mass = torch.from_numpy(model.mass.numpy())
    dv = torch.tensor([-0.4, 0.1], dtype=torch.float64)
    for kind in ("closed", "open"):
        quiet = _recorded(model, state, steps, None, kind)
        pushed = _recorded(model, state, steps, disturbance, kind)
        assert [s for s, _, _ in pushed] == [0, 10, 20, 30, 40]
        for (_, xq, vq), (_, xp, vp) in zip(quiet[:2], pushed[:2]):  # before the push
            assert torch.equal(xq, xp) and torch.equal(vq, vp)
        _, xq, vq = quiet[2]
        _, xp, vp = pushed[2]
        assert torch.equal(xq, xp)  # positions untouched
        torch.testing.assert_close(vp - vq, dv.expand_as(vp), rtol=0, atol=1e-12)
        momentum = (mass[:, None] * (vp - vq)).sum(0)
        torch.testing.assert_close(momentum, mass.sum() * dv, rtol=1e-12, atol=0)
        assert not torch.allclose(quiet[-1][1], pushed[-1][1])  # and the walk goes on pushed


def test_a_push_after_the_horizon_and_no_disturbance_leave_the_rollout_unchanged():
    """disturbance=None (the default) and a push that never comes give the rollout of the code
    before the suite: the same numbers, bit for bit, as the SensorReader loop written out."""
    from softsense.control.closed_loop import SensorReader, _state_tensors

    model, state, _, _ = _scene(Realised("quiet", None))
    late = build(_robot(), Realised("late", 0, push=Push(1.0, (1.0, 0, 0))), "float64")[3]
    assert late.push_interval(INTERVAL) > 3  # after the 3 intervals walked
    obs, ctrl = tiny_observer(len(SENSORS)), _controller(model.num_groups)
    plain = closed_loop_rollout(model, state, obs, ctrl, SENSORS, 30, INTERVAL)
    given = closed_loop_rollout(model, state, obs, ctrl, SENSORS, 30, INTERVAL, disturbance=None)
    never = closed_loop_rollout(
        model,
        state,
        obs,
        ctrl,
        SENSORS,
        30,
        INTERVAL,
        disturbance=late,
        on_interval=lambda *_: None,
    )
    x, v, C, F = _state_tensors(state)
    reader = SensorReader(SENSORS, torch.float64, average=False)
    readings, acts = reader.instant(F, C), []
    for _ in range(3):
        a = ctrl(obs(readings))[0].expand(INTERVAL, -1)
        acts.append(a)
        x, v, C, F, readings = reader.advance(model, x, v, C, F, a)
    for out in (given, never):
        for a, b in zip(plain, out):
            assert torch.equal(a, b)
    assert torch.equal(plain[0], x) and torch.equal(plain[2], torch.cat(acts))


def test_the_payload_rests_on_the_back_after_the_robots_particles_and_is_passive():
    robot = _robot()
    P = robot.num_particles
    model0, state0 = robot.finalize(precision="float64")
    model, state, steps, _ = _scene(SCENARIOS["payload"].realise(0))
    n = model.num_particles - P
    x, x0 = state.x.numpy(), state0.x.numpy()
    assert n > 0 and np.array_equal(x[:P], x0)  # indices 0..P-1 are the robot's, unmoved
    assert model.dt == model0.dt and steps == round(0.5 / model0.dt)
    for field in ("mass", "E", "group", "fixed", "fiber"):
        assert np.array_equal(getattr(model, field).numpy()[:P], getattr(model0, field).numpy())
    mass = model.mass.numpy()
    payload = Payload()
    assert mass[P:].sum() > 0.2 * mass[:P].sum()  # a real load: biped2d's is 27 %
    assert np.allclose(mass[P:] / model.vol.numpy()[P:], payload.density)
    assert np.all(model.group.numpy()[P:] == -1) and np.all(model.fixed.numpy()[P:] == 0)
    assert np.all(model.E.numpy()[P:] == payload.E)
    # Above the body, touching it (one lattice spacing above its top row), over its middle.
    assert x[P:, 1].min() == pytest.approx(x0[:, 1].max() + robot.spacing)
    assert x0[:, 0].min() < x[P:, 0].min() and x[P:, 0].max() < x0[:, 0].max()
    assert abs(x[P:, 0].mean() - x0[:, 0].mean()) <= robot.spacing


def test_realise_is_seeded_and_only_the_push_is_random():
    push = SCENARIOS["push-back"]
    a, b, c = push.realise(0), push.realise(0), push.realise(1)
    assert a == b and a != c and a.seed == 0
    for r in (a, c, push.realise(7, seconds=2.0)):
        lo, hi = (f * r.seconds for f in push.push_window)
        assert lo <= r.push.time_s <= hi
        assert 0.4 <= -r.push.dv[0] <= 0.6 and r.push.dv[1:] == (0.0, 0.0)
    for name in ("nominal", "friction-0.2", "slope-up-5", "payload", "long-2s"):
        assert SCENARIOS[name].realise(0) == SCENARIOS[name].realise(5)
        assert SCENARIOS[name].realise(3).seed is None
    assert SCENARIOS["long-2s"].realise(0, seconds=0.5).seconds == 2.0
    assert SCENARIOS["nominal"].realise(0, seconds=0.7).seconds == 0.7


def test_the_suite_names_and_their_checks():
    required = {"nominal", "push-back", "push-forward", "friction-0.2", "friction-1.0"}
    assert required | {"slope-up-5", "slope-down-5", "payload", "long-2s"} <= set(SCENARIOS)
    assert "push-lateral" not in scenario_names(2) and "push-lateral" in scenario_names(3)
    assert [s.name for s in select("all", 2)] == scenario_names(2)
    assert [s.name for s in select("payload, nominal,payload", 2)] == ["payload", "nominal"]
    with pytest.raises(ValueError, match="unknown scenario 'slope'"):
        select("nominal,slope", 2)
    with pytest.raises(ValueError, match="needs a 3D robot"):
        select(["push-lateral"], 2)
    with pytest.raises(ValueError, match="pushes along z"):
        build(_robot(), SCENARIOS["push-lateral"].realise(0))


def test_evaluate_scenarios_writes_the_table_json_and_gifs_and_reports_a_blow_up(tmp_path):
    """Every controller walks in every scenario; a walk the simulator stops (a push far too
    strong: the body leaves the domain) is reported as such and the rest goes on."""
    from softsense.control import BASIS
    from softsense.experiments.control_scenarios import Controllers, evaluate_scenarios

    robot = _robot()
    G = robot.num_groups
    rng = np.random.default_rng(0)
    ctrls = Controllers(
        rng.normal(0, 0.5, (G, BASIS + 1)), robot.frequency, _controller(2 * G),
        _controller(2 * G, blind=True), INTERVAL, "line",
    )  # fmt: skip
    ctrls.save(tmp_path / "controllers.pt", {"a": 1})
    loaded, settings = Controllers.load(tmp_path / "controllers.pt")
    assert settings == {"a": 1} and np.array_equal(loaded.open_loop, ctrls.open_loop)
    assert loaded.blind.blind and not loaded.closed_loop.blind
    blast = Scenario("blast", "a push no body survives", push_dv=(300.0, 0.0, 0.0))
    suite = [SCENARIOS["nominal"], SCENARIOS["push-back"], blast]
    result = evaluate_scenarios(
        robot, tiny_observer(len(SENSORS)), SENSORS, loaded, suite, tmp_path, seeds=(0, 1),
        seconds=0.04, precision="float64", progress=False,
    )  # fmt: skip
    rows = {r["name"]: r for r in result["scenarios"]}
    assert list(rows) == ["nominal", "push-back", "blast"]
    assert len(rows["nominal"]["configurations"]) == 1  # nothing random: one configuration
    assert len(rows["push-back"]["configurations"]) == 2
    for name in ("nominal", "push-back"):
        for walks in rows[name]["walks"].values():
            for w in walks:
                assert w["status"] == "ok" and np.isfinite(w["distance_m"])
                assert w["fell"] in (True, False)
    pushed, quiet = rows["push-back"]["walks"]["blind"][0], rows["nominal"]["walks"]["blind"][0]
    assert pushed["distance_m"] < quiet["distance_m"] - 0.002  # pushed back by ~0.5 m/s
    for w in rows["blast"]["walks"]["open_loop"]:
        assert w["status"].startswith(("left the domain", "non-finite")) and w["distance_m"] is None
    on_disk = json.loads((tmp_path / "scenarios.json").read_text())
    assert on_disk == json.loads(json.dumps(result))
    table = (tmp_path / "scenarios.md").read_text()
    for name in ("| nominal |", "| push-back |", "| blast |", "stopped", "mean over the suite"):
        assert name in table
    for name in ("nominal", "push-back"):
        assert (tmp_path / "scenarios" / f"{name}.gif").stat().st_size > 0


def test_finished_controllers_are_reused_only_for_the_same_settings(tmp_path):
    from softsense.experiments.control_run import finished_controllers
    from softsense.experiments.control_scenarios import Controllers

    key = {"robot": "biped2d", "seconds": 0.5}
    assert finished_controllers(tmp_path, key) is None
    c = _controller(4)
    Controllers(np.zeros((4, 5)), 4.0, c, c, 10, "line").save(tmp_path / "controllers.pt", key)
    (tmp_path / "control.json").write_text(json.dumps({"robot": "biped2d"}))
    assert finished_controllers(tmp_path, key) == {"robot": "biped2d"}
    assert finished_controllers(tmp_path, {**key, "seconds": 1.0}) is None


def test_control_scenarios_cli_errors_and_help(tmp_path, capsys):
    out = tmp_path / "ctl"
    assert main(["control", "biped2d", "--scenarios", "nominal,bogus", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "unknown scenario 'bogus'" in err and "push-back" in err
    assert main(["control", "biped2d", "--scenarios", "push-lateral", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "needs a 3D robot" in err
    assert not out.exists()  # refused before any work
    assert main(["control", "--help"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for name, scenario in SCENARIOS.items():
        assert any(line.split() and line.split()[0] == name for line in lines), name
        assert any(scenario.description in line for line in lines)


def test_control_cli_runs_the_experiment_with_reuse_then_the_suite(tmp_path, capsys, monkeypatch):
    """``softsense control ROBOT --scenarios ...``: the experiment is asked to reuse finished
    controllers, then the suite walks them (here a stand-in run: tiny controllers, a random
    observer, 0.02 s) and the table is printed and written."""
    from softsense.control import BASIS
    from softsense.experiments import control_run, run_model
    from softsense.experiments.control_scenarios import Controllers

    calls = []

    def fake_run_control(robot, budget, out, **kwargs):
        calls.append(kwargs["reuse_controllers"])
        out = tmp_path / "ctl"
        out.mkdir(exist_ok=True)
        summary = {
            "robot": robot, "sensor_particles": SENSORS.tolist(), "simulated_s": 0.02,
            "controllers": {"open_loop": {"final_distance_m": 0.0}},
        }  # fmt: skip
        (out / "control.json").write_text(json.dumps(summary))
        G = 4
        Controllers(
            np.zeros((G, BASIS + 1)), 4.0, _controller(2 * G), _controller(2 * G, True), 10,
            "line",
        ).save(out / "controllers.pt", {})  # fmt: skip
        return summary

    class FakeRun:
        def observer(self, outputs):
            assert outputs == ("latent",)
            return tiny_observer(len(SENSORS))

    monkeypatch.setattr(control_run, "run_control", fake_run_control)
    monkeypatch.setattr(run_model, "load_run_model", lambda folder: FakeRun())
    out = tmp_path / "ctl"
    args = ["control", "biped2d", "--out", str(out), "--scenarios", "nominal,push-back"]
    assert main([*args, "--scenario-seeds", "2"]) == 0
    assert calls == [True]
    printed = capsys.readouterr().out
    assert "| nominal |" in printed and "| push-back |" in printed
    result = json.loads((out / "scenarios.json").read_text())
    assert result["seeds"] == [0, 1] and [r["name"] for r in result["scenarios"]] == [
        "nominal",
        "push-back",
    ]
    assert (out / "scenarios" / "push-back.gif").is_file()


def test_one_fall_rule_the_tilt_of_a_rotated_body_batched_or_not():
    """softsense.control.falls is the one fall rule: the suite's tilt and verdict are its, a
    rigidly rotated body tilts by the rotation's angle, and a stack of S bodies gives each
    body's tilt."""
    from softsense.control import falls
    from softsense.experiments import control_scenarios

    assert control_scenarios.tilt_degrees is falls.tilt_degrees
    assert control_scenarios.fell is falls.fell and control_scenarios.FALL_TILT_DEG == 80
    robot = _robot()
    rest = robot.x.astype(np.float64)
    mass = np.linspace(1.0, 2.0, len(rest))  # uneven: the weighting is by mass
    bodies = []
    for deg in (0.0, 30.0, 79.0, 81.0, 135.0):
        a = math.radians(deg)
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        bodies.append((rest - rest.mean(0)) @ rot.T + np.array([0.3, 0.1]))
        tilt = falls.tilt_degrees(rest, bodies[-1], mass)
        assert isinstance(tilt, float) and tilt == pytest.approx(deg, abs=1e-9)
        assert falls.fell(tilt) == (deg > 80)
    stacked = falls.tilt_degrees(rest, np.stack(bodies), mass)
    assert stacked.shape == (5,)
    np.testing.assert_allclose(stacked, [0, 30, 79, 81, 135], atol=1e-9)
