"""Interleaved before/after training throughput of the PSFE (issue 19, item 6).

Usage: python benchmarks/compare_train.py [--old-rev REV | --old-file PATH] [--pairs 5]

"Before" is ``PSFE.forward`` of ``src/softsense/models/psfe.py`` at git revision ``--old-rev``
(default: the last revision before the fused masked pooling) or of the file ``--old-file``;
"after" is the installed one. Both sides train their own copy of the same model (same weights,
same seeded generator, their own Adam) at the sizes of ``softsense bench train`` (400
candidates = targets, minibatch 32, one torch thread), in alternating blocks ``old, new, new,
old, old, new, ...`` (a pair is one block of each) after a warm-up of both, so the two sides
share the machine's load and neither always runs after the other. Printed and
written as JSON (``--json``): frames/s of each block (wall clock and process CPU time), the
median of the per-pair ratios new / old and their range, with the machine and versions.

``--init-logits`` sets the selection logits at the start: 3 (theta = 0.95, what the bench
measures: almost every candidate is on in a sample) and 0 (theta = 0.5: half of them, as later
in Algorithm 1's phase 1).
"""

from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import torch

from softsense import __version__
from softsense.models import ProprioceptionVAE, drawing_from, proprioception_loss, seeded
from softsense.placement.learned import share_generator

#: The last revision of psfe.py before the fused masked pooling (issue 19, item 6).
OLD_REV = "c5fd87c3b1bcc838df5df02790734974301472fb"
ROOT = Path(__file__).resolve().parent.parent


def load_old_forward(rev: str, file: str | None):
    """``PSFE.forward`` of the old psfe.py (from ``file``, else ``git show rev:...``)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(file) if file else Path(tmp) / "old_psfe.py"
        if not file:
            src = subprocess.run(
                ["git", "show", f"{rev}:src/softsense/models/psfe.py"],
                cwd=ROOT,
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            path.write_text(src)
        spec = importlib.util.spec_from_file_location("old_psfe", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    return module.PSFE.forward


class Side:
    """One side of the comparison: a model, its Adam and its generator."""

    def __init__(self, model: ProprioceptionVAE, forward, points, targets) -> None:
        self.model = model
        if forward is not None:
            model.psfe.forward = types.MethodType(forward, model.psfe)
        self.gen = seeded(1)
        share_generator(model, self.gen)
        self.opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        self.points, self.targets = points, targets
        model.train()

    def block(self, steps: int) -> tuple[float, float]:
        """Train ``steps`` steps; (frames/s of wall time, frames/s of process CPU time)."""
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            self.opt.zero_grad()
            proprioception_loss(self.model, self.points, self.targets)[0].backward()
            self.opt.step()
        frames = steps * len(self.points)
        return frames / (time.perf_counter() - t0), frames / (time.process_time() - c0)


def compare(old_forward, dim: int, init_logit: float, pairs: int, steps: int) -> dict:
    """Alternate old and new blocks; the per-block frames/s and the ratios new / old."""
    gen = seeded(0)
    with drawing_from(gen):
        model = ProprioceptionVAE(400, 400, dim, init_logit=init_logit)
    points = torch.randn(32, 400, 3 * dim, generator=gen)
    targets = torch.randn(32, 400, 2 * dim, generator=gen)
    old = Side(copy.deepcopy(model), old_forward, points, targets)
    new = Side(model, None, points, targets)
    old.block(3)  # warm-up of both (allocator, first-call overheads)
    new.block(3)
    blocks = {"old": [], "new": []}
    for i in range(pairs):  # old new, new old, ...: neither side always follows the other
        for name in ("old", "new") if i % 2 == 0 else ("new", "old"):
            blocks[name].append((old if name == "old" else new).block(steps))
    out = {
        "dim": dim,
        "init_logit": init_logit,
        "theta": float(torch.sigmoid(torch.tensor(init_logit))),
    }
    for k, clock in enumerate(("wall", "cpu")):
        o = [b[k] for b in blocks["old"]]
        n = [b[k] for b in blocks["new"]]
        ratios = [b / a for a, b in zip(o, n)]
        out[clock] = {
            "old_frames_per_s": o,
            "new_frames_per_s": n,
            "old_median": statistics.median(o),
            "new_median": statistics.median(n),
            "ratio_median": statistics.median(ratios),
            "ratio_min": min(ratios),
            "ratio_max": max(ratios),
        }
    return out


def _cpu_model() -> str:
    """The CPU's model name (Linux), else ''."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old-rev", default=OLD_REV)
    parser.add_argument("--old-file", default=None)
    parser.add_argument("--dims", type=int, nargs="+", default=[2, 3], choices=(2, 3))
    parser.add_argument("--init-logits", type=float, nargs="+", default=[3.0, 0.0])
    parser.add_argument("--pairs", type=int, default=5)
    parser.add_argument("--steps", type=int, default=15, help="training steps per block")
    parser.add_argument("--json", default=None, help="write the results to this file")
    args = parser.parse_args()
    if args.pairs < 1 or args.steps < 1:
        raise SystemExit("compare_train: --pairs and --steps must be >= 1")
    torch.set_num_threads(1)
    old_forward = load_old_forward(args.old_rev, args.old_file)
    runs = []
    for dim in args.dims:
        for logit in args.init_logits:
            r = compare(old_forward, dim, logit, args.pairs, args.steps)
            runs.append(r)
            for clock in ("wall", "cpu"):
                c = r[clock]
                print(
                    f"{dim}D theta={r['theta']:.2f} {clock:4s}: old {c['old_median']:6.0f} "
                    f"new {c['new_median']:6.0f} frames/s, new/old {c['ratio_median']:.3f} "
                    f"({c['ratio_min']:.3f}-{c['ratio_max']:.3f}, {args.pairs} pairs)"
                )
    result = {
        "runs": runs,
        "old": args.old_file or args.old_rev,
        "pairs": args.pairs,
        "steps_per_block": args.steps,
        "threads": torch.get_num_threads(),
        "softsense": __version__,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "machine": platform.processor() or platform.machine(),
        "cpu": _cpu_model(),
        "argv": sys.argv[1:],
    }
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
