"""Closed-loop control: gradients through simulator, sensors and frozen encoder; only the
placed sensors reach the controller; the end-to-end command."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from softsense.cli import main
from softsense.control import LatentController, closed_loop_rollout
from softsense.models import DeployedObserver, ProprioceptionVAE
from softsense.robots import crawler2d


def _scene():
    model, state = crawler2d(res=32).finalize(precision="float64")
    return model, state


def _observer(tau: int, dim: int = 2, reading_std: float = 0.01) -> DeployedObserver:
    torch.manual_seed(0)
    vae = ProprioceptionVAE(num_candidates=tau, num_targets=5, dim=dim)
    vae.select.fix(torch.ones(tau))
    one = np.ones(2 * dim)
    obs = DeployedObserver(
        vae, list(range(tau)), 0 * one, reading_std * one, 0 * one, one,
        np.linspace(-1, 1, tau * dim).reshape(tau, dim), outputs=("latent",),
    ).double()  # fmt: skip
    for p in obs.parameters():
        p.requires_grad_(False)
    return obs


def _gait_scene():
    """The crawler, 4 sensors, a random observer and a 200-step sinusoid gait (amplitude 0.6)."""
    model, state = _scene()
    sensors = np.array([3, 40, 90, 150])
    t = np.arange(200)[:, None] * model.dt
    gait = 0.6 * np.sin(2 * np.pi * 4.0 * t + np.arange(model.num_groups)[None, :])
    return model, state, sensors, _observer(len(sensors)), gait


def test_closed_loop_gradient_matches_finite_differences():
    """d(distance)/d(controller weight) through the simulator, the strain readings and the
    frozen encoder, against central differences (float64 simulation)."""
    model, state = _scene()
    sensors = np.array([3, 40, 90, 150])  # of 155 particles
    obs = _observer(len(sensors))
    torch.manual_seed(1)
    ctrl = LatentController(8, model.num_groups).double()
    mass = torch.from_numpy(model.mass.numpy())

    def distance() -> torch.Tensor:
        x, _, _ = closed_loop_rollout(model, state, obs, ctrl, sensors, steps=60, interval=20)
        return (mass * x[:, 0]).sum() / mass.sum()

    weight = ctrl.net[0].weight
    distance().backward()
    analytic = weight.grad[2, 3].item()
    h = 1e-4
    with torch.no_grad():
        weight[2, 3] += h
        up = distance().item()
        weight[2, 3] -= 2 * h
        down = distance().item()
    numeric = (up - down) / (2 * h)
    assert abs(numeric) > 1e-9  # the weight does move the robot within 60 steps
    assert analytic == pytest.approx(numeric, rel=1e-3)


def test_truncated_gradient_is_the_sum_of_the_windows_displacement_gradients():
    """truncate = k: the rollout is unchanged and the gradient of the distance is the sum over
    windows of each window's displacement, differentiated from its detached start state."""
    from softsense.control.closed_loop import SensorReader, _state_tensors

    model, state = _scene()
    sensors = np.array([3, 40, 90, 150])
    obs = _observer(len(sensors))
    torch.manual_seed(1)
    ctrl = LatentController(8, model.num_groups).double()
    mass = torch.from_numpy(model.mass.numpy())

    def com(x):
        return (mass * x[:, 0]).sum() / mass.sum()

    def grad_of(truncate):
        ctrl.zero_grad()
        x, _, _ = closed_loop_rollout(model, state, obs, ctrl, sensors, 60, 20, truncate=truncate)
        com(x).backward()
        return float(com(x)), ctrl.net[0].weight.grad.clone()

    full_value, full = grad_of(None)
    same_value, same = grad_of(3)  # a window as long as the walk: the full gradient
    cut_value, cut = grad_of(1)
    assert same_value == full_value == cut_value  # truncation never changes the walk
    torch.testing.assert_close(same, full)
    assert not torch.allclose(cut, full)
    # The same sum written out window by window.
    ctrl.zero_grad()
    x, v, C, F = _state_tensors(state)
    reader = SensorReader(sensors, torch.float64, average=False)
    readings, total = reader.instant(F, C), 0.0
    for _ in range(3):
        a = ctrl(obs(readings))[0].expand(20, -1)
        x1, v, C, F, readings = reader.advance(model, x, v, C, F, a)
        total = total + com(x1) - com(x)
        x, v, C, F, readings = (t.detach() for t in (x1, v, C, F, readings))
    total.backward()
    torch.testing.assert_close(cut, ctrl.net[0].weight.grad)


def test_only_the_placed_sensors_reach_the_controller_and_blind_is_constant():
    model, state = _scene()
    sensors = np.array([10, 20, 30])
    obs = _observer(3)
    ctrl = LatentController(8, model.num_groups).double()
    _, z, act = closed_loop_rollout(model, state, obs, ctrl, sensors, steps=80, interval=20)
    assert z.shape == (4, 8) and act.shape == (80, model.num_groups)
    H = state.H.numpy()  # the stored F - I
    H[11] += 0.05  # a particle that is not a sensor: the controller cannot see it
    state.H.assign(H)
    _, z_other, _ = closed_loop_rollout(model, state, obs, ctrl, sensors, steps=20, interval=20)
    torch.testing.assert_close(z_other[0], z[0])
    H[20] += 0.05  # a sensor
    state.H.assign(H)
    _, z_sensor, _ = closed_loop_rollout(model, state, obs, ctrl, sensors, steps=20, interval=20)
    assert not torch.allclose(z_sensor[0], z[0])
    blind = LatentController(8, model.num_groups, blind=True).double()
    _, _, act_blind = closed_loop_rollout(model, state, obs, blind, sensors, 80, 20)
    assert torch.allclose(act_blind, act_blind[:1].expand_as(act_blind))
    assert not torch.allclose(act, act[:1].expand_as(act))  # the closed loop reacts


def test_control_command_end_to_end(tmp_path, capsys):
    out = tmp_path / "ctl"
    args = ["control", "biped2d", "--sensors", "3", "--profile", "smoke", "--seconds", "0.02",
            "--iterations", "2", "--interval", "0.005", "--out", str(out), "--workers", "1"]  # fmt: skip
    assert main(args) == 0
    summary = json.loads((out / "control.json").read_text())
    assert set(summary["controllers"]) == {"closed_loop", "blind", "open_loop"}
    for c in summary["controllers"].values():
        assert len(c["distance_per_iteration_m"]) == 2 and np.isfinite(c["final_distance_m"])
        # The controller kept is the best one evaluated (its rollout is deterministic).
        assert c["final_distance_m"] == pytest.approx(max(c["distance_per_iteration_m"]))
    assert len(summary["sensor_particles"]) == 3
    for name in ("closed_loop.gif", "latent.png", "distance.png"):
        assert (out / name).stat().st_size > 0
    assert "closed_loop" in capsys.readouterr().out


def test_imitation_fits_the_gait_from_the_observed_latents():
    from softsense.control import imitate

    model, state, sensors, obs, gait = _gait_scene()
    ctrl, rms = imitate(model, state, obs, sensors, gait, interval=20, epochs=1500)
    assert rms < 0.05  # 10 control steps, distinct latents: the MLP can fit them
    _, _, act = closed_loop_rollout(model, state, obs, ctrl.double(), sensors, 200, 20)
    # In closed loop it plays the gait back (interval means): the body follows the recorded
    # trajectory, so it sees the recorded latents again.
    means = gait.reshape(10, 20, -1).mean(axis=1)
    assert np.abs(act.detach().numpy()[::20] - means).max() < 0.01


def test_imitation_with_input_noise_gives_a_smoother_controller():
    """Fitting on noisy copies of the latents flattens the controller around the gait: its
    input Jacobian at the recorded latents is smaller than that of the exact fit, and it still
    follows the gait's mean actuation."""
    from softsense.control import imitate

    model, state, sensors, obs, gait = _gait_scene()

    def jacobian_norm(ctrl) -> float:
        x, v, C, F = (torch.from_numpy(getattr(state, f).numpy()).double() for f in "xvCF")
        from softsense.sensing import sensor_readings_torch

        z = obs(sensor_readings_torch(F[sensors], C[sensors])[None]).float()
        return float(torch.autograd.functional.jacobian(ctrl, z).norm())

    exact, _ = imitate(model, state, obs, sensors, gait, interval=20, epochs=1500)
    smooth, rms = imitate(
        model, state, obs, sensors, gait, interval=20, epochs=1500, input_noise=0.5
    )
    assert jacobian_norm(smooth) < 0.7 * jacobian_norm(exact)
    assert rms < 0.3  # still close to the gait (its amplitude is 0.6)


def test_held_actuation_step_and_ramp():
    from softsense.control import held_actuation

    prev, cmd = torch.tensor([0.0, 1.0]), torch.tensor([1.0, -1.0])
    step = held_actuation(prev, cmd, 4, "step")
    assert torch.equal(step, cmd.expand(4, -1))
    ramp = held_actuation(prev, cmd, 4, "ramp")
    assert torch.allclose(ramp[:, 0], torch.tensor([0.25, 0.5, 0.75, 1.0]))
    assert torch.allclose(ramp[:, 1], torch.tensor([0.5, 0.0, -0.5, -1.0]))
    assert torch.equal(ramp[-1], cmd)  # the command is reached at the interval's end


def test_line_hold_goes_from_the_first_to_the_last_value():
    from softsense.control import command_size, held_actuation

    cmd = torch.tensor([0.5, -1.0, -0.5, 1.0])  # 2 groups: starts (0.5, -1), ends (-0.5, 1)
    assert command_size(2, "line") == 4 and command_size(2, "step") == 2
    line = held_actuation(None, cmd, 5, "line")
    assert line.shape == (5, 2)
    assert torch.equal(line[0], cmd[:2]) and torch.equal(line[-1], cmd[2:])  # no lag
    assert torch.allclose(line[:, 1], torch.tensor([-1.0, -0.5, 0.0, 0.5, 1.0]))
    assert torch.equal(held_actuation(None, cmd, 1, "line"), cmd[None, :2])  # one step: start
    with pytest.raises(ValueError, match="hold"):
        command_size(2, "cubic")


def test_line_command_is_the_least_squares_segment():
    from softsense.control import held_actuation, line_command

    u = torch.linspace(0, 1, 7, dtype=torch.float64)[:, None]
    straight = torch.cat([0.2 + 0.5 * u, -0.3 * u], dim=1)  # (7, 2) exactly linear
    ends = line_command(straight)
    assert torch.allclose(ends, torch.tensor([0.2, 0.0, 0.7, -0.3], dtype=torch.float64))
    curve = 0.8 * torch.sin(1.5 * u)  # a rising bend: a segment follows it, a constant cannot
    fit = held_actuation(None, line_command(curve), 7, "line")
    residual = float(((fit - curve) ** 2).sum())
    assert residual < float(((curve - curve.mean()) ** 2).sum()) / 10
    # The least-squares residual is orthogonal to the segment's two hat functions.
    design = torch.cat([1 - u, u], dim=1)
    assert torch.allclose(design.T @ (fit - curve), torch.zeros(2, 1, dtype=torch.float64))
    assert line_command(torch.full((3, 1), 5.0, dtype=torch.float64)).max() < 1  # tanh's range


def test_line_imitation_follows_the_gait_closer_than_a_step():
    """With hold='line' the imitation's commands are each interval's best line segment of the
    gait, played from the interval's start: the closed loop's actuation follows the sinusoid
    far closer than the step hold's staircase of the same interval."""
    from softsense.control import imitate

    model, state, sensors, obs, gait = _gait_scene()
    ctrl, rms = imitate(model, state, obs, sensors, gait, interval=20, epochs=1500, hold="line")
    assert rms < 0.05
    assert ctrl.net[-1].out_features == 2 * model.num_groups
    _, _, act = closed_loop_rollout(model, state, obs, ctrl.double(), sensors, 200, 20, hold="line")
    act = act.detach().numpy()[:100]  # the first half, before fit errors feed back (see above)
    step_error = np.abs(gait.reshape(10, 20, -1).mean(axis=1).repeat(20, axis=0) - gait)[:100]
    assert np.abs(act - gait[:100]).max() < 0.5 * step_error.max()


def test_ramp_imitation_plays_the_gait_back_through_the_ramp():
    """With hold='ramp' the imitation's commands are the gait at each interval's end and the
    closed loop ramps between them: its actuation follows the gait to the ramp's
    interpolation error, far closer than a step hold of the same interval can."""
    from softsense.control import imitate

    model, state, sensors, obs, gait = _gait_scene()
    ctrl, rms = imitate(model, state, obs, sensors, gait, interval=20, epochs=1500, hold="ramp")
    assert rms < 0.05
    _, _, act = closed_loop_rollout(model, state, obs, ctrl.double(), sensors, 200, 20, hold="ramp")
    # The first half: later, small fit errors have fed back through the body into the latents
    # (the playback of any imitation drifts; this random toy observer is no exception).
    act = act.detach().numpy()[:100]
    assert np.abs(act[19::20] - gait[19:100:20]).max() < 0.05  # commands reached at the ends
    step_error = np.abs(gait.reshape(10, 20, -1).mean(axis=1).repeat(20, axis=0) - gait)[:100]
    # After the first interval (which ramps up from rest) the ramp tracks the sinusoid better.
    assert np.abs(act - gait[:100])[20:].max() < 0.5 * step_error[20:].max()
    with pytest.raises(ValueError, match="hold"):
        closed_loop_rollout(model, state, obs, ctrl.double(), sensors, 40, 20, hold="cubic")


def test_the_optimisers_return_the_controller_they_kept():
    """`optimise_closed_loop` gives back the controller it kept (its walk is the distance
    reported), `optimise_open_loop` the sinusoid weights whose actuation it reports: what
    ``softsense control`` saves for the disturbance suite."""
    from softsense.control import actuation_from, optimise_closed_loop, optimise_open_loop
    from softsense.robots.library import biped2d

    model, state = _scene()
    sensors = np.array([3, 40, 90, 150])
    obs = _observer(len(sensors))
    res = optimise_closed_loop(model, state, obs, sensors, 40, 20, iterations=3, lr=0.05)
    assert isinstance(res.controller, LatentController) and res.weights is None
    with torch.no_grad():
        x, _, _ = closed_loop_rollout(model, state, obs, res.controller, sensors, 40, 20)
    mass = torch.from_numpy(model.mass.numpy())
    x0 = torch.from_numpy(state.x.numpy())
    walked = float((mass * (x - x0)[:, 0]).sum() / mass.sum())
    assert walked == pytest.approx(res.distance[-1], abs=1e-12)
    assert res.distance[-1] == max(res.distance[:-1])
    robot = biped2d(spacing=1 / 64)
    model, state = robot.finalize()
    res = optimise_open_loop(robot, model, state, 30, iterations=2, seed=3)
    assert res.controller is None and res.weights.shape == (model.num_groups, 5)
    act, _ = actuation_from(res.weights, 30, model.dt, robot.frequency)
    assert np.array_equal(act, res.actuation)
