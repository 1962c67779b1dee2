"""Domain randomisation (issue 20, item 2): controllers optimised for the mean walk over scenes
drawn from the disturbance suite, the pushed open-loop gradient, the observer's disturbed
motion data (heldout-disturbed) and the CLI's flags.

The scenes are biped2d at a quarter of its resolution (spacing 1/64 m: 180 particles on a 32^2
grid), walks of three control intervals of 10 steps."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from softsense.cli import main
from softsense.control import (
    LatentController,
    TrainingScenes,
    closed_loop_rollout,
    open_loop_rollout,
    optimise_closed_loop,
    optimise_closed_loop_randomised,
    optimise_open_loop,
    optimise_open_loop_randomised,
    walk_and_gradient,
)
from softsense.control.open_loop import (
    BASIS,
    Task,
    actuation_from,
    loss_and_gradient,
    pushed_loss_and_gradient,
)
from softsense.control.randomised import open_loop_walk_and_gradient
from softsense.control.scenarios import SCENARIOS, Push, Realised, build, training_scenarios
from softsense.data import generate, open_dataset
from softsense.data.disturbed import restart_records, restart_scenario, scenario_names
from softsense.data.motion import PROFILES
from softsense.models import DeployedObserver
from softsense.robots.library import biped2d
from softsense.sim.adjoint import CheckpointedRollout

from .control_helpers import tiny_observer
from .store_helpers import assert_stores_identical

INTERVAL = 10
SENSORS = np.array([5, 60, 120, 170])  # of the small biped's 180 particles
SUITE = ["nominal", "push-back", "friction-0.2", "slope-up-5", "payload"]


def _robot():
    return biped2d(spacing=1 / 64)


def _seconds() -> float:
    return 30 * _robot().finalize(precision="float64")[0].dt  # 3 control intervals


def _scenes(names=SUITE, draws=None, seed=0) -> TrainingScenes:
    scenarios = [SCENARIOS[n] for n in names]
    return TrainingScenes(_robot(), scenarios, draws, seed, _seconds(), precision="float64")


def _observer(tau: int = len(SENSORS)) -> DeployedObserver:
    return tiny_observer(tau)


def _controller(groups: int = 4) -> LatentController:
    torch.manual_seed(1)
    return LatentController(8, groups).double()


def test_training_scenes_deal_every_scenario_per_iteration_from_a_seeded_stream():
    scenes = _scenes()
    first = scenes.draw()
    assert sorted(s.realised.name for s in first) == sorted(SUITE)  # K = n: each once
    again = _scenes()
    again.draw()
    assert again.history == scenes.history  # the same seed deals the same realisations
    other = _scenes(seed=1)
    other.draw()
    push = {s.realised.name: s.realised for s in first}["push-back"]
    pushed_other = next(r for r in other.history[0] if r.name == "push-back")
    assert pushed_other.push != push.push  # another seed, another push
    # K < n: the deck is dealt on, so over n iterations every scenario is drawn K times.
    dealt = _scenes(draws=2)
    names = [s.realised.name for _ in range(len(SUITE)) for s in dealt.draw()]
    assert {n: names.count(n) for n in SUITE} == dict.fromkeys(SUITE, 2)
    # Pushes change no model: scenes of one configuration share it; a payload adds particles.
    byname = {s.realised.name: s for s in first}
    later = next(s for s in scenes.draw() if s.realised.name == "push-back")
    assert later.model is byname["push-back"].model and later.disturbance != push
    assert byname["payload"].model.num_particles > _robot().num_particles
    assert byname["payload"].particles == _robot().num_particles
    assert byname["friction-0.2"].model.friction == 0.2
    with pytest.raises(ValueError, match="train draws must be >= 1"):
        _scenes(draws=0)


def test_the_mean_walk_and_its_gradient_are_the_means_of_separate_walks():
    """The objective of an iteration over K scenes is the mean of the K distances, its gradient
    the mean of the K gradients, each from its own scene (checked against plain rollouts)."""
    scenes, obs, ctrl = _scenes().draw(), _observer(), _controller(8)
    both = walk_and_gradient(ctrl, scenes, obs, SENSORS, INTERVAL, hold="line")
    distances, grads = [], []
    for sc in scenes:
        ctrl.zero_grad()
        x, _, _ = closed_loop_rollout(
            sc.model, sc.state, obs, ctrl, SENSORS, sc.steps, INTERVAL, hold="line",
            disturbance=sc.disturbance,
        )  # fmt: skip
        mass = torch.from_numpy(sc.model.mass.numpy())[: sc.particles]
        x0 = torch.from_numpy(sc.state.x.numpy())[: sc.particles, 0]
        walked = (mass * (x[: sc.particles, 0] - x0)).sum() / mass.sum()
        (-walked).backward()
        distances.append(float(walked.detach()))
        grads.append(torch.cat([p.grad.flatten() for p in ctrl.parameters()]).numpy())
    assert len(set(np.round(distances, 9))) == len(scenes)  # every scene walks differently
    np.testing.assert_allclose(both.per_scene, distances, rtol=1e-10, atol=1e-14)
    assert both.distance == pytest.approx(np.mean(distances), rel=1e-10)
    np.testing.assert_allclose(both.grad, np.mean(grads, axis=0), rtol=1e-8, atol=1e-14)
    assert not np.allclose(both.grad, grads[0], rtol=1e-3)  # not just the first scene's


def test_the_open_loop_mean_is_the_mean_of_the_evaluations_walks():
    """The sinusoids' objective: per scene the distance of the evaluation's own rollout
    (`open_loop_rollout`, the push at the same step), its gradient the mean of the scenes'
    (`loss_and_gradient` where there is no push)."""
    robot = _robot()
    scenes = _scenes(seed=3).draw()
    push = next(sc.disturbance for sc in scenes if sc.disturbance is not None)
    assert push.step % INTERVAL != 0  # so the interval's rounding shows
    w = np.random.default_rng(0).normal(0, 0.5, (robot.num_groups, BASIS + 1))

    def rolls(sc):
        return CheckpointedRollout(sc.model), CheckpointedRollout(sc.model)

    mean, grad, per_scene = open_loop_walk_and_gradient(robot, w, scenes, INTERVAL, rolls)
    grads = []
    for sc, walked in zip(scenes, per_scene):
        act, _ = actuation_from(w, sc.steps, sc.model.dt, robot.frequency)
        with torch.no_grad():
            x = open_loop_rollout(sc.model, sc.state, act, INTERVAL, sc.disturbance)
        mass = sc.model.mass.numpy()[: sc.particles]
        x0 = sc.state.x.numpy()[: sc.particles, 0]
        expected = float(mass @ (x.numpy()[: sc.particles, 0] - x0) / mass.sum())
        assert walked == pytest.approx(expected, abs=1e-9)
        task = Task(robot, sc.model, sc.state, None, particles=sc.particles)
        push = sc.disturbance
        at = None if push is None else (INTERVAL * push.push_interval(INTERVAL), push.dv)
        if at is None:
            loss, g, _ = loss_and_gradient(
                CheckpointedRollout(sc.model), sc.state, task, w, sc.steps, robot.frequency,
                [sc.steps],
            )  # fmt: skip
            assert -(loss + sc.x0) == walked
        else:
            _, g, _ = pushed_loss_and_gradient(
                rolls(sc), sc.state, task, w, sc.steps, robot.frequency, [sc.steps], at
            )
        grads.append(g)
    assert mean == pytest.approx(np.mean(per_scene), rel=1e-12)
    np.testing.assert_allclose(grad, np.mean(grads, axis=0), rtol=1e-12, atol=1e-15)


def test_a_pushed_rollouts_gradient_matches_finite_differences():
    """The open-loop gradient through a push (the rollout split at the push step) against
    central differences (float64); the states before the push are the unpushed ones."""
    robot = _robot()
    realised = Realised("push", 0, push=Push(0.0, (-0.4, 0.2, 0.0)), seconds=1.0)
    model, state, _, _ = build(robot, realised, precision="float64")
    task = Task(robot, model, state, None, objective="raise", particles=robot.num_particles)
    rng = np.random.default_rng(3)
    w = rng.normal(0, 0.5, (robot.num_groups, BASIS + 1))
    direction = rng.normal(size=w.shape)
    direction /= np.linalg.norm(direction)
    steps, at, dv = 40, 17, (-0.4, 0.2)
    rolls = (CheckpointedRollout(model), CheckpointedRollout(model))

    def run(weights, push=(at, dv)):
        return pushed_loss_and_gradient(
            rolls, state, task, weights, steps, robot.frequency, [10, at, 30, steps], push
        )

    loss, grad, frames = run(w)
    plain = loss_and_gradient(
        CheckpointedRollout(model), state, task, w, steps, robot.frequency, [10, at, 30, steps]
    )
    assert np.array_equal(frames[0].x.numpy(), plain[2][0].x.numpy())  # before the push
    np.testing.assert_allclose(frames[1].v.numpy() - plain[2][1].v.numpy(), [dv] * 180, atol=1e-12)
    assert loss != plain[0]
    none = run(w, None)  # no push: loss_and_gradient's numbers
    assert none[0] == plain[0] and np.array_equal(none[1], plain[1])
    eps = 1e-5
    up, down = run(w + eps * direction)[0], run(w - eps * direction)[0]
    fd = (up - down) / (2 * eps)
    assert abs(fd) > 1e-9
    assert np.sum(grad * direction) == pytest.approx(fd, rel=1e-4)
    # The gradient does go through the push: without carrying the adjoint across it, the
    # first part's share is lost and the directional derivative is wrong.
    assert abs(np.sum(plain[1] * direction) - fd) > 1e-3 * abs(fd)


def test_one_nominal_draw_is_the_undisturbed_optimisation_bit_for_bit():
    robot = _robot()
    model, state = robot.finalize(precision="float64")
    obs = _observer()
    steps = round(_seconds() / model.dt)
    plain = optimise_closed_loop(
        model, state, obs, SENSORS, steps, INTERVAL, iterations=3, lr=0.05, seed=2, hold="line"
    )
    nominal = optimise_closed_loop_randomised(
        _scenes(["nominal"], draws=1), obs, SENSORS, INTERVAL, iterations=3, lr=0.05, seed=2,
        hold="line",
    )  # fmt: skip
    assert nominal.distance == plain.distance
    for a, b in zip(nominal.controller.parameters(), plain.controller.parameters()):
        assert torch.equal(a, b)
    assert np.array_equal(nominal.actuation, plain.actuation)
    assert np.array_equal(nominal.latents, plain.latents)
    assert [d["name"] for it in nominal.draws for d in it] == ["nominal"] * 3
    open_plain = optimise_open_loop(robot, model, state, steps, iterations=3, seed=4)
    open_nominal = optimise_open_loop_randomised(
        robot, _scenes(["nominal"], draws=1), INTERVAL, iterations=3, seed=4
    )
    assert open_nominal.distance == open_plain.distance
    assert np.array_equal(open_nominal.weights, open_plain.weights)
    assert np.array_equal(open_nominal.actuation, open_plain.actuation)
    # The comparison is not vacuous: a disturbed draw optimises something else.
    pushed = optimise_open_loop_randomised(
        robot, _scenes(["push-back"], draws=1), INTERVAL, iterations=3, seed=4
    )
    assert pushed.distance != open_plain.distance


def test_training_scenarios_leave_out_the_long_walk_and_check_names():
    assert [s.name for s in training_scenarios("all", 2)] == [
        n for n in SCENARIOS if n not in ("long-2s", "push-lateral")
    ]
    assert "push-lateral" in [s.name for s in training_scenarios("all", 3)]
    with pytest.raises(ValueError, match="'long-2s' only changes the horizon"):
        training_scenarios("nominal,long-2s", 2)
    with pytest.raises(ValueError, match="needs a 3D robot"):
        training_scenarios("push-lateral", 2)


# --- the observer's data: heldout-disturbed -------------------------------------------------

#: heldout-disturbed at smoke size: 11 restarts reach every 2D training scenario once.
TINY = replace(
    PROFILES["heldout-disturbed"], name="tiny-disturbed", restarts=11, iterations=2,
    duration_s=0.02, frames=4, candidates=32,
)  # fmt: skip


@pytest.fixture(scope="module")
def disturbed_store(tmp_path_factory):
    path = tmp_path_factory.mktemp("disturbed") / "store"
    generate("motion", str(path), profile=TINY, robot=_robot(), workers=1, progress=False)
    return path


def test_the_disturbed_store_walks_each_restart_in_one_recorded_scenario(disturbed_store):
    store = open_dataset(disturbed_store)
    robot = _robot()
    names = scenario_names(robot)
    assert store.meta["scenarios"] == names
    assert names == [s.name for s in training_scenarios("all", 2)]  # nominal first
    restart, scenario = store.load("restart"), store.load("scenario")
    records = store.meta["restart_scenarios"]
    assert records == json.loads(json.dumps(restart_records(robot, TINY.duration_s, 0, 11)))
    for r in range(TINY.restarts):
        index, realised = restart_scenario(robot, TINY.duration_s, 0, r)
        assert set(scenario[restart == r]) == {index}  # one scenario for all its rollouts
        assert records[r]["name"] == names[index] == realised.name
        assert realised.seconds == TINY.duration_s
    # The mix: every third restart nominal, the others cycle through the 7 disturbed ones.
    assert [names[i] for i in scenario[::2]] == [
        "nominal", "push-back", "push-forward", "nominal", "friction-0.2", "friction-1.0",
        "nominal", "slope-up-5", "slope-down-5", "nominal", "payload",
    ]  # fmt: skip
    pushes = [r["push"] for r in records if r["push"] is not None]
    assert len(pushes) == 2 and all(0.3 <= p["time_s"] / 0.02 <= 0.7 for p in pushes)
    # Seeded by (base seed, restart): another base seed realises other pushes, same mix.
    other = restart_records(robot, TINY.duration_s, 1, 11)
    assert [r["name"] for r in other] == [r["name"] for r in records]
    assert [r["push"] for r in other if r["push"]] != pushes
    assert store.settings["profile"]["disturbed"] is True


def test_nominal_restarts_are_the_undisturbed_profiles_restarts(disturbed_store, tmp_path):
    """A nominal restart of heldout-disturbed is restart r of heldout, item for item."""
    plain = replace(TINY, name="tiny-vary", restarts=4, disturbed=False)
    generate("motion", str(tmp_path / "v"), profile=plain, robot=_robot(), workers=1,
             progress=False)  # fmt: skip
    a, b = open_dataset(disturbed_store), open_dataset(tmp_path / "v")
    assert "scenario" not in b.fields and "scenarios" not in b.meta
    for r in (0, 3):
        ia, ib = (np.flatnonzero(s.load("restart") == r) for s in (a, b))
        for name in b.fields:
            assert a.load(name)[ia].tobytes() == b.load(name)[ib].tobytes(), (r, name)
    # ... and a disturbed restart is not (friction 0.2 at restart 4 of the objective cycle).
    disturbed = np.flatnonzero(a.load("restart") == 1)
    nominal_like = np.flatnonzero(b.load("restart") == 1)
    assert not np.array_equal(a.load("com")[disturbed], b.load("com")[nominal_like])


def test_the_payload_restart_stores_the_robots_particles_only(disturbed_store):
    """The payload's particles are simulated, not stored: the centre of mass, the targets and
    the loss are the robot's own (recomputed from the stored controller)."""
    store = open_dataset(disturbed_store)
    robot = _robot()
    P = robot.num_particles
    item = int(np.flatnonzero(store.load("restart") == 10)[0])
    assert store.meta["scenarios"][store.load("scenario")[item]] == "payload"
    _, realised = restart_scenario(robot, TINY.duration_s, 0, 10)
    model, state, _, _ = build(robot, realised)
    assert model.num_particles > P
    steps = int(round(store.load("time")[item, -1] / model.dt))
    act, _ = actuation_from(
        store.load("weights")[item], steps, model.dt, store.load("frequency_hz")[item]
    )
    roll = CheckpointedRollout(model)
    from softsense.sim import as_actuation

    x = roll.forward(state, as_actuation(model, act), observe=[steps])[steps].x.numpy()
    mass = model.mass.numpy().astype(np.float64)
    body = mass[:P] @ x[:P] / mass[:P].sum()
    everything = mass @ x / mass.sum()
    com = store.load("com")[item, -1]
    np.testing.assert_allclose(com, body, atol=1e-6)
    assert abs(everything[1] - com[1]) > 5e-3  # the block on the back lifts the joint centre
    cand = np.asarray(store.meta["candidates"])
    assert cand.max() < P and store.load("target_x").shape[2] == len(cand)
    np.testing.assert_allclose(store.load("target_x")[item, -1], x[cand], atol=1e-6)
    objective = store.meta["objectives"][store.load("objective")[item]]
    assert objective == "raise"  # restart 10 of 4 objectives: -(the robot's height)
    assert store.load("loss")[item] == pytest.approx(-body[1], abs=1e-6)


def test_a_split_by_restart_keeps_a_restarts_disturbed_walks_together(disturbed_store):
    from softsense.data.torch_datasets import split_store

    store = open_dataset(disturbed_store)
    restart, scenario = store.load("restart"), store.load("scenario")
    split = split_store(str(disturbed_store), seed=3, unit="restart")
    seen = {}
    for name, items in split.items.items():
        for r in np.unique(restart[items]):
            assert set(np.flatnonzero(restart == r)) <= set(items)  # all of it, here
            seen[int(r)] = name
    assert sorted(seen) == list(range(TINY.restarts))
    assert sum(len(v) for v in split.items.values()) == store.items
    for r in seen:
        assert len(set(scenario[restart == r])) == 1


def test_the_disturbed_store_is_deterministic(disturbed_store, tmp_path):
    path = tmp_path / "again"
    generate("motion", str(path), profile=TINY, robot=_robot(), workers=2, progress=False)
    assert_stores_identical(disturbed_store, path)
    assert open_dataset(path).meta == open_dataset(disturbed_store).meta


def test_a_clamped_robot_is_refused_by_the_disturbed_profile(tmp_path, capsys):
    with pytest.raises(ValueError, match="arm2d is clamped"):
        generate("motion", str(tmp_path / "a"), profile="heldout-disturbed", robot="arm2d")
    assert not (tmp_path / "a").exists()
    args = ["data", "generate", "motion", "--robot", "arm2d", "--profile", "heldout-disturbed"]
    assert main([*args, "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "walks a robot through the disturbance suite" in err


# --- softsense control's flags ----------------------------------------------------------------


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--train-scenarios", "nominal,bogus"], "unknown scenario 'bogus'"),
        (["--train-scenarios", "long-2s"], "'long-2s' only changes the horizon"),
        (["--train-scenarios", "push-lateral"], "needs a 3D robot"),
        (["--train-draws", "0", "--train-scenarios", "all"], "--train-draws"),
        (["--train-draws", "3"], "--train-draws needs --train-scenarios"),
    ],
)
def test_control_training_flags_refuse_bad_values_in_one_line(tmp_path, capsys, extra, message):
    out = tmp_path / "ctl"
    assert main(["control", "biped2d", "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and message in err
    assert not out.exists()  # refused before any work


def test_control_flags_reach_the_experiment(tmp_path, monkeypatch):
    from softsense.experiments import control_run

    seen = {}

    def fake_run_control(robot, budget, out, **kwargs):
        seen.update(kwargs)
        return {"controllers": {}}

    monkeypatch.setattr(control_run, "run_control", fake_run_control)
    args = ["control", "biped2d", "--out", str(tmp_path / "c"), "--profile", "heldout-disturbed"]
    assert main([*args, "--train-scenarios", "all", "--train-draws", "4", "--seed", "2"]) == 0
    assert seen["train_scenarios"] == ["all"] and seen["train_draws"] == 4
    assert seen["profile"] == "heldout-disturbed" and seen["seed"] == 2
    assert main(args) == 0
    assert seen["train_scenarios"] is None and seen["train_draws"] is None
    assert seen["seed"] == 0


def test_all_three_controllers_train_on_the_same_draws(tmp_path, monkeypatch):
    """run_control hands each optimiser a fresh deck of the run's seed (a stand-in run: the
    data, the observer and the optimisers are replaced; the decks are dealt as they would
    be)."""
    from softsense.experiments import control_run

    dealt = {}

    def fake_open(robot, scenes, interval, iterations, seed=0, progress=None):
        for _ in range(iterations):
            scenes.draw()
        dealt["open_loop"] = scenes.history
        res = optimise_open_loop(robot, *robot.finalize(), 10, iterations=1)
        return res

    def fake_closed(scenes, observer, sensors, interval, iterations, lr, blind, seed, **kw):
        for _ in range(iterations):
            scenes.draw()
        dealt["blind" if blind else "closed_loop"] = scenes.history
        res = optimise_closed_loop(*robot_scene, observer, sensors, 10, 10, iterations=1)
        return res

    robot_scene = biped2d().finalize()

    class FakeRun:
        placement = type("P", (), {"indices": np.arange(4)})()

        def observer(self, outputs):
            return _observer()

    monkeypatch.setattr(control_run, "generate", lambda *a, **k: None)
    monkeypatch.setattr(control_run, "is_done", lambda folder: True)
    monkeypatch.setattr(control_run, "load_run_model", lambda folder: FakeRun())
    monkeypatch.setattr(
        control_run, "open_dataset", lambda path: type("S", (), {"meta": {"candidates": SENSORS}})
    )
    monkeypatch.setattr(control_run, "optimise_open_loop_randomised", fake_open)
    monkeypatch.setattr(control_run, "optimise_closed_loop_randomised", fake_closed)
    monkeypatch.setattr(control_run, "imitate", lambda *a, **k: (_controller(8).float(), 0.0))
    monkeypatch.setattr(control_run, "_pictures", lambda *a, **k: None)
    summary = control_run.run_control(
        "biped2d", 4, tmp_path / "ctl", seconds=0.01, iterations=2, progress=False,
        train_scenarios="nominal,push-back,payload", train_draws=2,
    )  # fmt: skip
    assert dealt["open_loop"] == dealt["closed_loop"] == dealt["blind"]
    assert len(dealt["blind"]) == 2 and all(len(it) == 2 for it in dealt["blind"])
    assert summary["train_scenarios"] == ["nominal", "push-back", "payload"]
    assert summary["train_draws"] == 2
    _, settings = control_run.Controllers.load(tmp_path / "ctl" / "controllers.pt")
    assert settings["train_scenarios"] == summary["train_scenarios"]
