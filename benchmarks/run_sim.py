"""Run the simulator benchmark (block 2D and 3D, DiffTaichi walker) and save the JSON here.

Usage: python benchmarks/run_sim.py [--no-peer] [--dims 2 3] [--scenes block walker] [--pairs 5]
Writes benchmarks/results/sim-<scene>-<dim>d-<date>.json; copy the figures into
docs/benchmarks.md together with the machine they were measured on. Equivalent to
`softsense bench sim --scene <scene> --dim <dim> --pairs <pairs> --json`: the ratio to the
Taichi peer is the median of alternating pairs (ours, peer, ours, peer, ...), with its range.
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path

import warp as wp

from softsense.bench.sim_bench import run_sim_benchmark


def _ratio(result: dict, kind: str) -> str:
    if f"{kind}_ratio_vs_peer" not in result:
        return ""
    lo, hi = result[f"{kind}_ratio_range"]
    return f", ours/peer {kind} {result[f'{kind}_ratio_vs_peer']:.2f}x ({lo:.2f}-{hi:.2f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-peer", action="store_true", help="skip the Taichi peer")
    parser.add_argument("--dims", type=int, nargs="+", default=[2, 3], choices=(2, 3))
    parser.add_argument(
        "--scenes", nargs="+", default=["block", "walker"], choices=("block", "walker")
    )
    parser.add_argument("--pairs", type=int, default=5, help="alternating ours/peer pairs")
    args = parser.parse_args()
    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    out_dir = Path(__file__).resolve().parent / "results"
    out_dir.mkdir(exist_ok=True)
    today = datetime.date.today().isoformat()
    runs = [(s, d) for s in args.scenes for d in (args.dims if s == "block" else [2])]
    for scene, dim in runs:
        result = run_sim_benchmark(
            dim=dim, repeats=5, peer=not args.no_peer, scene=scene, pairs=args.pairs
        )
        path = out_dir / f"sim-{scene}-{dim}d-{today}.json"
        path.write_text(json.dumps(result, indent=2))
        print(
            f"{scene} {dim}D: forward {result['forward_pps']:.3e}, forward+backward "
            f"{result['backward_pps']:.3e} particle-steps/s"
            + _ratio(result, "forward")
            + _ratio(result, "backward")
            + f" -> {path.name}"
        )


if __name__ == "__main__":
    main()
