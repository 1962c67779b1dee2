"""``softsense experiment`` (a grid of runs) and ``softsense report`` (its tables and figures)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .args import METHOD_NAMES, NONNEG, POSITIVE, WORKERS, check_out_dir, float_in


def add_parsers(sub) -> None:
    """Add ``experiment`` and ``report`` to ``sub``."""
    p = sub.add_parser(
        "experiment",
        help="run an experiment grid (tasks x robots x budgets x methods x seeds)",
        description="For every problem (proprioception on each of --robots, or a tactile "
        "task on gripper2d): generate (or reuse) its dataset, then train the task's network "
        "on every placement method x budget x seed (and the full sensor set once per seed as "
        "the reference), writing one folder per run under OUT/runs. "
        "Finished runs are skipped and unfinished ones resume, so rerunning the same command "
        "after an interruption continues the grid. Ends by writing OUT/report.md and "
        "printing the Table I-style table.",
    )
    p.add_argument("--robots", nargs="+", default=["elephant2d"], help="library robots")
    p.add_argument("--budgets", nargs="+", type=POSITIVE, default=[4, 5, 6], help="tau values")
    p.add_argument(
        "--methods",
        nargs="+",
        default=["learned", "random", "qr", "variance", "farthest_point", "full"],
        help=f"placement methods, of: {', '.join(METHOD_NAMES)}",
    )
    p.add_argument("--seeds", type=POSITIVE, default=5, help="seeds 0..N-1 per cell")
    p.add_argument(
        "--profile", default="quick", help="motion dataset profile (smoke, quick, paper)"
    )
    p.add_argument("--out", default="experiment", help="output folder (default: %(default)s)")
    p.add_argument("--data-dir", default=None, help="where datasets live (default: OUT/data)")
    p.add_argument(
        "--manual-dir", default=None, help="folder of <robot>-tau<N>.json human placements"
    )
    p.add_argument("--workers", type=WORKERS, default=None, help="processes (default: CPU cores)")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help="run on Ray: address/auto/local")
    p.add_argument(
        "--tasks",
        nargs="+",
        default=["proprioception"],
        help="proprioception (on --robots), grasp-shape, grasp-stiffness (on gripper2d)",
    )
    p.add_argument(
        "--epochs",
        type=NONNEG,
        default=None,
        help="fine-tuning epochs once the learned placement is fixed (task default); every "
        "fixed placement trains warmup + max-sparsify + this many, a learned run's most",
    )
    p.add_argument("--max-sparsify-epochs", type=NONNEG, default=None, help="(task default)")
    p.add_argument("--warmup-epochs", type=NONNEG, default=10)
    p.add_argument(
        "--w-s", type=float_in(0.0), default=None, help="sparsity weight w_s (task default)"
    )
    p.add_argument(
        "--estimator", default="straight_through", help="paper, straight_through, concrete"
    )
    p.add_argument(
        "--rounding",
        default="greedy",
        choices=["greedy", "theta"],
        help="how Algorithm 1 completes a rounding with fewer than tau sensors: greedy (each "
        "added sensor is the one the phase-1 network reads best, scored on training data) "
        "or theta (the most probable); default: %(default)s",
    )
    p.add_argument(
        "--noise",
        type=float_in(0.0),
        default=0.0,
        help="Gaussian read noise, fraction of each channel's std (paper Table IV: 0.01)",
    )
    p.add_argument(
        "--frame-stride",
        type=POSITIVE,
        default=1,
        help="tactile tasks: the LSTM reads every k-th frame of a grasp, the last included "
        "(default %(default)s: all; a learned run's phase 1 costs k times less)",
    )
    p.add_argument(
        "--reading-scale",
        default=None,
        choices=["channel", "sensor"],
        help="standardise the readings per channel over all sensors, or each sensor on its "
        "own (task default: channel for proprioception, sensor for the tactile tasks; "
        "sensor is tactile-only)",
    )
    p.add_argument("--no-report", action="store_true", help="skip writing the report")
    p.set_defaults(func=cmd_experiment)
    r = sub.add_parser(
        "report",
        help="write report.md / report.html of an experiment folder (or one run folder)",
        description="Tables (Table I / III style), paired t-tests, gap closed, convergence "
        "curves, theta evolution, placements, sensor contributions and latent traversals of "
        "every finished run under DIR, written to DIR/report.md and DIR/report.html. Runs "
        "whose files cannot be read are listed in the report's 'Skipped runs' section.",
    )
    r.add_argument(
        "dir",
        help="experiment folder (softsense experiment --out), its runs/ folder, or any "
        "folder below it down to one run folder",
    )
    r.set_defaults(func=cmd_report)


def cmd_experiment(args) -> int:
    check_out_dir(args.out)
    check_out_dir(args.data_dir, "--data-dir")
    from ..experiments import GridConfig, run_grid

    grid = GridConfig(
        robots=args.robots,
        budgets=args.budgets,
        methods=args.methods,
        seeds=args.seeds,
        profile=args.profile,
        out=args.out,
        data_dir=args.data_dir,
        manual_dir=args.manual_dir,
        tasks=args.tasks,
        run={
            "epochs": args.epochs,
            "max_sparsify_epochs": args.max_sparsify_epochs,
            "warmup_epochs": args.warmup_epochs,
            "w_s": args.w_s,
            "estimator": args.estimator,
            "noise": args.noise,
            "rounding": args.rounding,
            "frame_stride": args.frame_stride,
            "reading_scale": args.reading_scale,
        },
    )
    run_grid(grid, workers=args.workers, ray=args.ray)
    if not args.no_report:
        return cmd_report(argparse.Namespace(dir=args.out))
    return 0


def cmd_report(args) -> int:
    from ..experiments.report import format_table, no_runs_message, write_report
    from ..experiments.stats import load_runs

    records = load_runs(args.dir) if Path(args.dir).is_dir() else []
    if not records:
        raise ValueError(no_runs_message(args.dir))
    path = write_report(args.dir)
    print(format_table(records))
    print(f"report: {path} (and {Path(path).with_suffix('.html')})")
    return 0
