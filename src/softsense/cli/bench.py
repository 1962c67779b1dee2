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
        help="simulator particle-steps per second, and the ratio to a Taichi peer",
        description="Forward and forward+backward particle-steps per second of the MLS-MPM "
        "simulator on a fixed scene, and its ratio to a Taichi peer when Taichi is installed "
        "(pip install 'softsense[bench]'). Scenes: 'block' (default; 2D: 128^2 grid, 6,400 "
        "particles; 3D: 64^3 grid, 29,791 particles; the peer is softsense's equations written "
        "in Taichi) and 'walker' (DiffTaichi's walker: a 0.3 x 0.1 body on four 0.05 x 0.1 "
        "legs, 2,976 particles, 128^2 grid, 1,023 steps, 2D only; the peer is written the way "
        "DiffTaichi's diffmpm.py is, a state per step and ti.ad.Tape, at DiffTaichi's own "
        "constants). Compilation is excluded from the timing. The ratio: after both are "
        "compiled and warmed up, ours and the peer are timed alternately (ours, peer, ours, "
        "peer, ...) for --pairs pairs of forward runs, then --pairs pairs of forward+backward "
        "runs; the ratio ours/peer of each pair is reported, with the median and the range.",
    )
    s.add_argument(
        "--scene",
        choices=("block", "walker"),
        default="block",
        help="block (default) or walker (DiffTaichi's walker, 2D)",
    )
    s.add_argument("--dim", type=int, choices=(2, 3), default=2, help="block scene only")
    s.add_argument(
        "--steps",
        type=int_in(1, MAX_STEPS),
        default=None,
        help="forward steps timed (default: block 200, walker 1023)",
    )
    s.add_argument(
        "--backward-steps",
        type=int_in(1, MAX_STEPS),
        default=None,
        help="steps differentiated (default: block 100; walker: all of --steps, as DiffTaichi)",
    )
    s.add_argument(
        "--repeats",
        type=int_in(1, 1000),
        default=5,
        help="timed repeats of ours alone (best is kept)",
    )
    s.add_argument(
        "--pairs",
        type=int_in(1, 1000),
        default=5,
        help="alternating ours/peer pairs timed for each of forward and forward+backward "
        "(default 5)",
    )
    s.add_argument("--no-peer", action="store_true", help="skip the Taichi peer")
    s.add_argument("--device", default=None)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_bench_sim)


def _ratio_line(r: dict, kind: str) -> str:
    lo, hi = r[f"{kind}_ratio_range"]
    return f"{r[f'{kind}_ratio_vs_peer']:.2f}x (range {lo:.2f}-{hi:.2f} over {r['pairs']} pairs)"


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
        scene=args.scene,
        pairs=args.pairs,
    )
    ratio = ""
    if "forward_ratio_vs_peer" in r:
        ratio = (
            f"ours / peer (median of alternating pairs): forward {_ratio_line(r, 'forward')}, "
            f"forward+backward {_ratio_line(r, 'backward')}"
        )
    if args.json:
        print(json.dumps(r, indent=2))
        if ratio:
            print(ratio, file=sys.stderr)
        return 0
    print(
        f"{r['scene']} {r['dim']}D, {r['particles']} particles, grid {r['grid']}, "
        f"{r['steps']} steps, device {r['device']}"
    )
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
            f"forward+backward {r['peer_backward_pps']:.3e} (medians over the pairs)"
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
