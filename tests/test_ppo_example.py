"""examples/ppo_soft_walker.py: the PPO learns a planted problem, its advantages are GAE's,
and the example runs, writes its files and resumes on softsense/SoftWalker-v0.

The planted problem is a contextual bandit with a known answer: the observation is a cue c,
uniform in [-1, 1], the reward -(a - 0.7 c)^2, so the best mean action is 0.7 c. The walker
runs use the smallest settings (a 3 ms control interval, 6-step episodes, a few updates).
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "ppo_soft_walker.py"
SMALL = [
    "--num-envs", "2", "--num-steps", "4", "--max-episode-steps", "6", "--eval-episodes", "2",
    "--env-kwargs", '{"interval_s": 0.003, "device": "cpu"}', "--no-progress",
]  # fmt: skip


@pytest.fixture(scope="module")
def ppo():
    spec = importlib.util.spec_from_file_location("ppo_soft_walker", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop(spec.name, None)


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the example's main: small networks
    yield
    torch.set_num_threads(threads)


class Cue(gym.Env):
    """Observation c ~ U(-1, 1), redrawn every step; reward -(a - 0.7 c)^2 for the action a
    clipped to [-1, 1]; truncated after ``length`` steps."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, length: int = 8) -> None:
        self.length = length

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.c = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        return self.c.copy(), {}

    def step(self, action):
        reward = -float((np.clip(action[0], -1, 1) - 0.7 * self.c[0]) ** 2)
        self.t += 1
        self.c = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        return self.c.copy(), reward, False, self.t >= self.length, {}


def _train_on_cue(ppo, learning_rate: float, seed: int = 0):
    args = ppo.Args(
        num_envs=4, num_steps=16, total_steps=3000, learning_rate=learning_rate,
        update_epochs=4, num_minibatches=2, gamma=0.0, reward_scale=1.0, progress=False,
        seed=seed,
    )  # fmt: skip
    envs = gym.vector.SyncVectorEnv([Cue for _ in range(4)])
    run = ppo.Run(args, 1, 1)
    ppo.train(envs, run, args)
    cues = np.array([[-1.0], [0.0], [1.0]], np.float32)
    return ppo.policy_actor(run)(cues).ravel(), run


@pytest.mark.parametrize("seed", [0, 3])
def test_ppo_learns_the_planted_optimum(ppo, seed):
    mean, run = _train_on_cue(ppo, 1e-3, seed)
    np.testing.assert_allclose(mean, [-0.7, 0.0, 0.7], atol=0.12)
    assert run.agent.log_std.exp().item() < 0.45  # from 0.5: the policy grew surer
    assert run.global_step >= 3000


def test_with_no_learning_the_policy_stays_where_it_started(ppo):
    """The control of the test above: a zero learning rate leaves the mean action at ~0, far
    from 0.7 c, so that test fails when the PPO does not learn."""
    mean, run = _train_on_cue(ppo, 0.0)
    assert np.abs(mean).max() < 0.05
    assert run.agent.log_std.exp().item() == pytest.approx(0.5)


def test_gae_bootstraps_truncations_not_terminations_and_stops_at_episode_ends(ppo):
    gamma, lam = 0.9, 0.5
    rewards = np.array([[1.0], [2.0], [0.0], [3.0]])
    values = np.array([[0.5], [1.0], [4.0], [2.0]])
    next_values = np.array([[1.0], [7.0], [2.0], [6.0]])  # step 1 ended: its final state's V
    # Step 1 is truncated (bootstrapped from V = 7, no chaining into step 2, a reset step);
    # step 3 is terminated (nothing bootstrapped).
    terminated = np.array([[0.0], [0.0], [0.0], [1.0]])
    ended = np.array([[0.0], [1.0], [0.0], [1.0]])
    adv, returns = ppo.gae(rewards, values, next_values, terminated, ended, gamma, lam)
    d3 = 3.0 - 2.0
    d2 = 0.0 + gamma * 2.0 - 4.0
    d1 = 2.0 + gamma * 7.0 - 1.0
    d0 = 1.0 + gamma * 1.0 - 0.5
    want = [d0 + gamma * lam * d1, d1, d2 + gamma * lam * d3, d3]
    np.testing.assert_allclose(adv.ravel(), want)
    np.testing.assert_allclose(returns, adv + values)


def test_the_reset_step_after_an_episode_is_left_out(ppo):
    """Next-step autoreset: the step after an episode's last one is no transition; it is
    marked invalid and not counted as an env step."""
    args = ppo.Args(num_envs=2, num_steps=8, progress=False)
    envs = gym.vector.SyncVectorEnv([lambda: Cue(length=3) for _ in range(2)])
    run = ppo.Run(args, 1, 1)
    obs, _ = envs.reset(seed=0)
    episodes = {"return": np.zeros(2), "distance": np.zeros(2), "autoreset": np.zeros(2, bool)}
    episodes["ended"] = []
    buf, _ = ppo.collect(envs, run, args, obs, episodes)
    pattern = [True, True, True, False] * 2
    assert buf["valid"][:, 0].tolist() == pattern and buf["valid"][:, 1].tolist() == pattern
    assert buf["ended"][:, 0].tolist() == [0, 0, 1, 0] * 2
    assert (buf["rewards"][~buf["valid"]] == 0).all() and (buf["rewards"][buf["valid"]] < 0).all()
    assert run.global_step == 12 and len(episodes["ended"]) == 4


def _rows(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_the_example_trains_evaluates_and_resumes_on_the_soft_walker(ppo, tmp_path, capsys):
    out, small = tmp_path / "run", [*SMALL, "--action-scale", "0.5"]
    assert ppo.main([*small, "--total-steps", "16", "--out", str(out)]) == 0
    rows = _rows(out / "curve.csv")
    assert list(rows[0]) == list(ppo.CURVE_COLUMNS) and len(rows) >= 2
    steps = [int(r["env_steps"]) for r in rows]
    assert steps == sorted(steps) and steps[-1] >= 16
    ended = [r for r in rows if int(r["episodes"]) > 0]
    assert ended and all(math.isfinite(float(r["mean_distance_cm"])) for r in ended)
    summary = json.loads((out / "summary.json").read_text())
    for name in ("policy", "random", "zero", "random_full_range"):
        eps = summary[name]["episodes"]
        assert len(eps) == 2 and all(e["steps"] == 6 for e in eps)  # 6-step episodes, no fall
        assert all(math.isfinite(e["distance_cm"]) and e["distance_cm"] != 0 for e in eps)
        assert summary[name]["mean_distance_cm"] == pytest.approx(
            np.mean([e["distance_cm"] for e in eps])
        )
    assert summary["eval_seeds"] == [1000, 1001] and summary["training"]["env_steps"] == steps[-1]
    # The same seeds and random draws at half and at full strength walk differently.
    half, full = summary["random"]["episodes"], summary["random_full_range"]["episodes"]
    assert [e["distance_cm"] for e in half] != [e["distance_cm"] for e in full]
    assert (out / "curve.png").stat().st_size > 1000

    first = torch.load(out / "checkpoint.pt", weights_only=False)
    assert first["global_step"] == steps[-1]
    assert ppo.main([*small, "--total-steps", "30", "--out", str(out)]) == 0
    assert "resuming" in capsys.readouterr().err
    again = _rows(out / "curve.csv")
    assert again[: len(rows)] == rows  # the first part kept as it was
    assert int(again[len(rows)]["env_steps"]) > steps[-1]  # and continued from its count
    last = torch.load(out / "checkpoint.pt", weights_only=False)
    assert last["global_step"] >= 30 and last["updates"] > first["updates"]
    assert float(again[-1]["wall_s"]) > float(rows[-1]["wall_s"])


def test_another_env_on_a_checkpoint_is_refused_in_one_line(ppo, tmp_path, capsys):
    out = tmp_path / "run"
    assert ppo.main([*SMALL, "--total-steps", "8", "--out", str(out)]) == 0
    capsys.readouterr()
    code = ppo.main([*SMALL, "--env", "softsense/SoftQuadruped-v0", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert err.startswith("ppo_soft_walker.py: error:") and "--env 'softsense/SoftWalker-v0'" in err


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--num-envs", "0"], "--num-envs must be >= 1"),
        (["--minutes", "0"], "--minutes must be > 0"),
        (["--action-scale", "1.5"], "--action-scale must lie in"),
        (["--env-kwargs", "{bad"], "--env-kwargs is not JSON"),
    ],
)
def test_bad_flags_are_one_line_errors(ppo, tmp_path, capsys, flags, message):
    assert ppo.main([*flags, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_help_lists_the_flags(ppo, capsys):
    with pytest.raises(SystemExit):
        ppo.main(["--help"])
    text = capsys.readouterr().out
    for flag in ("--env", "--num-envs", "--total-steps", "--minutes", "--seed", "--out"):
        assert flag in text
    assert "--action-scale" in text and "default: 1.0" in text
