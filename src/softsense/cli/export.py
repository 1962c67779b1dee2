"""``softsense export``: a finished run's deployed observer (tau-sensor input) as ONNX."""

from __future__ import annotations

import sys
from pathlib import Path

from .args import check_out_dir


def add_parsers(sub) -> None:
    """Add ``export`` to ``sub``."""
    p = sub.add_parser(
        "export",
        help="export a finished run's deployed observer (ONNX) + its placement",
        description="Export the observer of the finished run folder RUN as it runs on the "
        "robot: it reads the raw readings of the tau placed sensors only (batch, tau, 2 d; "
        "strain diagonal then strain-rate diagonal, sensors in ascending candidate order) and "
        "returns the body state (batch, N_t, 2 d: positions relative to the centre of mass in "
        "m, then velocities relative to its velocity in m/s) and the latent mean. Writes "
        "OUT/observer.onnx, OUT/placement.json and OUT/observer.json (inputs, outputs, units, "
        "sensor indices and rest positions). Needs pip install 'softsense[export]'.",
    )
    p.add_argument("run", help="finished run folder (OUT/runs/<robot>/<method>/tau<N>/seed<S>)")
    p.add_argument("--format", default="onnx", help="export format; only onnx (the default)")
    p.add_argument("--out", default=None, help="output folder (default: RUN/export)")
    p.set_defaults(func=cmd_export)


def cmd_export(args) -> int:
    from ..experiments.export import export

    run = Path(args.run)
    if not run.is_dir():
        raise ValueError(f"run folder {run} does not exist (give OUT/runs/.../seed<S>)")
    out = Path(args.out) if args.out is not None else run / "export"
    check_out_dir(out)
    try:
        info = export(args.run, args.format, out)
    except ImportError as e:  # the optional extra is not installed
        print(f"softsense: export failed: {e}", file=sys.stderr)
        return 1
    readings = info["inputs"][0]
    shapes = ", ".join(f"{o['name']} {o['shape']}" for o in info["outputs"])
    print(
        f"{args.run}: {info['robot']} {info['method']} tau={info['budget']}, sensors "
        f"{readings['sensor_indices']}"
    )
    print(f"  input readings {readings['shape']} -> {shapes} ({info['exporter']} exporter)")
    for name in ("observer.onnx", "placement.json", "observer.json"):
        print(f"wrote {out / name}")
    return 0
