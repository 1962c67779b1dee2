"""PPO on the soft walker: a CleanRL-style single file in plain PyTorch (issue 20, item 3).

    python examples/ppo_soft_walker.py --num-envs 8 --minutes 30 --out runs/ppo-walker

trains a Gaussian policy (state-independent log-std) with PPO's clipped objective, GAE and a
value loss on ``gymnasium.make_vec("softsense/SoftWalker-v0", num_envs=N)`` (the N robots are
batched scenes of one simulation), the observations normalised by a running mean and std.
It writes, in ``--out``:

- ``curve.csv``: per update the env steps, the training wall time (s), the episodes that ended
  in the update, their mean distance walked (cm, the centre of mass along +x) and mean return
  (the env's reward, m), the policy's std and the update's approximate KL;
- ``checkpoint.pt`` after every update: rerun the same command with the same ``--out`` to go on
  from it (``--total-steps`` and ``--minutes`` count the whole run, resumed parts included);
- at the end ``summary.json``: the final policy's deterministic distance (the mean action) over
  ``--eval-episodes`` seeded episodes against, on the same seeds, uniformly random actions in
  the same action box, the zero action (standing still) and, with ``--action-scale`` < 1,
  random actions over the muscles' whole range; and ``curve.png``.

Only the standard PPO pieces are here; see docs/envs.md for the environment.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

#: The columns of curve.csv.
CURVE_COLUMNS = (
    "env_steps",
    "wall_s",
    "episodes",
    "mean_distance_cm",
    "mean_return",
    "policy_std",
    "approx_kl",
)
#: What must match for a run to go on from a checkpoint: these define the problem.
PROBLEM = ("env", "action_scale", "env_kwargs", "max_episode_steps")


def _arg(default, help: str):
    """A field of `Args` with its ``--help`` text."""
    return field(default=default, metadata={"help": help})


@dataclass
class Args:
    """The run's settings; every field is a command-line flag (``--num-envs`` for num_envs)."""

    env: str = _arg("softsense/SoftWalker-v0", "Gymnasium id of the environment")
    num_envs: int = _arg(8, "N, the batched scenes of the vector env")
    num_steps: int = _arg(32, "control steps collected per scene per update (a batch is N of them)")
    total_steps: int = _arg(
        40_000,
        "stop after this many env steps (all scenes together; the whole run, resumes included)",
    )
    minutes: float | None = _arg(
        None,
        "stop after this many minutes of training wall time (the whole run); default: no limit",
    )
    seed: int = _arg(0, "seed of the policy's initialisation, the action noise and the episodes")
    out: str = _arg(
        "runs/ppo-soft-walker", "run folder: curve.csv, checkpoint.pt, summary.json, curve.png"
    )
    action_scale: float = _arg(
        1.0,
        "actuation = action_scale * action (the env's option): 0.5 keeps the policy, and the "
        "random baseline, within half of the muscles' range; the policy acts in [-1, 1]",
    )
    env_kwargs: str = _arg(
        "{}", "more settings of the environment, a JSON object, e.g. '{\"interval_s\": 0.01}'"
    )
    max_episode_steps: int | None = _arg(
        None, "control steps per episode; default: the registration's (33 for the soft walkers)"
    )
    learning_rate: float = _arg(3e-4, "Adam's learning rate")
    update_epochs: int = _arg(10, "passes over each batch")
    num_minibatches: int = _arg(4, "minibatches per pass")
    gamma: float = _arg(0.99, "discount per control step")
    gae_lambda: float = _arg(0.95, "GAE's lambda")
    clip_coef: float = _arg(0.2, "PPO's clipping of the probability ratio")
    vf_coef: float = _arg(0.5, "weight of the value loss")
    ent_coef: float = _arg(0.0, "weight of the entropy bonus")
    max_grad_norm: float = _arg(0.5, "gradient-norm clip")
    init_log_std: float = _arg(
        math.log(0.5), "initial log std of the policy (log 0.5: std 0.5 in [-1, 1])"
    )
    hidden: int = _arg(64, "width of the two hidden layers of the actor and of the critic")
    reward_scale: float = _arg(
        100.0, "the reward is multiplied by this for learning (100: cm per step)"
    )
    eval_episodes: int = _arg(
        10, "seeded episodes of the final evaluation (the policy and each baseline on each)"
    )
    eval_seed: int = _arg(1000, "seed of the first evaluation episode (episode i: eval_seed + i)")
    progress: bool = _arg(True, "show a progress bar (on a terminal)")


def parse_args(argv: list[str] | None = None) -> Args:
    """`Args` from the command line (``--help`` lists the flags with their defaults)."""
    parser = argparse.ArgumentParser(
        prog="ppo_soft_walker.py",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    for f in fields(Args):
        flag, help = "--" + f.name.replace("_", "-"), f.metadata["help"].replace("%", "%%")
        kind = f.type.split(" ")[0]  # "int", "float | None", ...: annotations are strings here
        if kind == "bool":
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=f.default, help=help
            )
        else:
            parser.add_argument(
                flag,
                type={"int": int, "float": float, "str": str}[kind],
                default=f.default,
                help=help,
            )
    return Args(**vars(parser.parse_args(argv)))


def check_args(args: Args) -> dict:
    """One-line ``ValueError`` for a bad setting; returns the parsed ``env_kwargs``."""
    for name in ("num_envs", "num_steps", "total_steps", "update_epochs", "num_minibatches"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.minutes is not None and not args.minutes > 0:
        raise ValueError(f"--minutes must be > 0, got {args.minutes}")
    if args.eval_episodes < 1:
        raise ValueError(f"--eval-episodes must be >= 1, got {args.eval_episodes}")
    if not 0 < args.action_scale <= 1:
        raise ValueError(f"--action-scale must lie in (0, 1], got {args.action_scale}")
    try:
        kwargs = json.loads(args.env_kwargs)
    except json.JSONDecodeError as e:
        raise ValueError(
            f"--env-kwargs is not JSON ({e}); e.g. '{{\"interval_s\": 0.01}}'"
        ) from None
    if not isinstance(kwargs, dict):
        raise ValueError(f"--env-kwargs must be a JSON object, got {args.env_kwargs}")
    return kwargs


def make_envs(args: Args, num_envs: int):
    """The vector env of ``args.env`` with ``num_envs`` scenes (``gymnasium.make_vec``)."""
    import gymnasium as gym

    import softsense.envs  # noqa: F401  (registers the soft walkers)

    kwargs = dict(check_args(args))
    if args.action_scale != 1.0:
        kwargs["action_scale"] = args.action_scale
    if args.max_episode_steps is not None:
        kwargs["max_episode_steps"] = args.max_episode_steps
    return gym.make_vec(args.env, num_envs=num_envs, **kwargs)


class RunningMeanStd:
    """Per-feature running mean and variance of observations (k,), merged batch by batch
    (Chan et al.'s parallel update); ``normalize`` standardises and clips to +-``clip``."""

    def __init__(self, size: int, clip: float = 10.0) -> None:
        self.mean, self.var, self.count = np.zeros(size), np.ones(size), 1e-4
        self.clip = clip

    def update(self, x: np.ndarray) -> None:
        """Merge a batch ``x`` (B, k)."""
        x = np.asarray(x, np.float64).reshape(-1, len(self.mean))
        n, mean, var = len(x), x.mean(axis=0), x.var(axis=0)
        total = self.count + n
        delta = mean - self.mean
        self.mean = self.mean + delta * n / total
        m2 = self.var * self.count + var * n + delta**2 * self.count * n / total
        self.var, self.count = m2 / total, total

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """(B, k) float32, standardised and clipped."""
        z = (np.asarray(x, np.float64) - self.mean) / np.sqrt(self.var + 1e-8)
        return np.clip(z, -self.clip, self.clip).astype(np.float32)

    def state_dict(self) -> dict:
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        self.mean, self.var, self.count = state["mean"], state["var"], state["count"]


class Agent(nn.Module):
    """Actor (mean action) and critic, two tanh MLPs of ``hidden`` units, and a
    state-independent log standard deviation (G,)."""

    def __init__(self, obs_size: int, act_size: int, hidden: int, init_log_std: float) -> None:
        super().__init__()

        def mlp(out: int, gain: float) -> nn.Sequential:
            layers = [nn.Linear(obs_size, hidden), nn.Tanh(), nn.Linear(hidden, hidden)]
            layers += [nn.Tanh(), nn.Linear(hidden, out)]
            for layer in layers[::2]:  # orthogonal init, as PPO implementations do
                nn.init.orthogonal_(layer.weight, math.sqrt(2))
                nn.init.zeros_(layer.bias)
            nn.init.orthogonal_(layers[-1].weight, gain)
            return nn.Sequential(*layers)

        self.actor = mlp(act_size, 0.01)  # a small last layer: the mean starts near 0
        self.critic = mlp(1, 1.0)
        self.log_std = nn.Parameter(torch.full((act_size,), float(init_log_std)))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, k) normalised observations -> (B,) values."""
        return self.critic(obs).squeeze(-1)

    def dist(self, obs: torch.Tensor) -> torch.distributions.Normal:
        """The policy at (B, k) observations: Normal of mean (B, G) and std (G,)."""
        mean = self.actor(obs)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    ended: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimates and returns, each (T, N).

    Args:
        rewards: (T, N) the reward of step t.
        values: (T, N) V of the observation step t acted on.
        next_values: (T, N) V of the observation step t returned (with next-step autoreset the
            episode's last observation when it ended).
        terminated: (T, N) step t ended in a terminal state: nothing to bootstrap.
        ended: (T, N) terminated or truncated: the next step belongs to another episode.
    """
    adv = np.zeros_like(rewards)
    last = np.zeros(rewards.shape[1])
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * next_values[t] * (1.0 - terminated[t]) - values[t]
        last = delta + gamma * lam * (1.0 - ended[t]) * last
        adv[t] = last
    return adv, adv + values


def ppo_update(agent: Agent, optimizer, batch: dict, args: Args, rng: np.random.Generator) -> dict:
    """``update_epochs`` passes of minibatch PPO over ``batch`` (flat tensors ``obs``,
    ``actions``, ``logprobs``, ``advantages``, ``returns`` of the valid steps); returns the
    last pass's mean approximate KL and value loss."""
    n = len(batch["obs"])
    size = max(1, n // args.num_minibatches)
    kls, value_losses = [], []
    for _ in range(args.update_epochs):
        order = rng.permutation(n)
        kls, value_losses = [], []
        for start in range(0, n, size):
            idx = torch.as_tensor(order[start : start + size])
            dist = agent.dist(batch["obs"][idx])
            logprob = dist.log_prob(batch["actions"][idx]).sum(-1)
            log_ratio = logprob - batch["logprobs"][idx]
            ratio = log_ratio.exp()
            adv = batch["advantages"][idx]
            if len(idx) > 1:
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            policy_loss = torch.max(
                -adv * ratio, -adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
            ).mean()
            value_loss = (
                0.5 * ((agent.value(batch["obs"][idx]) - batch["returns"][idx]) ** 2).mean()
            )
            entropy = dist.entropy().sum(-1).mean()
            loss = policy_loss + args.vf_coef * value_loss - args.ent_coef * entropy
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                kls.append(float(((ratio - 1) - log_ratio).mean()))
            value_losses.append(float(value_loss.detach()))
    return {"approx_kl": float(np.mean(kls)), "value_loss": float(np.mean(value_losses))}


class Run:
    """What a run carries from update to update, and what its checkpoint saves: the agent,
    its optimiser, the observation statistics, the step and update counts and the training
    wall time (s)."""

    def __init__(self, args: Args, obs_size: int, act_size: int) -> None:
        torch.manual_seed(args.seed)
        self.agent = Agent(obs_size, act_size, args.hidden, args.init_log_std)
        self.optimizer = torch.optim.Adam(self.agent.parameters(), lr=args.learning_rate, eps=1e-5)
        self.obs_rms = RunningMeanStd(obs_size)
        self.global_step, self.updates, self.wall_s = 0, 0, 0.0
        self.rng = np.random.default_rng(args.seed)  # minibatch order

    def state_dict(self, args: Args) -> dict:
        return {
            "problem": {k: getattr(args, k) for k in PROBLEM},
            "args": asdict(args),
            "agent": self.agent.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "obs_rms": self.obs_rms.state_dict(),
            "global_step": self.global_step,
            "updates": self.updates,
            "wall_s": self.wall_s,
            "torch_rng": torch.get_rng_state(),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        self.agent.load_state_dict(state["agent"])
        lr = [group["lr"] for group in self.optimizer.param_groups]
        self.optimizer.load_state_dict(state["optimizer"])
        for group, rate in zip(self.optimizer.param_groups, lr):  # this invocation's rate
            group["lr"] = rate
        self.obs_rms.load_state_dict(state["obs_rms"])
        self.global_step, self.updates = state["global_step"], state["updates"]
        self.wall_s = state["wall_s"]
        torch.set_rng_state(state["torch_rng"])
        self.rng.bit_generator.state = state["rng"]


def save_checkpoint(run: Run, args: Args, path: Path) -> None:
    """Write ``path`` atomically (a temporary file renamed), so an interrupt never leaves half
    a checkpoint."""
    tmp = path.with_suffix(".tmp")
    torch.save(run.state_dict(args), tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path, args: Args) -> dict | None:
    """The checkpoint at ``path`` (None when there is none); a one-line ``ValueError`` when it
    was trained on another problem (`PROBLEM`: env, action scale, env settings, episode
    length)."""
    if not path.exists():
        return None
    state = torch.load(path, map_location="cpu", weights_only=False)
    for key, had in state["problem"].items():
        if getattr(args, key) != had:
            flag = "--" + key.replace("_", "-")
            raise ValueError(
                f"{path} was trained with {flag} {had!r}, not {getattr(args, key)!r}: rerun "
                f"with {flag} {had!r} to resume it, or pick another --out"
            )
    return state


def collect(envs, run: Run, args: Args, obs: np.ndarray, episodes: dict) -> tuple[dict, np.ndarray]:
    """``num_steps`` steps of every scene under the current policy.

    ``obs`` (N, k) is the observation the first step acts on (raw, as the env gave it);
    ``episodes`` holds the running ``return``/``distance`` (N,) and ``autoreset`` (N,) bool
    (the next step of that scene is a reset step) and collects the ``ended`` episodes'
    (distance m, return) pairs. With next-step autoreset, the step after an episode ends
    ignores the action and returns the reset observation with reward 0: it is no transition
    of any episode, so it is marked invalid and left out of the losses. Returns the rollout
    (arrays (T, N, ...)) and the raw observation the next rollout starts from.
    """
    n, t_max = args.num_envs, args.num_steps
    k = obs.shape[1]
    buf = {
        "obs": np.zeros((t_max, n, k), np.float32),
        "actions": np.zeros((t_max, n, envs.single_action_space.shape[0]), np.float32),
        "logprobs": np.zeros((t_max, n), np.float32),
        "rewards": np.zeros((t_max, n)),
        "terminated": np.zeros((t_max, n)),
        "ended": np.zeros((t_max, n)),
        "valid": np.zeros((t_max, n), bool),
    }
    for t in range(t_max):
        run.obs_rms.update(obs)
        x = run.obs_rms.normalize(obs)
        with torch.no_grad():
            dist = run.agent.dist(torch.from_numpy(x))
            action = dist.sample()
            logprob = dist.log_prob(action).sum(-1)
        buf["obs"][t], buf["actions"][t], buf["logprobs"][t] = x, action.numpy(), logprob.numpy()
        # The box clips what the robot gets; the sample keeps its own log-probability.
        obs, reward, terminated, truncated, info = envs.step(np.clip(action.numpy(), -1.0, 1.0))
        valid = ~episodes["autoreset"]
        ended = (terminated | truncated) & valid
        buf["rewards"][t] = np.where(valid, reward, 0.0) * args.reward_scale
        buf["terminated"][t], buf["ended"][t], buf["valid"][t] = terminated & valid, ended, valid
        progress = info["progress"] if "progress" in info else np.zeros(n)
        episodes["return"] += np.where(valid, reward, 0.0)
        episodes["distance"] += np.where(valid, progress, 0.0)
        for i in np.flatnonzero(ended):
            episodes["ended"].append((float(episodes["distance"][i]), float(episodes["return"][i])))
            episodes["return"][i] = episodes["distance"][i] = 0.0
        episodes["autoreset"] = ended
        run.global_step += int(valid.sum())
    return buf, obs


def learn(run: Run, args: Args, buf: dict, next_obs: np.ndarray) -> dict:
    """GAE over the rollout ``buf`` and a PPO update on its valid steps."""
    t_max, n = buf["rewards"].shape
    with torch.no_grad():
        values = run.agent.value(torch.from_numpy(buf["obs"].reshape(t_max * n, -1)))
        values = values.numpy().reshape(t_max, n)
        last = run.agent.value(torch.from_numpy(run.obs_rms.normalize(next_obs))).numpy()
    next_values = np.concatenate([values[1:], last[None]])
    adv, returns = gae(
        buf["rewards"], values, next_values, buf["terminated"], buf["ended"], args.gamma,
        args.gae_lambda,
    )  # fmt: skip
    keep = buf["valid"].reshape(-1)
    batch = {
        "obs": buf["obs"].reshape(t_max * n, -1)[keep],
        "actions": buf["actions"].reshape(t_max * n, -1)[keep],
        "logprobs": buf["logprobs"].reshape(-1)[keep],
        "advantages": adv.reshape(-1)[keep].astype(np.float32),
        "returns": returns.reshape(-1)[keep].astype(np.float32),
    }
    batch = {key: torch.from_numpy(np.ascontiguousarray(v)) for key, v in batch.items()}
    return ppo_update(run.agent, run.optimizer, batch, args, run.rng)


def train(envs, run: Run, args: Args, on_update=None, budget_s: float | None = None) -> None:
    """PPO on the vector env ``envs`` (next-step autoreset) until ``args.total_steps`` env
    steps or ``budget_s`` seconds of training wall time (``run.wall_s`` counts earlier parts
    of a resumed run); ``on_update(run, row)`` is called after every update with its
    curve.csv row."""
    from gymnasium.vector import AutoresetMode

    mode = envs.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    if mode != AutoresetMode.NEXT_STEP:
        raise ValueError(f"the vector env must autoreset on the next step, not {mode}")
    obs, _ = envs.reset(seed=args.seed + run.updates * args.num_envs)
    episodes = {
        "return": np.zeros(args.num_envs),
        "distance": np.zeros(args.num_envs),
        "autoreset": np.zeros(args.num_envs, bool),
        "ended": [],
    }
    while run.global_step < args.total_steps and (budget_s is None or run.wall_s < budget_s):
        t0 = time.perf_counter()
        episodes["ended"] = []
        buf, obs = collect(envs, run, args, obs, episodes)
        stats = learn(run, args, buf, obs)
        run.updates += 1
        run.wall_s += time.perf_counter() - t0
        ended = np.array(episodes["ended"]).reshape(-1, 2)
        row = {
            "env_steps": run.global_step,
            "wall_s": round(run.wall_s, 3),
            "episodes": len(ended),
            "mean_distance_cm": float(ended[:, 0].mean() * 100) if len(ended) else float("nan"),
            "mean_return": float(ended[:, 1].mean()) if len(ended) else float("nan"),
            "policy_std": float(run.agent.log_std.detach().exp().mean()),
            "approx_kl": stats["approx_kl"],
        }
        if on_update is not None:
            on_update(run, row)


def evaluate(args: Args, act, episodes: int, seed: int) -> list[dict]:
    """``episodes`` episodes of the env, episode i reset with seed ``seed + i`` (the scenes of
    one vector env), each run to its end under ``act(obs (N, k)) -> (N, G)``; returns per
    episode its ``distance_cm``, ``return``, ``steps`` and ``terminated`` (fell or out of
    domain)."""
    envs = make_envs(args, episodes)
    obs, _ = envs.reset(seed=seed)
    alive = np.ones(episodes, bool)
    out = [
        {"distance_cm": 0.0, "return": 0.0, "steps": 0, "terminated": False}
        for _ in range(episodes)
    ]
    while alive.any():
        obs, reward, terminated, truncated, info = envs.step(act(obs))
        progress = info["progress"] if "progress" in info else np.zeros(episodes)
        for i in np.flatnonzero(alive):
            out[i]["distance_cm"] += float(progress[i]) * 100
            out[i]["return"] += float(reward[i])
            out[i]["steps"] += 1
            out[i]["terminated"] = bool(terminated[i])
        alive &= ~(terminated | truncated)
    envs.close()
    return out


def policy_actor(run: Run):
    """The deterministic policy: the mean action at the normalised observation, clipped."""

    def act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            mean = run.agent.actor(torch.from_numpy(run.obs_rms.normalize(obs)))
        return np.clip(mean.numpy(), -1.0, 1.0)

    return act


def random_actor(act_size: int, seed: int, low: float = -1.0, high: float = 1.0):
    """Uniformly random actions in [low, high]^G from a generator seeded with ``seed``."""
    rng = np.random.default_rng(seed)
    return lambda obs: rng.uniform(low, high, (len(obs), act_size)).astype(np.float32)


def summarise(args: Args, run: Run, act_size: int) -> dict:
    """The final comparison on the same seeded episodes: the deterministic policy, uniformly
    random actions in the same box, the zero action (standing still) and, with
    ``action_scale`` < 1, random actions over the muscles' whole range (an env of scale 1)."""
    n, seed = args.eval_episodes, args.eval_seed
    results = {
        "policy": evaluate(args, policy_actor(run), n, seed),
        "random": evaluate(args, random_actor(act_size, seed), n, seed),
        "zero": evaluate(args, lambda obs: np.zeros((len(obs), act_size), np.float32), n, seed),
    }
    if args.action_scale < 1:
        full = replace(args, action_scale=1.0)
        results["random_full_range"] = evaluate(full, random_actor(act_size, seed), n, seed)
    summary = {
        "env": args.env,
        "action_scale": args.action_scale,
        "eval_seeds": [seed + i for i in range(n)],
    }
    for name, eps in results.items():
        d = np.array([e["distance_cm"] for e in eps])
        summary[name] = {
            "mean_distance_cm": float(d.mean()),
            "std_distance_cm": float(d.std(ddof=1)) if n > 1 else 0.0,
            "episodes": eps,
        }
    diff = np.array(
        [p["distance_cm"] - r["distance_cm"] for p, r in zip(results["policy"], results["random"])]
    )
    summary["policy_minus_random_cm"] = float(diff.mean())
    summary["policy_beats_random_on"] = int((diff > 0).sum())
    summary["training"] = {
        "env_steps": run.global_step,
        "updates": run.updates,
        "wall_s": run.wall_s,
        "env_steps_per_s": run.global_step / run.wall_s if run.wall_s > 0 else None,
    }
    summary["args"] = asdict(args)
    return summary


def read_curve(path: Path) -> list[dict]:
    """curve.csv's rows as dicts of numbers, the counts as ints (empty when there is no
    file)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return [
            {k: int(v) if k in ("env_steps", "episodes") else float(v) for k, v in row.items()}
            for row in csv.DictReader(f)
        ]


def write_curve(path: Path, rows: list[dict]) -> None:
    """curve.csv with `CURVE_COLUMNS`, written whole and renamed into place."""
    tmp = path.with_suffix(".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CURVE_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)


def plot_curve(rows: list[dict], summary: dict | None, path: Path) -> None:
    """curve.png: the mean distance of the episodes ended in each update against env steps
    and against training minutes, the random baseline of ``summary`` dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = np.array([r["env_steps"] for r in rows])
    minutes = np.array([r["wall_s"] for r in rows]) / 60
    dist = np.array([r["mean_distance_cm"] for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, x, label in (
        (axes[0], steps, "env steps"),
        (axes[1], minutes, "training wall time (min)"),
    ):
        ax.plot(x, dist, ".-", lw=1, ms=3, label="PPO (episodes ended in the update)")
        if summary is not None:
            ax.axhline(
                summary["random"]["mean_distance_cm"],
                ls="--",
                c="gray",
                label="random actions (eval)",
            )
            ax.axhline(
                summary["policy"]["mean_distance_cm"],
                ls=":",
                c="k",
                label="final policy (eval, mean action)",
            )
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("distance walked per episode (cm)")
    axes[0].legend(fontsize=8)
    fig.suptitle(summary["env"] if summary else "")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Train (or resume) and evaluate; returns the exit status (2 for a bad setting)."""
    args = parse_args(argv)
    # The networks are small: a second torch thread only competes with the simulation.
    torch.set_num_threads(1)
    try:
        return _main(args)
    except ValueError as e:
        print(f"ppo_soft_walker.py: error: {e}", file=sys.stderr)
        return 2


def _main(args: Args) -> int:
    check_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt, curve_path = out / "checkpoint.pt", out / "curve.csv"
    state = load_checkpoint(ckpt, args)  # refused before anything is built
    envs = make_envs(args, args.num_envs)
    obs_size = envs.single_observation_space.shape[0]
    act_size = envs.single_action_space.shape[0]
    run = Run(args, obs_size, act_size)
    rows = []
    if state is not None:
        run.load_state_dict(state)
        # A row written after the last checkpoint (an interrupt in between) is dropped: the
        # steps it counts are collected again.
        rows = [r for r in read_curve(curve_path) if r["env_steps"] <= run.global_step]
        print(
            f"resuming {ckpt} at {run.global_step} env steps, update {run.updates}", file=sys.stderr
        )
    bar = None
    if args.progress:
        from tqdm import tqdm

        bar = tqdm(total=args.total_steps, initial=run.global_step, unit="step", dynamic_ncols=True)

    def on_update(run: Run, row: dict) -> None:
        rows.append(row)
        write_curve(curve_path, rows)
        save_checkpoint(run, args, ckpt)
        if bar is not None:
            bar.update(run.global_step - bar.n)
            bar.set_postfix(dist_cm=f"{row['mean_distance_cm']:.1f}", min=f"{run.wall_s / 60:.1f}")

    budget = None if args.minutes is None else 60.0 * args.minutes
    try:
        train(envs, run, args, on_update, budget)
    finally:
        if bar is not None:
            bar.close()
        envs.close()
    t0 = time.perf_counter()
    summary = summarise(args, run, act_size)
    summary["evaluation_wall_s"] = time.perf_counter() - t0
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot_curve(rows, summary, out / "curve.png")
    p, r, z = (summary[k]["mean_distance_cm"] for k in ("policy", "random", "zero"))
    print(
        f"{run.global_step} env steps in {run.wall_s / 60:.1f} min: the policy walks {p:.2f} cm, "
        f"random actions {r:.2f} cm, the zero action {z:.2f} cm (mean of {args.eval_episodes} "
        f"seeded episodes) -> {out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
