"""``softsense experiment`` (a grid of runs) and ``softsense report`` (its tables and figures)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .args import METHOD_NAMES, POSITIVE, WORKERS, add_settings, check_out_dir

#: The `RunSettings` flags ``softsense experiment --help`` lists first (the order they had
#: when written by hand); the other fields follow in field order.
CLI_FIRST = (
    "epochs",
    "max_sparsify_epochs",
    "warmup_epochs",
    "w_s",
    "estimator",
    "rounding",
    "noise",
    "frame_stride",
    "reading_scale",
)


def add_parsers(sub) -> None:
    """Add ``experiment`` and ``report`` to ``sub``."""
    from ..experiments.config import RunSettings  # no torch, Warp or Zarr: the parser stays cheap

    p = sub.add_parser(
        "experiment",
        help="run an experiment grid (tasks x robots x budgets x methods x seeds)",
        description="For every problem (proprioception on each of --robots, or a tactile "
        "task on gripper2d): generate (or reuse) its dataset, then train the task's network "
        "on every placement method x budget x seed (and the full sensor set once per seed as "
        "the reference), writing one folder per run under OUT/runs. "
        "Finished runs are skipped and unfinished ones resume, so rerunning the same command "
        "after an interruption continues the grid. Ends by writing OUT/archive/ (every "
        "finished run's metrics: runs.csv and grid.json, small enough to commit) and "
        "OUT/report.md, and printing the Table I-style table.",
    )
    p.add_argument(
        "--robots",
        nargs="+",
        default=["elephant2d"],
        help="library robots, or your own robot's name when --data-dir holds its finished "
        "store NAME-motion-PROFILE.zarr (softsense data generate motion --robot SPEC)",
    )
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
    # The training settings: one flag per `RunSettings` field (name, default, help, checked
    # range and choices from the field); today's flags first, in their order.
    add_settings(p, RunSettings, first=CLI_FIRST)
    p.add_argument("--no-report", action="store_true", help="skip writing the report")
    p.set_defaults(func=cmd_experiment)
    r = sub.add_parser(
        "report",
        help="write report.md / report.html of an experiment folder (or one run folder), "
        "archive its run metrics, or print its tables as Markdown",
        description="Tables (Table I / III style), paired t-tests, gap closed, convergence "
        "curves, theta evolution, placements, sensor contributions and latent traversals of "
        "every finished run under DIR, written to DIR/report.md and DIR/report.html. Runs "
        "whose files cannot be read are listed in the report's 'Skipped runs' section. "
        "DIR may also be an archive (runs.csv and grid.json, written by --archive): its "
        "report has the tables and no figures. --format markdown prints every table to "
        "stdout instead, the same text byte for byte from the run folders or their archive. "
        "--refresh DOC ... rewrites the generated blocks of documents instead (the tables "
        "docs/results.md and README.md quote between <!-- generated: softsense report ... --> "
        "and <!-- end generated -->) with their commands' output: softsense report --refresh "
        "docs/results.md README.md.",
    )
    r.add_argument(
        "dir",
        nargs="*",
        metavar="DIR",
        help="experiment folder (softsense experiment --out), its runs/ folder, any "
        "folder below it down to one run folder, or an archive folder; several are reported "
        "as one (a learning curve: one softsense experiment --train-restarts K --out DIR_K "
        "each)",
    )
    r.add_argument(
        "--format",
        choices=("report", "markdown"),
        default=None,
        help="report: write DIR/report.md and DIR/report.html (the default without "
        "--archive); markdown: print every table as Markdown to stdout",
    )
    r.add_argument(
        "--section",
        action="append",
        default=None,
        metavar="HEADING",
        help="with --format markdown: print only the sections whose heading starts with "
        "HEADING (repeatable; e.g. --section 'Table I:' --section Targets), as README.md and "
        "docs/results.md quote them",
    )
    r.add_argument(
        "--archive",
        default=None,
        metavar="FOLDER",
        help="write the archive of DIR's finished runs (runs.csv: one row of metrics per "
        "run; grid.json: the grid's settings) into FOLDER, e.g. results/<grid>; no models, "
        "datasets or arrays",
    )
    r.add_argument(
        "--refresh",
        nargs="+",
        default=None,
        metavar="DOC",
        help="instead of reporting DIR: in each DOC (e.g. docs/results.md README.md), run the "
        "command of every generated block (its <!-- generated: softsense report DIR ... "
        "--format markdown [--section HEADING ...] --> line, DIR relative to --root) and "
        "replace the block's text up to <!-- end generated --> by its output where they "
        "differ; prints each block it changed (DOC:LINE refreshed) and how many of how many "
        "were; a malformed block or a refused command stops it before anything is written",
    )
    r.add_argument(
        "--check",
        action="store_true",
        help="with --refresh: write nothing; list the stale blocks and exit 1 if any is "
        "(0 when every block is its command's output), e.g. in CI",
    )
    r.add_argument(
        "--root",
        default=None,
        metavar="DIR",
        help="with --refresh: the repository root, which the blocks' archive folders are "
        "relative to (default: the current folder); DOC paths are relative to the current "
        "folder",
    )
    r.set_defaults(func=cmd_report)


def cmd_experiment(args) -> int:
    check_out_dir(args.out)
    check_out_dir(args.data_dir, "--data-dir")
    from ..experiments import GridConfig, run_grid
    from ..experiments.config import RUN_SETTINGS, RunSettings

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
        run=RunSettings(**{name: getattr(args, name) for name in RUN_SETTINGS}),
    )
    run_grid(grid, workers=args.workers, ray=args.ray)
    if not args.no_report:
        return cmd_report(argparse.Namespace(dir=args.out, format=None, archive=None))
    return 0


def _refresh(args) -> int:
    """``softsense report --refresh DOC ... [--check] [--root DIR]``."""
    from ..experiments.doc_blocks import stale_blocks, write_blocks

    wrong = [f"DIR {' '.join(args.dir)}"] if args.dir else []
    wrong += [f"--{flag}" for flag in ("format", "section", "archive") if getattr(args, flag, None)]
    if wrong:
        raise ValueError(
            f"--refresh takes documents only, not {', '.join(wrong)}: each block's command "
            "names its own archive folders and sections"
        )
    root = Path(args.root) if args.root is not None else Path.cwd()
    if not root.is_dir():
        raise ValueError(f"--root {root} is not a folder (give the repository root)")
    # Every document is read and every block rendered before anything is written, so a
    # malformed block in the last document leaves the first ones as they were.
    plans = [(Path(doc), *stale_blocks(Path(doc), root)) for doc in args.refresh]
    total = sum(len(blocks) for _, blocks, _ in plans)
    stale = [block.where for _, _, changes in plans for block, _ in changes]
    if args.check:
        for where in stale:
            print(f"{where} is stale")
        print(
            f"{len(stale)} of {total} blocks stale"
            + (f"; run softsense report --refresh {' '.join(args.refresh)}" if stale else "")
        )
        return 1 if stale else 0
    for doc, _, changes in plans:
        write_blocks(doc, changes)
    for where in stale:
        print(f"{where} refreshed")
    print(f"{len(stale)} of {total} blocks refreshed")
    return 0


def cmd_report(args) -> int:
    from ..experiments.archive import is_archive, load_sources, write_archive
    from ..experiments.doc_blocks import report_markdown
    from ..experiments.report import format_table, no_runs_message, write_report

    if getattr(args, "refresh", None):
        return _refresh(args)
    extra = [f"--{flag}" for flag in ("check", "root") if getattr(args, flag, None)]
    if extra:
        raise ValueError(f"{' and '.join(extra)}: only with --refresh DOC")
    if not args.dir:
        raise ValueError(
            "give DIR (an experiment folder or an archive) to report, or --refresh DOC to "
            "rewrite a document's generated blocks (see softsense report --help)"
        )
    folders = [Path(d) for d in (args.dir if isinstance(args.dir, list) else [args.dir])]
    folder = folders[0]  # where a written report goes
    fmt, archive = getattr(args, "format", None), getattr(args, "archive", None)
    archived = [f for f in folders if is_archive(f)]
    if archive is not None and archived:
        raise ValueError(
            f"{archived[0]} is an archive already; --archive archives an experiment folder "
            "(the one given to softsense experiment --out)"
        )
    source = load_sources(folders)
    if not source.records and not source.archive:
        raise ValueError(no_runs_message(folder))
    if archive is not None:
        dest = write_archive(folders, archive, loaded=source)
        print(
            f"archive: {dest / 'runs.csv'} and {dest / 'grid.json'} ({len(source.records)} runs)",
            file=sys.stderr if fmt == "markdown" else sys.stdout,
        )
        if fmt is None:
            return 0
    sections = getattr(args, "section", None)
    if sections and fmt != "markdown":
        raise ValueError("--section selects tables of --format markdown; add --format markdown")
    if fmt == "markdown":
        sys.stdout.write(report_markdown(source, sections))
        return 0
    path = write_report(folders, source=source)
    print(format_table(source.records))
    print(f"report: {path} (and {Path(path).with_suffix('.html')})")
    return 0
