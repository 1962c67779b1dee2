"""The ``softsense`` command line.

Subcommands:
  demo        simulate the small actuated crawler and write a GIF plus a JSON summary
  bench sim   simulator throughput (particle-steps/s), forward and forward+backward
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _add_demo(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="simulate a small actuated soft robot and write a GIF + summary",
        description="Simulate the 2D crawler under a periodic actuation (2 s of simulated time "
        "by default) and write OUT/demo.gif and OUT/summary.json.",
    )
    p.add_argument("--out", default="demo-output", help="output folder (default: %(default)s)")
    p.add_argument("--seconds", type=float, default=2.0, help="simulated time in s")
    p.add_argument("--res", type=int, default=128, help="grid nodes per axis")
    p.add_argument("--fps", type=int, default=25, help="video frames per simulated second")
    p.add_argument("--device", default=None, help="warp device (default: cuda if present)")
    p.set_defaults(func=cmd_demo)


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="speed benchmarks", description="Speed benchmarks.")
    bsub = p.add_subparsers(dest="bench_cmd", required=True, metavar="{sim}")
    s = bsub.add_parser(
        "sim",
        help="simulator particle-steps per second",
        description="Forward and forward+backward particle-steps per second of the MLS-MPM "
        "simulator on a fixed scene (2D: 128^2 grid, 6,400 particles; 3D: 64^3 grid, "
        "29,791 particles), with the Taichi peer side by side when installed "
        "(pip install 'softsense[bench]'). Compilation is excluded from the timing.",
    )
    s.add_argument("--dim", type=int, choices=(2, 3), default=2)
    s.add_argument("--steps", type=int, default=200, help="forward steps timed")
    s.add_argument("--backward-steps", type=int, default=100, help="steps differentiated")
    s.add_argument("--repeats", type=int, default=5, help="timed repeats (best is kept)")
    s.add_argument("--no-peer", action="store_true", help="skip the Taichi peer")
    s.add_argument("--device", default=None)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_bench_sim)


def cmd_bench_sim(args) -> int:
    from .bench.sim_bench import run_sim_benchmark

    r = run_sim_benchmark(
        dim=args.dim,
        steps=args.steps,
        backward_steps=args.backward_steps,
        repeats=args.repeats,
        peer=not args.no_peer,
        device=args.device,
    )
    ratio = ""
    if "forward_ratio_vs_peer" in r:
        ratio = (
            f"ours / peer: forward {r['forward_ratio_vs_peer']:.2f}x, "
            f"forward+backward {r.get('backward_ratio_vs_peer', float('nan')):.2f}x"
        )
    if args.json:
        print(json.dumps(r, indent=2))
        if ratio:
            print(ratio, file=sys.stderr)
        return 0
    print(f"{r['dim']}D, {r['particles']} particles, grid {r['grid']}, device {r['device']}")
    print(f"  forward            {r['forward_pps']:.3e} particle-steps/s")
    print(
        f"  forward+backward   {r['backward_pps']:.3e} (checkpoint every {r['checkpoint_every']})"
    )
    print(
        f"  10 segments        {r['backward_checkpointed_pps']:.3e} "
        f"(checkpoint every {r['backward_checkpointed_every']})"
    )
    if "peer_forward_pps" in r:
        print(
            f"  peer {r['peer']}: forward {r['peer_forward_pps']:.3e}, "
            f"forward+backward {r['peer_backward_pps']:.3e}"
        )
        print("  " + ratio)
    else:
        print(f"  peer: {r['peer']}" if "peer" in r else "  peer: skipped")
    print(f"  peak RSS {r['peak_rss_mib']:.0f} MiB")
    return 0


def cmd_demo(args) -> int:
    import numpy as np
    from tqdm import tqdm

    from .robots import crawler2d, periodic_actuation
    from .sim import as_actuation, rollout
    from .viz.frames import label_colors, render_frame, write_video

    model, state = crawler2d(res=args.res).finalize(device=args.device)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    steps = int(round(args.seconds / model.dt))
    every = max(1, int(round(1.0 / (args.fps * model.dt))))
    act = as_actuation(model, periodic_actuation(steps, model.dt, model.num_groups))
    colors = label_colors(model.group.numpy())
    x0 = state.x.numpy()
    frames = [render_frame(x0, colors, model.domain_size, ground=model.ground_height)]
    bar = tqdm(total=steps, desc="simulating crawler2d", unit="step", file=sys.stderr)
    max_strain = [0.0]

    def on_step(s):
        bar.update(1)
        if s.step % every == 0:
            frames.append(
                render_frame(s.x.numpy(), colors, model.domain_size, ground=model.ground_height)
            )
            F = s.F.numpy()
            strain = 0.5 * (np.einsum("pki,pkj->pij", F, F) - np.eye(model.dim))
            max_strain[0] = max(max_strain[0], float(np.abs(strain).max()))

    t0 = time.perf_counter()
    final = rollout(model, state, act, callback=on_step)
    wall = time.perf_counter() - t0
    bar.close()
    gif = write_video(out / "demo.gif", frames, fps=args.fps)
    x1 = final.x.numpy()
    summary = {
        "robot": "crawler2d",
        "particles": model.num_particles,
        "actuator_groups": model.num_groups,
        "grid": [model.res] * model.dim,
        "dt_s": model.dt,
        "steps": steps,
        "simulated_s": steps * model.dt,
        "distance_travelled_m": float(x1[:, 0].mean() - x0[:, 0].mean()),
        "max_abs_green_strain": max_strain[0],
        "wall_time_s": wall,
        "particle_steps_per_s": model.num_particles * steps / wall,
        "device": str(model.device),
        "video": str(gif),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    print(f"wrote {gif} and {out / 'summary.json'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="softsense",
        description="softsense: where to put tau strain sensors on a soft robot, and the model "
        "that reads them. Differentiable MLS-MPM simulation (Warp) + learning (PyTorch).",
    )
    parser.add_argument("--version", action="version", version=f"softsense {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_demo(sub)
    _add_bench(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING  # no per-module load messages
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as e:  # bad input: say what was wrong, no traceback
        print(f"softsense: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
