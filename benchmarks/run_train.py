"""Run the training benchmark for 2D and 3D and save the JSON next to this file.

Usage: python benchmarks/run_train.py
Writes benchmarks/results/train-<dim>d-<date>.json; copy the figures into docs/benchmarks.md
together with the machine they were measured on. Equivalent to `softsense bench train --json`.
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path

from softsense.bench.train_bench import run_train_benchmark


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dims", type=int, nargs="+", default=[2, 3], choices=(2, 3))
    args = parser.parse_args()
    out_dir = Path(__file__).resolve().parent / "results"
    out_dir.mkdir(exist_ok=True)
    today = datetime.date.today().isoformat()
    for dim in args.dims:
        r = run_train_benchmark(dim=dim)
        path = out_dir / f"train-{dim}d-{today}.json"
        path.write_text(json.dumps(r, indent=2))
        print(
            f"{dim}D: training {r['train_frames_per_s_sparsify']:.0f} frames/s (sparsifying), "
            f"{r['train_frames_per_s_fixed']:.0f} (tau = {r['budget']}); observer "
            f"{r['observer_latency_ms_median']:.3f} ms median -> {path.name}"
        )


if __name__ == "__main__":
    main()
