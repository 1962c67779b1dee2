"""The ``softsense`` command line.

Subcommands:
  demo        simulate the small actuated crawler and write a GIF plus a JSON summary
  robots      list the robot library
  show        draw a robot with its actuator groups and candidate sensors
  simulate    simulate a robot under its default periodic actuation -> video + summary
  pick        a local web page on which a person chooses tau sensors (human baseline)
  data        generate / inspect / verify datasets (Zarr)
  experiment  proprioception grid: robots x budgets x placement methods x seeds
  report      tables, statistics and figures of an experiment folder
  control     walk with a controller that reads only tau sensors through the learned observer
  export      the deployed observer of a finished run (tau-sensor input) as ONNX
  place       where one robot (library, spec or mesh) should carry N sensors: data, grid, answer
  bench sim   simulator throughput (particle-steps/s), forward and forward+backward
  bench train proprioception training throughput and deployed observer latency

One module per command family: `demo`, `sim` (robots, show, simulate), `pick`, `data`,
`experiment` (experiment, report), `control`, `export`, `place` and `bench`. Each has an
``add_parsers(sub)`` that adds its subcommands (``set_defaults(func=cmd_...)``) and holds those
``cmd_*`` functions, which import the heavy packages (Warp, PyTorch, robots) only when they run.
The checks they share (range-checked numbers, output paths, ``--device``, the one-line-error
`Parser`) are in `args`. A new command goes in its family's module, or in a new module added to
`build_parser`'s list.
"""

from __future__ import annotations

import argparse
import os
import sys

from . import bench, control, data, demo, experiment, export, pick, place, sim
from .args import VERBOSE_ENV, Parser, one_line, stdout_broken


def build_parser() -> argparse.ArgumentParser:
    """The ``softsense`` parser; cheap to build (imports neither Warp, PyTorch nor robots)."""
    from .. import __version__

    parser = Parser(
        prog="softsense",
        description="softsense: where to put tau strain sensors on a soft robot, and the model "
        "that reads them. Differentiable MLS-MPM simulation (Warp) + learning (PyTorch).",
    )
    parser.add_argument("--version", action="version", version=f"softsense {__version__}")
    parser.add_argument(
        "--verbose",
        action="store_true",
        help="show Warp's own output (banner, module loads, CUDA driver warning); the same as "
        "SOFTSENSE_VERBOSE=1",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for family in (demo, sim, pick, data, experiment, control, export, place, bench):
        family.add_parsers(sub)
    return parser


def _error(message: str) -> int:
    print(f"softsense: error: {one_line(message)}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Run one ``softsense`` command; returns the exit code.

    0: done. 2: a user mistake (bad argument, unusable path, settings too large for memory),
    reported on one stderr line before any work starts where it can be checked up front.
    130: interrupted (Ctrl-C). 141: stdout was closed by its reader (``softsense ... | head``).
    Any other exception is a bug and keeps its traceback (exit 1).
    """
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as e:  # --help, --version, or a parse error printed on one line
            sys.stdout.flush()
            return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
        return _run(args)
    except BrokenPipeError:
        return stdout_broken()


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    """``softsense: warning: MESSAGE`` (Python's default adds the file, line and source)."""
    return f"softsense: warning: {one_line(str(message))}\n"


def _run(args: argparse.Namespace) -> int:
    import warnings

    previous = os.environ.get(VERBOSE_ENV)
    if args.verbose:
        os.environ[VERBOSE_ENV] = "1"  # read when softsense.sim is imported; workers inherit it
        _reconfigure_warp()
    formatwarning = warnings.formatwarning
    if not args.verbose:
        warnings.formatwarning = _one_line_warning
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        raise
    except ValueError as e:  # bad input: say what was wrong, no traceback
        return _error(str(e))
    except MemoryError:
        return _error(
            f"not enough memory for softsense {args.command} with these settings; choose "
            "smaller sizes (see --help)"
        )
    except OSError as e:
        if e.filename is None:  # not about a path the user gave: a bug, keep the traceback
            raise
        where = e.filename if e.filename2 is None else f"{e.filename} -> {e.filename2}"
        return _error(f"{where}: {e.strerror or e}")
    except KeyboardInterrupt:
        print("softsense: interrupted", file=sys.stderr)
        return 130
    finally:
        warnings.formatwarning = formatwarning
        if args.verbose:
            if previous is None:
                os.environ.pop(VERBOSE_ENV, None)
            else:
                os.environ[VERBOSE_ENV] = previous
            _reconfigure_warp()


def _reconfigure_warp() -> None:
    """Apply ``SOFTSENSE_VERBOSE`` again if this process has imported the simulator already."""
    if "softsense.sim" in sys.modules:
        from ..sim.warp_config import configure

        configure()
