"""``softsense bench sim`` and ``softsense bench train``: simulator and training throughput."""

from __future__ import annotations

import json
import sys

from .args import MAX_STEPS, check_device, int_in


def add_parsers(sub) -> None:
    """Add ``bench`` with its ``train`` and ``sim`` subcommands to ``sub``."""
    p = sub.add_parser("bench", help="speed benchmarks", description="Speed benchmarks.")
    bsub = p.add_subparsers(dest="bench_cmd", required=True, metavar="{sim,train}")
    t = bsub.add_parser(
        "train",
        help="proprioception training frames/s and observer latency",
        description="Training throughput (frames/s, one CPU thread, minibatch 32, 400 "
        "candidates) of the proprioception model while Algorithm 1 sparsifies and with a "
        "fixed placement, and the latency of the deployed tau-sensor observer per frame.",
    )
    t.add_argument("--dim", type=int, choices=(2, 3), default=2)
    t.add_argument("--budget", type=int_in(1, 400), default=5, help="tau of the deployed observer")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    t.set_defaults(func=cmd_bench_train)
    s = bsub.add_parser(
        "sim",
        help="simulator particle-steps per second",
        description="Forward and forward+backward particle-steps per second of the MLS-MPM "
        "simulator on a fixed scene (2D: 128^2 grid, 6,400 particles; 3D: 64^3 grid, "
        "29,791 particles), with the Taichi peer side by side when installed "
        "(pip install 'softsense[bench]'). Compilation is excluded from the timing.",
    )
    s.add_argument("--dim", type=int, choices=(2, 3), default=2)
    s.add_argument("--steps", type=int_in(1, MAX_STEPS), default=200, help="forward steps timed")
    s.add_argument(
        "--backward-steps", type=int_in(1, MAX_STEPS), default=100, help="steps differentiated"
    )
    s.add_argument(
        "--repeats", type=int_in(1, 1000), default=5, help="timed repeats (best is kept)"
    )
    s.add_argument("--no-peer", action="store_true", help="skip the Taichi peer")
    s.add_argument("--device", default=None)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_bench_sim)


def cmd_bench_sim(args) -> int:
    check_device(args.device)
    from ..bench.sim_bench import run_sim_benchmark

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


def cmd_bench_train(args) -> int:
    from ..bench.train_bench import run_train_benchmark

    r = run_train_benchmark(dim=args.dim, budget=args.budget)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"{r['dim']}D proprioception, {r['candidates']} candidates, batch {r['batch']}, 1 thread")
    print(
        f"  training, sparsifying (all candidates)  {r['train_frames_per_s_sparsify']:.0f} frames/s"
    )
    print(
        f"  training, fixed tau = {r['budget']}                {r['train_frames_per_s_fixed']:.0f} frames/s"
    )
    print(
        f"  deployed observer, one frame            {r['observer_latency_ms_median']:.3f} ms "
        f"median, {r['observer_latency_ms_p99']:.3f} ms p99"
    )
    return 0
