"""The soft-walker environment in the loop: the deployed observer's latency per control step,
and the vector env's throughput (issue 20, items 3 and 4).

Usage: python benchmarks/bench_env.py [--observer OUT/observer.onnx --placement place.json]
       [--steps 40] [--vector 1 4 8] [--device cpu]

1. **Latency per control step** of ``softsense/SoftWalker-v0`` (biped2d) with
   ``observation="latent"``: every `SoftWalkerEnv.step` holds the action for one control
   interval (158 simulation steps of biped2d at 0.03 s), reads the tau sensors and runs the
   ONNX observer of ``softsense export`` on the readings with ONNX Runtime. Timed inside the
   loop, per control step: (i) the ONNX inference, (ii) the sensor reading (the Warp kernel and
   the copy to the host), (iii) the simulation of the interval, and the whole env step; medians
   over ``--steps`` control steps with their min and max, after 3 untimed steps.
   Without ``--observer`` the benchmark makes one: a freshly initialised (untrained)
   `ProprioceptionVAE` of the paper's layers over the env's default tau = 20 sensors, written as
   a run folder and exported by `softsense.experiments.export.export_onnx` (the code of
   ``softsense export``: both outputs, ``state`` and ``latent``, normalisation inside). Its
   weights are random, so its latency is a trained one's (the same graph) but not its latent.
   ``--observer`` takes an ``observer.onnx`` instead, with ``--placement`` the
   ``placement.json`` of ``softsense place`` that names its sensors' particles.
2. **Throughput** of ``gymnasium.make_vec("softsense/SoftWalker-v0", num_envs=N)`` (readings
   observation) for each N of ``--vector``: env steps per second (N per vector step), median
   of 3 repeats of ``--vector-steps`` steps with min and max.

Actions are uniform in [-0.5, 0.5] (seeded; half range, so the biped does not tip over and
every step is a walking step). Writes benchmarks/results/env-<date>.json with the machine,
the versions and the load average; copy the figures into docs/benchmarks.md with the machine.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

#: Untimed control steps before timing (Warp's first launches, ONNX Runtime's first run).
WARMUP = 3
#: What the random actions span (half the range: no falls).
ACTION_RANGE = 0.5


def fresh_observer(folder: Path, sensors: np.ndarray, rest: np.ndarray, robot: str) -> Path:
    """Export a freshly initialised proprioception observer over ``sensors`` with the code of
    ``softsense export``; returns the ``observer.onnx`` path.

    The run folder written for it holds what a finished proprioception run holds for the
    exporter (model.pt/model.json, placement.json, normalization.npz, done) with the tau
    sensors as its candidates and all of them placed (deployment reads the placed rows only,
    so the graph is a larger run's); 400 reconstruction targets, the paper's layers.

    Args:
        folder: where the run and the export go.
        sensors: (tau,) particle indices, in the env's order.
        rest: (tau, d) their rest positions (m).
        robot: the robot's name (recorded in the placement).
    """
    import torch

    from softsense.experiments.export import export_onnx
    from softsense.models import ProprioceptionVAE
    from softsense.placement import Placement
    from softsense.sensing.normalize import scaled_rest

    tau, d = rest.shape
    run = folder / "run"
    run.mkdir(parents=True)
    torch.manual_seed(0)
    model = ProprioceptionVAE(num_candidates=tau, num_targets=400, dim=d)
    model.select.fix(torch.ones(tau))
    torch.save(model.state_dict(), run / "model.pt")
    spec = {"task": "proprioception", "num_candidates": tau, "num_targets": 400, "dim": d}
    (run / "model.json").write_text(json.dumps({**spec, "latent": model.latent}))
    Placement(list(range(tau)), tau, "manual", robot, rest.tolist()).save(run / "placement.json")
    # Strain ~1e-2, strain rate ~1/s: the scales of biped2d's readings while it walks.
    std = np.array([1e-2] * d + [1.0] * d)
    np.savez(
        run / "normalization.npz",
        reading_mean=np.zeros(2 * d),
        reading_std=std,
        target_mean=np.zeros(2 * d),
        target_std=np.ones(2 * d),
        rest_scaled=scaled_rest(rest),
    )
    (run / "done").write_text("")
    export_onnx(run, folder / "observer")
    return folder / "observer" / "observer.onnx"


class Timed:
    """Wrap ``fn`` so each call's wall time (s) is appended to ``times`` while ``on``; with
    ``sync`` Warp is synchronised first (a CUDA launch returns before it finishes)."""

    def __init__(self, fn, sync: bool = False) -> None:
        self.fn, self.sync, self.times, self.on = fn, sync, [], False

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        out = self.fn(*args, **kwargs)
        if self.sync:
            import warp as wp

            wp.synchronize()
        if self.on:
            self.times.append(time.perf_counter() - t0)
        return out


def _stats_ms(times: list[float]) -> dict:
    t = 1e3 * np.asarray(times)
    return {"median": float(np.median(t)), "min": float(t.min()), "max": float(t.max())}


def latency(observer: str | None, placement: str | None, steps: int, device: str | None) -> dict:
    """Per control step: ONNX inference, sensor reading, simulation, whole env step (ms)."""
    from softsense.envs import SoftWalkerEnv

    with tempfile.TemporaryDirectory() as tmp:
        source = observer
        if observer is None:
            probe = SoftWalkerEnv("biped2d", device=device)
            sensors = probe.sensors
            rest = probe.core.scenes.rest[sensors]
            observer = str(fresh_observer(Path(tmp), sensors, rest, "biped2d"))
            source = "fresh (untrained) ProprioceptionVAE, exported by export_onnx"
        kwargs = {"placement": placement} if placement else {}
        env = SoftWalkerEnv(
            "biped2d", observation="latent", observer=observer, device=device, **kwargs
        )
        core = env.core
        parts = {
            "onnx": Timed(core.observer),
            "sensor_read": Timed(core.reader.read),
            "simulation": Timed(core.scenes.advance, sync=True),
        }
        core.observer, core.reader.read, core.scenes.advance = (
            parts["onnx"],
            parts["sensor_read"],
            parts["simulation"],
        )
        rng = np.random.default_rng(0)
        env.reset(seed=0)
        whole, resets = [], 0
        for k in range(WARMUP + steps):
            action = rng.uniform(-ACTION_RANGE, ACTION_RANGE, env.action_space.shape)
            timing = k >= WARMUP
            for p in parts.values():
                p.on = timing
            t0 = time.perf_counter()
            _, _, terminated, _, _ = env.step(action)
            if timing:
                whole.append(time.perf_counter() - t0)
            for p in parts.values():
                p.on = False
            if terminated:  # not expected at half range; a reset is not a control step
                env.reset()
                resets += 1
        latent = int(env.observation_space.shape[0])
    for name, p in parts.items():  # each part runs once per env step, or the wrap missed it
        if len(p.times) != steps:
            raise RuntimeError(f"{name} ran {len(p.times)} times in {steps} control steps")
    result = {name: _stats_ms(p.times) for name, p in parts.items()}
    result["env_step"] = _stats_ms(whole)
    return {
        "latency_ms": result,
        "observer": {"source": source, "latent": latent, "tau": len(env.sensors)},
        "timed_steps": steps,
        "resets": resets,
        "sim_steps_per_control_step": core.steps_per_action,
        "control_dt_s": core.control_dt,
        "sim_dt_s": float(core.scenes.model.dt),
        "particles": int(core.scenes.P),
        "grid": [int(r) for r in np.atleast_1d(core.scenes.model.res)],
        "device": str(core.scenes.model.device),
    }


def throughput(sizes: list[int], steps: int, device: str | None, repeats: int = 3) -> list[dict]:
    """Env steps per second of the vector env for each N of ``sizes``."""
    import gymnasium as gym

    import softsense.envs  # noqa: F401  (registers the ids)

    out = []
    for n in sizes:
        envs = gym.make_vec("softsense/SoftWalker-v0", num_envs=n, device=device)
        rng = np.random.default_rng(0)
        envs.reset(seed=0)
        shape = envs.action_space.shape
        # Drawn before timing: the timed loop holds the env steps alone.
        actions = rng.uniform(-ACTION_RANGE, ACTION_RANGE, (2 + repeats * steps, *shape))
        for a in actions[:2]:
            envs.step(a)
        rates = []
        for r in range(repeats):
            part = actions[2 + r * steps : 2 + (r + 1) * steps]
            t0 = time.perf_counter()
            for a in part:
                envs.step(a)
            rates.append(n * steps / (time.perf_counter() - t0))
        out.append(
            {
                "num_envs": n,
                "env_steps_per_s": {
                    "median": float(np.median(rates)),
                    "min": float(min(rates)),
                    "max": float(max(rates)),
                },
                "steps_per_repeat": steps,
            }
        )
        envs.close()
    return out


def _versions() -> dict:
    import gymnasium
    import onnxruntime

    from softsense.bench.sim_bench import versions

    return {
        **versions(),
        "gymnasium": gymnasium.__version__,
        "onnxruntime": onnxruntime.__version__,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--observer", help="an observer.onnx (default: export a fresh one)")
    parser.add_argument("--placement", help="placement.json of softsense place (its sensors)")
    parser.add_argument("--steps", type=int, default=40, help="timed control steps")
    parser.add_argument("--vector", type=int, nargs="*", default=[1, 4, 8], help="N to time")
    parser.add_argument("--vector-steps", type=int, default=8, help="vector steps per repeat")
    parser.add_argument("--device", default="cpu", help="Warp device (cpu, cuda:0)")
    parser.add_argument("--out", help="JSON path (default: benchmarks/results/env-<date>.json)")
    args = parser.parse_args()
    import warp as wp

    from softsense.bench.sim_bench import machine_info

    wp.config.quiet = True
    load_before = os.getloadavg()
    result = {"benchmark": "env", "robot": "biped2d", "env": "softsense/SoftWalker-v0"}
    result.update(latency(args.observer, args.placement, args.steps, args.device))
    result["vector"] = throughput(args.vector, args.vector_steps, args.device)
    result["machine"] = machine_info()
    result["versions"] = _versions()
    result["load_average_1min"] = {"before": load_before[0], "after": os.getloadavg()[0]}
    result["date"] = datetime.date.today().isoformat()
    path = Path(args.out) if args.out else None
    if path is None:
        out_dir = Path(__file__).resolve().parent / "results"
        out_dir.mkdir(exist_ok=True)
        path = out_dir / f"env-{result['date']}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    lat = result["latency_ms"]
    print(
        "per control step (median ms): onnx {:.3f}, sensor read {:.3f}, simulation {:.1f}, "
        "env step {:.1f}".format(
            lat["onnx"]["median"],
            lat["sensor_read"]["median"],
            lat["simulation"]["median"],
            lat["env_step"]["median"],
        )
    )
    for v in result["vector"]:
        print(f"N = {v['num_envs']}: {v['env_steps_per_s']['median']:.1f} env steps/s")
    print(f"-> {path}")


if __name__ == "__main__":
    main()
