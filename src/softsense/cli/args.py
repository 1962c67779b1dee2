"""Argument checking shared by the ``softsense`` commands, kept cheap to import.

Importing this module imports neither Warp, PyTorch nor the robot library: building the parser
(and so ``softsense --help``) stays fast. Every check runs while the arguments are parsed, or
first thing in a command before it starts any work, and a mistake ends in one line on stderr
and exit code 2:

- `Parser` is an `argparse.ArgumentParser` without abbreviations (``--out`` is never guessed
  from ``--o``) whose errors name the (sub)command and point at its ``--help``.
- `int_in` / `float_in` are ``type=`` functions for numbers in a range (the range is in the
  message); floats must be finite.
- `check_out_dir` / `check_out_file` refuse an output path that cannot be created (an existing
  file where a folder is wanted, a folder where a file is wanted, a parent that is a file or
  is not writable) without creating anything.
- `check_device` refuses a ``--device`` Warp cannot run on (it imports Warp, only when a
  device is given).
- `MAX_*`, `NONNEG`, `POSITIVE`, `SEED` and `WORKERS` are the ranges of the commands' numbers.
- `add_settings` generates the flags of a settings dataclass (``softsense experiment``'s
  training flags from `softsense.experiments.config.RunSettings`): names, defaults, help,
  choices and checked ranges all come from the fields.

The robot names below mirror ``softsense.robots.library.ROBOTS`` for help texts only and the
dataset kinds ``softsense.data.generate.KINDS`` (both need Warp to import; a test keeps each
equal); the method names are the registry itself (``softsense.placement.methods``, no torch).
The commands themselves validate robots and methods against the real lists.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path

from ..placement.methods import METHODS

ROBOT_NAMES = ("biped2d", "arm2d", "elephant2d", "gripper2d", "arm3d", "quadruped3d", "hexapod3d")
"""Library robot names (help texts; equal to ``softsense.robots.library.ROBOTS``)."""

DATA_KINDS = ("motion", "grasp-shape", "grasp-stiffness")
"""Dataset kinds of ``data generate`` (equal to ``softsense.data.generate.KINDS``)."""

VERBOSE_ENV = "SOFTSENSE_VERBOSE"
"""Shows Warp's own output when ``1`` (equal to ``softsense.sim.warp_config.VERBOSE_ENV``)."""

METHOD_NAMES = tuple(METHODS)
"""Placement methods (help texts): the registry itself, which imports no torch or Warp (the
parser imports it anyway, through the generated run-setting flags)."""


def one_line(text: str) -> str:
    """``text`` with its lines joined by single spaces (a message for one stderr line)."""
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


class _SubCommands(argparse._SubParsersAction):
    """Subcommands whose unrecognised arguments are reported by the subcommand's parser."""

    def __call__(self, parser, namespace, values, option_string=None):
        key = argparse._UNRECOGNIZED_ARGS_ATTR
        before = len(getattr(namespace, key, []))
        super().__call__(parser, namespace, values, option_string)
        extras = getattr(namespace, key, [])[before:]
        if extras:
            chosen = self._name_parser_map[values[0]]
            chosen.error(f"unrecognized arguments: {' '.join(extras)}")


class Parser(argparse.ArgumentParser):
    """An ArgumentParser with ``allow_abbrev=False`` whose errors are one line.

    ``softsense demo --bogus`` prints
    ``softsense demo: error: unrecognized arguments: --bogus (see 'softsense demo --help')``
    on stderr and exits with code 2. Subparsers made by `add_subparsers` are `Parser` too.
    """

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        self.register("action", "parsers", _SubCommands)

    def error(self, message: str):
        """Print ``PROG: error: MESSAGE (see 'PROG --help')`` on one line; exit 2."""
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see '{self.prog} --help')\n")


def _bounds(lo, hi, fmt: Callable[[object], str] = str) -> str:
    if hi is None:
        return f">= {fmt(lo)}"
    if lo is None:
        return f"<= {fmt(hi)}"
    return f"in [{fmt(lo)}, {fmt(hi)}]"


def int_in(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """A ``type=`` function: an integer in ``[lo, hi]`` (None: unbounded on that side).

    The argparse message names the range, e.g. ``argument --res: expected an integer in
    [8, 1024], got '100000'``.
    """

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(
                f"expected an integer {_bounds(lo, hi)}, got {_clip(text)!r}"
            )
        return value

    parse.__name__ = "integer"
    return parse


def float_in(
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> Callable[[str], float]:
    """A ``type=`` function: a finite number in ``[lo, hi]`` (``lo`` excluded if ``lo_open``,
    ``hi`` if ``hi_open``).

    NaN and infinities are refused; the message names the range.
    """

    def describe() -> str:
        if lo is None and hi is None:
            return "a finite number"
        if lo_open and hi is None:
            return f"a number > {lo:g}"
        if lo_open or hi_open:
            left, right = "(" if lo_open else "[", ")" if hi_open else "]"
            return f"a number in {left}{lo:g}, {hi:g}{right}"
        return f"a number {_bounds(lo, hi, lambda v: f'{v:g}')}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        ok = math.isfinite(value)
        if ok and lo is not None:
            ok = value > lo if lo_open else value >= lo
        if ok and hi is not None:
            ok = value < hi if hi_open else value <= hi
        if not ok:
            raise argparse.ArgumentTypeError(f"expected {describe()}, got {_clip(text)!r}")
        return value

    parse.__name__ = "number"
    return parse


# Ranges of the command-line numbers (checked while parsing, before any work starts).
MAX_RES = 1024  # grid nodes per axis of `demo` (memory and time grow as res^2 and res^3)
MAX_STEPS = 10_000_000  # simulation steps of one command
MAX_SECONDS = 600.0  # simulated seconds of one rollout
MAX_FPS = 1000  # video frames per simulated second
MAX_IMAGE = 4096  # picture / video edge in pixels
MAX_COUNT = 1_000_000  # candidates, budgets, seeds, epochs, iterations, ...
MAX_WORKERS = 1024
NONNEG = int_in(0, MAX_COUNT)
POSITIVE = int_in(1, MAX_COUNT)
SEED = int_in(0, 2**32 - 1)
WORKERS = int_in(1, MAX_WORKERS)


def checked_type(bounds) -> Callable[[str], object]:
    """The ``type=`` function of a number setting whose allowed values are ``bounds`` (a
    ``softsense.experiments.config.Range``: ``kind``, ``lo``, ``lo_open``, ``hi``,
    ``hi_open``); integers without an upper bound go up to `MAX_COUNT`."""
    if bounds.kind is int:
        return int_in(int(bounds.lo), MAX_COUNT if bounds.hi is None else int(bounds.hi))
    return float_in(bounds.lo, bounds.hi, lo_open=bounds.lo_open, hi_open=bounds.hi_open)


def flag_of(name: str) -> str:
    """The command-line flag of a settings field: ``w_s_growth`` -> ``--w-s-growth``."""
    return "--" + name.replace("_", "-")


def add_settings(parser: argparse.ArgumentParser, cls: type, first: tuple[str, ...] = ()) -> None:
    """Add one flag per field of the settings dataclass ``cls`` to ``parser``: the flag is
    `flag_of` the field's name, its default the field's default, its ``type`` `checked_type`
    of the field's ``metadata["bounds"]`` (numbers are checked while parsing), its
    ``choices`` the field's ``metadata["choices"]`` and its help ``metadata["help"]`` (or the
    field's one-line ``metadata["doc"]`` and its default). The flags of the fields named in
    ``first`` come first, in that order, then the others in field order. The parsed values
    land under the field names (``args.w_s_growth``): ``cls(**{f: getattr(args, f) ...})``.
    """
    from dataclasses import fields

    by_name = {f.name: f for f in fields(cls)}
    for name in (*first, *(n for n in by_name if n not in first)):
        f = by_name[name]
        meta = f.metadata
        kwargs: dict = {"default": f.default, "dest": name}
        if meta.get("bounds") is not None:
            kwargs["type"] = checked_type(meta["bounds"])
        if meta.get("choices"):
            kwargs["choices"] = list(meta["choices"])
        text = meta.get("help")
        if text is None:
            default = "task default" if f.default is None else "default: %(default)s"
            doc = meta["doc"].replace("%", "%%")
            text = f"{doc[:-1]}; {default})" if doc.endswith(")") else f"{doc} ({default})"
        parser.add_argument(flag_of(name), help=text, **kwargs)


def _clip(text: str, n: int = 40) -> str:
    return text if len(text) <= n else text[:n] + "..."


def _is_url(path: str) -> bool:
    return "://" in str(path)


def _check_parent(path: Path, flag: str) -> None:
    """The nearest existing ancestor of ``path`` is a writable folder."""
    parent = path.parent
    while not parent.exists():
        if parent == parent.parent:
            break
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise ValueError(f"{flag} {path}: {parent} is a file, not a folder; choose another path")
    if not os.access(parent, os.W_OK | os.X_OK) or not _can_create_in(parent):
        raise ValueError(f"{flag} {path}: cannot create anything in {parent}; choose another path")


def _can_create_in(folder: Path) -> bool:
    """True if a folder can be made (and is removed again) in ``folder``.

    ``os.access`` says yes to root everywhere, also in ``/proc``; trying is the only sure test.
    """
    import tempfile

    try:
        probe = tempfile.mkdtemp(prefix=".softsense-probe-", dir=folder)
    except OSError:
        return False
    os.rmdir(probe)
    return True


def check_out_dir(path: str | os.PathLike | None, flag: str = "--out") -> None:
    """Raise ValueError unless ``path`` is an existing folder or one that can be created.

    Creates nothing (a probe folder is made and removed in the nearest existing ancestor when
    ``path`` does not exist). URLs (``scheme://...``) and None are not checked.
    """
    if path is None or _is_url(str(path)):
        return
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise ValueError(f"{flag} {p} is an existing file, not a folder; choose another path")
        if not os.access(p, os.W_OK | os.X_OK):
            raise ValueError(f"{flag} {p}: the folder is not writable; choose another path")
        return
    _check_parent(p, flag)


def check_out_file(path: str | os.PathLike | None, flag: str = "--out") -> None:
    """Raise ValueError unless ``path`` names a file that can be written (or overwritten)."""
    if path is None or _is_url(str(path)):
        return
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{flag} {p} is a folder; give a file name")
    if p.exists():
        if not os.access(p, os.W_OK):
            raise ValueError(f"{flag} {p}: the file is not writable; choose another path")
        return
    _check_parent(p, flag)


def stdout_broken() -> int:
    """After a BrokenPipeError on stdout: silence further writes; return the exit code 141.

    141 = 128 + SIGPIPE, what a shell reports for a command that stops when its reader
    (``| head``) goes away. stdout is pointed at os.devnull so that the interpreter's final
    flush does not fail a second time.
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass
    return 141


def check_device(device: str | None) -> None:
    """Raise ValueError unless Warp can run on ``device`` here (None: Warp's default)."""
    if device is None:
        return
    import warp as wp

    from .. import sim  # noqa: F401  (quiets Warp before it initialises)

    found = ", ".join(str(d) for d in wp.get_devices())
    if device.startswith("cuda") and not wp.is_cuda_available():
        raise ValueError(f"--device {device}: CUDA is not available here; devices here: {found}")
    try:
        wp.get_device(device)
    except (RuntimeError, ValueError) as e:
        raise ValueError(f"--device {device}: {e}; devices here: {found}") from None
