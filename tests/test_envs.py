"""The Gymnasium environments of the soft walkers (issue 20, item 3): softsense/SoftWalker-v0
(biped2d) and softsense/SoftQuadruped-v0 (quadruped3d), and their vectorised form.

Small settings keep each test in seconds: a control interval of a few milliseconds (an action
held for ~8-16 simulation steps instead of ~160) and a handful of steps. Everything runs on the
CPU, where a rollout is bit-for-bit repeatable (CUDA's atomics are not).
"""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import softsense.envs
from softsense.envs import ENV_IDS, EPISODE_STEPS, SoftWalkerEnv, SoftWalkerVectorEnv
from softsense.envs.core import tilt_deg
from softsense.sensing import sensor_readings_numpy
from softsense.sim import as_actuation, rollout

FAST = {"interval_s": 0.003, "device": "cpu"}  # biped2d: 16 steps per action, quadruped3d: 8
WALKER, QUADRUPED = "softsense/SoftWalker-v0", "softsense/SoftQuadruped-v0"


def walker(**settings) -> SoftWalkerEnv:
    return SoftWalkerEnv("biped2d", **{**FAST, **settings})


#: check_env's advisory notes on Box(-inf, inf) observations: the readings (a strain rate in 1/s)
#: and the latent have no bound, so the space says so.
UNBOUNDED = (
    "observation space minimum value is -infinity",
    "observation space maximum value is infinity",
)


def checked(env) -> None:
    """``check_env(env)``; fails on any warning but the two notes of `UNBOUNDED`."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    others = [str(w.message) for w in caught if not any(u in str(w.message) for u in UNBOUNDED)]
    assert others == []
    assert len(caught) == 2


def com_x(env: SoftWalkerEnv) -> float:
    """The centre of mass along x (m), from the particles and their masses."""
    m = env.masses
    return float(np.sum(m * env.positions()[:, 0]) / np.sum(m))


def test_importing_registers_both_ids_and_builds_nothing():
    code = (
        "import sys, gymnasium, softsense.envs as e; "
        "print(sorted(i for i in gymnasium.registry if i.startswith('softsense/')), "
        "'warp' in sys.modules, 'softsense.robots' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split("]")[1].split() == ["False", "False"]
    assert sorted(ENV_IDS) == [QUADRUPED, WALKER] and out.stdout.startswith(str(sorted(ENV_IDS)))
    for env_id, robot in ENV_IDS.items():
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == EPISODE_STEPS and spec.kwargs == {"robot": robot}
        assert isinstance(spec.entry_point, str)


@pytest.mark.parametrize("env_id", [WALKER, QUADRUPED])
def test_check_env_passes_without_a_warning(env_id):
    env = gym.make(env_id, render_mode="rgb_array", **FAST)
    assert isinstance(env, gym.wrappers.TimeLimit) or env.spec.max_episode_steps == EPISODE_STEPS
    checked(env.unwrapped)
    robot = env.unwrapped.core.scenes
    groups = {WALKER: 4, QUADRUPED: 8}[env_id]
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (groups,), np.float32)
    assert env.observation_space.shape == (20 * 2 * robot.dim,)
    assert env.observation_space.dtype == np.float32


def test_time_limit_truncates_after_max_episode_steps():
    env = gym.make(WALKER, max_episode_steps=3, **FAST)
    env.reset(seed=0)
    flags = [env.step(np.zeros(4))[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]


def test_the_same_seed_gives_the_same_episode_and_another_seed_another():
    env = walker()
    actions = np.random.default_rng(0).uniform(-0.5, 0.5, (3, 4))

    def episode(seed):
        obs, _ = env.reset(seed=seed)
        trace, rewards = [obs], []
        for a in actions:
            obs, reward, *_ = env.step(a)
            trace.append(obs)
            rewards.append(reward)
        return np.stack(trace), np.array(rewards)

    first, again, other = episode(3), episode(3), episode(4)
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[1], again[1])
    assert not np.allclose(first[0][1:], other[0][1:])  # the reset's velocity differs
    assert not np.allclose(first[1], other[1])
    quiet = walker(reset_noise=0.0)  # no noise: nothing at reset is random
    quiet.reset(seed=3)
    three = quiet.step(actions[0])[0]
    quiet.reset(seed=4)
    np.testing.assert_array_equal(quiet.step(actions[0])[0], three)


def test_the_observation_is_the_datasets_readings_of_the_sensors():
    sensors = [5, 17, 900, 2001]
    env = walker(sensors=sensors, reset_noise=0.0)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, np.zeros(16, np.float32))  # at rest: no strain, no rate
    obs, *_ = env.step(np.array([0.5, -0.5, 0.3, 0.0]))
    state = env.core.scenes.state.numpy()
    want = sensor_readings_numpy(None, state["C"][sensors], H=state["H"][sensors])
    assert obs.dtype == np.float32 and np.abs(obs).max() > 0
    np.testing.assert_allclose(obs, want.reshape(-1), rtol=1e-5, atol=1e-7)


def test_the_forward_path_is_the_simulators_rollout():
    """The env's replayed steps give what `softsense.sim.rollout` gives for the held action."""
    env = walker(reset_noise=0.0)
    env.reset(seed=0)
    model, n = env.core.scenes.model, env.core.steps_per_action
    state0 = env.core.scenes.state.numpy()
    a = np.array([0.8, -0.2, 0.1, -0.6])
    env.step(a)
    from softsense.sim import make_state

    start = make_state(2, model.scalar, state0["x"], state0["v"], state0["C"], H=state0["H"])
    final = rollout(model, start, as_actuation(model, np.tile(a, (n, 1))))
    np.testing.assert_array_equal(env.positions(), final.x.numpy())


def test_reward_is_the_centre_of_mass_progress_minus_the_actuation_cost():
    env = walker(reset_noise=0.0, actuation_cost=0.01, interval_s=0.03)
    env.reset(seed=0)
    before = com_x(env)
    _, reward, _, _, info = env.step(np.zeros(4))  # at rest: the reward is its settling motion
    assert reward == pytest.approx(com_x(env) - before, abs=1e-9) and info["cost"] == 0
    for action in ([0.9, -0.9, 0.4, 0.0], [2.0, -3.0, 0.0, 0.0]):  # the second is clipped
        before = com_x(env)
        _, reward, _, _, info = env.step(np.array(action))
        cost = 0.01 * np.mean(np.clip(action, -1, 1) ** 2)
        progress = com_x(env) - before
        assert abs(progress) > 1e-6  # the planted action moves the body
        assert reward == pytest.approx(progress - cost, abs=1e-9)
        assert info["progress"] == pytest.approx(progress, abs=1e-9)
        assert info["cost"] == pytest.approx(cost)


def _rotated(rest: np.ndarray, mass: np.ndarray, degrees: float) -> np.ndarray:
    """``rest`` (P, 2) turned rigidly by ``degrees`` about its centre of mass."""
    c = mass @ rest / mass.sum()
    t = np.radians(degrees)
    rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    return (rest - c) @ rot.T + c


def test_a_body_tipped_over_is_a_fall_and_a_deep_crouch_is_not():
    env = walker(reset_noise=0.0)
    env.reset(seed=0)
    s = env.core.scenes
    x = _rotated(s.rest, s.mass, 150.0)  # nearly upside down, stress-free (F = I)
    x[:, 1] += s.model.ground_height + 0.01 - x[:, 1].min()  # just above the ground
    s.state.x.assign(x.astype(np.float32))
    _, _, terminated, _, info = env.step(np.zeros(4))
    assert terminated and info["fall"] and not info["out_of_domain"]
    assert info["tilt_deg"] == pytest.approx(150.0, abs=5.0)

    # Six times the Earth's gravity: the legs splay and the body sinks to a third of its
    # height -- as low as optimised gaits crouch while walking, so no fall.
    env = walker(interval_s=0.03, reset_noise=0.0, scene_kwargs={"gravity": (0.0, -60.0)})
    env.reset(seed=0)
    height = env.core._com[0, 1] - env.core.ground
    for _ in range(4):
        _, _, terminated, _, info = env.step(np.zeros(4))
        assert not terminated and info["tilt_deg"] < 20
    assert info["com"][1] - env.core.ground < 0.5 * height


def test_the_tilt_is_the_disturbance_suites():
    """One rule for a fall: the environment's tilt and threshold are the suite's
    (`softsense.control.falls`, which the disturbance suite judges its walks with)."""
    from softsense.control.falls import FALL_TILT_DEG
    from softsense.control.falls import tilt_degrees as suite_tilt

    env = walker()
    s = env.core.scenes
    assert env.config.fall_tilt_deg == FALL_TILT_DEG
    rng = np.random.default_rng(0)
    for degrees in (0.0, 30.0, 100.0, 170.0):
        x = _rotated(s.rest, s.mass, degrees) + rng.normal(0, 1e-3, s.rest.shape)
        ours = tilt_deg(s.rest, x[None], s.mass)[0]
        assert ours == pytest.approx(suite_tilt(s.rest, x, s.mass), abs=1e-9)
        assert ours == pytest.approx(degrees, abs=1.0)


def test_out_of_domain_and_a_blown_up_state_terminate_with_finite_output():
    env = walker(start_x=0.02, reset_noise=0.0)  # the rear legs start inside the wall margin
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.zeros(4))
    assert terminated and info["out_of_domain"] and not info["fall"]

    env = walker(reset_noise=0.0, sensors=[7, 1500])
    env.reset(seed=0)
    before, *_ = env.step(np.zeros(4))
    H = env.core.scenes.state.H
    values = H.numpy().copy()
    values[7] = np.nan  # a planted blow-up at a sensor
    H.assign(values)
    obs, reward, terminated, _, info = env.step(np.zeros(4))
    assert terminated and info["out_of_domain"]
    assert not np.isfinite(env.core.reader.read()).all()  # the sensor reads NaN now
    np.testing.assert_array_equal(obs, before)  # so the last finite readings are kept
    assert np.isfinite(reward)


def test_render_gives_an_rgb_frame_of_the_robot():
    env = walker(render_mode="rgb_array", render_size=96)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (96, 96, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 4  # background, ground, groups, markers
    env.step(np.array([1.0, -1.0, 1.0, -1.0]))
    assert not np.array_equal(env.render(), frame)
    with pytest.warns(UserWarning, match="without a render_mode"):
        assert walker().render() is None  # no render mode: nothing drawn (Gymnasium's way)
    assert env.metadata["render_fps"] == pytest.approx(1 / env.control_dt)


def test_the_default_sensors_are_deterministic_and_spread_over_both_legs_and_the_body():
    a, b = walker(), walker()
    np.testing.assert_array_equal(a.sensors, b.sensors)
    assert len(set(a.sensors.tolist())) == 20
    group = a.core.scenes.model.group.numpy()[a.sensors]
    assert (group == -1).any()  # the body (passive)
    assert np.isin(group, [0, 1]).any() and np.isin(group, [2, 3]).any()
    assert len(walker(budget=5).sensors) == 5


def test_a_placement_file_of_softsense_place_gives_its_particles(tmp_path):
    path = tmp_path / "placement.json"
    path.write_text(json.dumps({"robot": "biped2d", "particle_indices": [40, 3, 1000]}))
    env = walker(placement=str(path))
    assert env.sensors.tolist() == [40, 3, 1000] and env.observation_space.shape == (12,)


def _tiny_observer(path, tau: int):
    """An ONNX graph like softsense export's: input ``readings`` (batch, tau, 4), output
    ``latent`` (batch, 3); returns the torch module it was exported from."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")

    class Encoder(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.linear = torch.nn.Linear(tau * 4, 3)

        def forward(self, readings):
            return torch.tanh(self.linear(100.0 * readings.flatten(1)))

    torch.manual_seed(0)
    module = Encoder().eval()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporter's deprecation notices
        torch.onnx.export(
            module, (torch.zeros(2, tau, 4),), str(path), input_names=["readings"],
            output_names=["latent"], dynamic_axes={"readings": {0: "b"}, "latent": {0: "b"}},
            dynamo=False, opset_version=17,
        )  # fmt: skip
    return module


def test_the_latent_observation_runs_the_onnx_observer_on_the_readings(tmp_path):
    pytest.importorskip("onnxruntime")
    import torch

    module = _tiny_observer(tmp_path / "observer.onnx", 20)
    made = gym.make(WALKER, observation="latent", observer=str(tmp_path / "observer.onnx"), **FAST)
    latent, readings = made.unwrapped, walker()
    assert latent.observation_space.shape == (3,)
    action = np.array([0.7, -0.7, 0.2, 0.1])
    for env in (latent, readings):
        env.reset(seed=1)
    z, raw = latent.step(action)[0], readings.step(action)[0]
    with torch.no_grad():
        want = module(torch.from_numpy(raw.reshape(1, 20, 4))).numpy()[0]
    assert z.dtype == np.float32 and np.abs(want).max() > 0.01
    np.testing.assert_allclose(z, want, atol=1e-5)
    checked(latent)
    with pytest.raises(ValueError, match="tau = 5 sensors"):
        walker(observation="latent", observer=str(tmp_path / "observer.onnx"), budget=5)


def test_the_vector_env_steps_batched_scenes_like_single_envs_and_autoresets():
    venv = gym.make_vec(WALKER, num_envs=2, max_episode_steps=2, **FAST)
    assert isinstance(venv, SoftWalkerVectorEnv) and venv.core.scenes.model.num_scenes == 2
    assert venv.observation_space.shape == (2, 80) and venv.action_space.shape == (2, 4)
    actions = np.random.default_rng(1).uniform(-0.6, 0.6, (4, 2, 4))
    obs, _ = venv.reset(seed=7)
    steps = [venv.step(a) for a in actions]
    for i in range(2):  # sub-env i is a single env reset with seed 7 + i
        env = walker()
        single = [env.reset(seed=7 + i)[0]] + [env.step(a[i])[0] for a in actions[:2]]
        np.testing.assert_array_equal(single[0], obs[i])
        for k in range(2):
            np.testing.assert_array_equal(single[k + 1], steps[k][0][i])
    assert steps[1][3].all() and not steps[1][2].any()  # truncated at max_episode_steps
    reset_obs, reward, terminated, truncated, info = steps[2]  # next-step autoreset
    np.testing.assert_array_equal(reset_obs, 0.0)  # back at rest
    assert (
        (reward == 0).all() and not (terminated | truncated).any() and not info["_progress"].any()
    )
    assert np.abs(steps[3][0]).max() > 0 and not steps[3][3].any()


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"robot": "arm2d"}, "robot must be a walking robot"),
        ({"sensors": [3, 3]}, "must be unique"),
        ({"sensors": [10**7]}, "outside"),
        ({"sensors": [1.5]}, "must be integers"),
        ({"sensors": [1], "placement": "p.json"}, "not both"),
        ({"observation": "pixels"}, "observation must be one of"),
        ({"observation": "latent"}, "needs observer="),
        ({"observer": "o.onnx"}, "only with observation='latent'"),
        ({"observation": "latent", "observer": "missing.onnx"}, "is not a file"),
        ({"interval_s": 0.0}, "interval_s must be"),
        ({"actuation_cost": -1.0}, "actuation_cost must be"),
        ({"fall_tilt_deg": 180.0}, "fall_tilt_deg must lie"),
        ({"budget": 0}, "budget"),
        ({"budget": 401}, r"budget \(tau\) must lie in \[1, 400\]"),
        ({"scene_kwargs": {"frictoin": 0.2}}, "unknown scene_kwargs"),
        ({"scene_kwargs": {"friction": -1.0}}, "friction must be >= 0"),
        ({"robot_kwargs": {"legs": 3}}, "robot_kwargs do not fit"),
        ({"intervall_s": 0.01}, "unknown settings"),
        ({"render_mode": "human"}, "render_mode must be"),
        ({"render_size": 4}, "render_size"),
        ({"placement": "missing.json"}, "cannot be read"),
    ],
)
def test_bad_arguments_are_one_line_value_errors(settings, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    settings = dict(settings)
    robot = settings.pop("robot", "biped2d")
    with pytest.raises(ValueError, match=message) as caught:
        SoftWalkerEnv(robot, **{**FAST, **settings})
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (
            {"robot": "biped2d", "indices": [1, 2], "budget": 2, "strategy": "x"},
            "no particle_indices",
        ),
        ({"robot": "quadruped3d", "particle_indices": [1, 2]}, "is for robot 'quadruped3d'"),
        ({"robot": "biped2d", "particle_indices": "1, 2"}, "must be a list"),
    ],
)
def test_a_placement_file_that_names_no_particles_is_refused(content, message, tmp_path):
    path = tmp_path / "placement.json"
    path.write_text(json.dumps(content))
    with pytest.raises(ValueError, match=message):
        walker(placement=str(path))


def test_the_vector_env_refuses_bad_sizes_and_actions():
    with pytest.raises(ValueError, match="num_envs must be"):
        SoftWalkerVectorEnv(0, **FAST)
    venv = SoftWalkerVectorEnv(2, **FAST)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 4\)"):
        venv.step(np.zeros(4))
    assert softsense.envs.WALKERS == ("biped2d", "elephant2d", "quadruped3d", "hexapod3d")


def test_action_scale_applies_a_fraction_of_the_actuation_and_costs_what_is_applied():
    """action_scale = 0.5 with action a is the unscaled env with action a / 2, bit for bit
    (the clip comes first: a = 2 is a = 1 at half strength), and the cost is the applied
    actuation's."""
    half, full = walker(reset_noise=0.0, action_scale=0.5), walker(reset_noise=0.0)
    half.reset(seed=0)
    full.reset(seed=0)
    action = np.array([2.0, -0.8, 0.6, 0.0])
    _, _, _, _, info = half.step(action)
    _, _, _, _, want = full.step(0.5 * np.clip(action, -1, 1))
    np.testing.assert_array_equal(half.positions(), full.positions())
    assert np.abs(half.positions() - half.core.scenes.rest).max() > 1e-5  # it moved
    assert info["cost"] == pytest.approx(1e-3 * np.mean((0.5 * np.clip(action, -1, 1)) ** 2))
    assert info["cost"] == pytest.approx(want["cost"]) and info["progress"] == want["progress"]
    assert half.action_space == full.action_space  # the box stays [-1, 1]
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(ValueError, match="action_scale must lie in"):
            walker(action_scale=bad)


def test_the_onnx_observer_runs_on_one_thread(tmp_path):
    """ONNX Runtime's default pool (a spinning thread per core) slowed the simulation after
    each inference (docs/benchmarks.md); the env's session runs on one thread."""
    pytest.importorskip("onnxruntime")
    _tiny_observer(tmp_path / "observer.onnx", 20)
    env = walker(observation="latent", observer=str(tmp_path / "observer.onnx"))
    options = env.core.observer.session.get_session_options()
    assert options.intra_op_num_threads == 1 and options.inter_op_num_threads == 1
