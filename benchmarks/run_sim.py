"""Run the simulator benchmark for 2D and 3D and save the JSON next to this file.

Usage: python benchmarks/run_sim.py [--no-peer]
Writes benchmarks/results/sim-<dim>d-<date>.json; copy the figures into docs/benchmarks.md
together with the machine they were measured on. Equivalent to `softsense bench sim --json`.
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path

import warp as wp

from softsense.bench.sim_bench import run_sim_benchmark


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-peer", action="store_true", help="skip the Taichi peer")
    parser.add_argument("--dims", type=int, nargs="+", default=[2, 3], choices=(2, 3))
    args = parser.parse_args()
    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    out_dir = Path(__file__).resolve().parent / "results"
    out_dir.mkdir(exist_ok=True)
    today = datetime.date.today().isoformat()
    for dim in args.dims:
        result = run_sim_benchmark(dim=dim, repeats=5, peer=not args.no_peer)
        path = out_dir / f"sim-{dim}d-{today}.json"
        path.write_text(json.dumps(result, indent=2))
        ratio = result.get("forward_ratio_vs_peer")
        print(
            f"{dim}D: forward {result['forward_pps']:.3e}, forward+backward "
            f"{result['backward_pps']:.3e} particle-steps/s"
            + (f", ours/peer forward {ratio:.2f}x" if ratio else "")
            + f" -> {path.name}"
        )


if __name__ == "__main__":
    main()
