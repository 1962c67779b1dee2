"""The generated blocks of the docs (the tables docs/results.md and README.md quote).

A block is ``<!-- generated: softsense report results/<grid> --format markdown [--section H
...] -->``, the command's output byte for byte, then ``<!-- end generated -->``.
`generated_blocks` finds them (and malformed markers), `render_block` runs a block's command
in-process, `refresh` rewrites the stale ones (``softsense report --refresh DOC ...``).
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from .archive import Source, load_sources
from .report import no_runs_message, select_sections, tables_markdown

_START = re.compile(r"^<!-- generated: (?P<command>.*?) -->[ \t]*$")
_END = re.compile(r"^<!-- end generated -->[ \t]*$")
_ANY_MARKER = re.compile(r"<!-- (?:generated:|end generated)")
#: The only command a marker may name (what `render_block` runs).
FORM = "softsense report DIR [DIR ...] --format markdown [--section HEADING ...]"


@dataclass(frozen=True)
class Block:
    """One generated block of a document.

    Attributes:
        doc: the document (as given to `generated_blocks`).
        line: the 1-based line of its ``<!-- generated: ... -->`` marker.
        command: the command on the marker line (``softsense report ...``).
        body: the text between the two marker lines (each line with its newline).
    """

    doc: Path
    line: int
    command: str
    body: str

    @property
    def name(self) -> str:
        """``<file name>:<line> (<command>)``, as the checks of the docs name a block."""
        return f"{self.doc.name}:{self.line} ({self.command})"

    @property
    def where(self) -> str:
        """``<doc>:<line>``, the document's path as given (``docs/results.md:50``)."""
        return f"{self.doc}:{self.line}"


def _lines(doc: Path) -> list[str]:
    """``doc``'s lines, bytes decoded as UTF-8, each with its line end as written."""
    return re.findall(r"[^\n]*\n|[^\n]+$", doc.read_bytes().decode("utf-8"))


def generated_blocks(doc: Path) -> tuple[list[Block], list[str]]:
    """The generated blocks of ``doc``, and its malformed markers (one message each: a start
    marker without its end, a start inside a block, an end without a start, a marker that is
    not alone on its line). Read as bytes decoded as UTF-8, so line ends are compared as
    written."""
    doc = Path(doc)
    blocks: list[Block] = []
    problems: list[str] = []
    open_at: int | None = None
    command = ""
    body: list[str] = []
    for number, line in enumerate(_lines(doc), start=1):
        text = line.rstrip("\r\n")
        start, end = _START.match(text), _END.match(text)
        if start:
            if open_at is not None:
                problems.append(
                    f"{doc.name}:{number}: a generated block starts inside the block of line "
                    f"{open_at}; close it with <!-- end generated -->"
                )
            open_at, command, body = number, start.group("command").strip(), []
        elif end:
            if open_at is None:
                problems.append(f"{doc.name}:{number}: <!-- end generated --> without a start")
            else:
                blocks.append(Block(doc, open_at, command, "".join(body)))
                open_at = None
        else:
            if _ANY_MARKER.search(text):
                problems.append(
                    f"{doc.name}:{number}: a generated-block marker must stand alone on its line"
                )
            if open_at is not None:
                body.append(line)
    if open_at is not None:
        problems.append(f"{doc.name}:{open_at}: generated block without <!-- end generated -->")
    return blocks, problems


def report_markdown(source: Source, sections: Sequence[str] | None = None) -> str:
    """What ``softsense report ... --format markdown [--section H ...]`` prints for the runs
    of ``source``: every table, or only the sections whose heading starts with one of
    ``sections``. The command and `render_block` both print this, so a refreshed block is the
    command's output."""
    md = tables_markdown(source)
    return select_sections(md, sections) if sections else md


class _Refuse(argparse.ArgumentParser):
    """The parser of a marker's arguments (`FORM`): its errors are ValueErrors, not exits."""

    def error(self, message: str):
        raise ValueError(message)


_MARKER = _Refuse(prog="softsense report", add_help=False, allow_abbrev=False)
_MARKER.add_argument("dir", nargs="+")
_MARKER.add_argument("--format", required=True, choices=("markdown",))
_MARKER.add_argument("--section", action="append", default=None)


def render_block(block: Block, root: Path) -> str:
    """The output of ``block``'s command, run in-process with its archive folders relative to
    ``root`` (the repository root). ValueError (one line, naming ``doc:line``) when the command
    is not `FORM`, names a folder that is absolute, leaves ``root`` or does not exist, or fails.
    """
    where, root = block.where, Path(root)
    try:
        words = shlex.split(block.command)
    except ValueError as err:
        raise ValueError(f"{where}: the command cannot be parsed ({err})") from None
    if words[:2] != ["softsense", "report"]:
        raise ValueError(f"{where}: a generated block's command must be '{FORM}'")
    try:
        args = _MARKER.parse_args(words[2:])
    except ValueError as err:
        raise ValueError(f"{where}: a generated block's command must be '{FORM}' ({err})") from None
    folders = []
    for folder in args.dir:
        path = Path(folder)
        if path.is_absolute() or ".." in path.parts:
            raise ValueError(
                f"{where}: {folder} is not a folder given relative to the repository root"
            )
        if not (root / path).is_dir():
            raise ValueError(f"{where}: the folder {folder} does not exist under {root}")
        folders.append(root / path)
    try:
        source = load_sources(folders)
        if not source.records and not source.archive:
            raise ValueError(no_runs_message(args.dir[0]))
        return report_markdown(source, args.section)
    except ValueError as err:
        raise ValueError(f"{where}: {block.command} failed: {err}") from None


def stale_blocks(doc: Path, root: Path) -> tuple[list[Block], list[tuple[Block, str]]]:
    """Every generated block of ``doc``, and (block, its command's output) for each whose text
    is not that output. ValueError (one line) on a malformed marker or a refused command."""
    blocks, problems = generated_blocks(Path(doc))
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ValueError(f"{problems[0]}{more}; nothing was refreshed")
    rendered = [(block, render_block(block, root)) for block in blocks]
    return blocks, [(block, text) for block, text in rendered if text != block.body]


def write_blocks(doc: Path, changes: Sequence[tuple[Block, str]]) -> None:
    """Replace each block's text by its new text (the blocks of `stale_blocks` of ``doc``);
    every other byte is kept. Written atomically (a temporary file renamed over ``doc``, with
    its permissions); nothing is written without a change."""
    if not changes:
        return
    doc = Path(doc)
    lines = _lines(doc)
    # From the last block up, so the line numbers of the blocks above stay valid.
    for block, text in sorted(changes, key=lambda change: change[0].line, reverse=True):
        first = block.line  # the index of the body's first line (the marker's is line - 1)
        lines[first : first + block.body.count("\n")] = [text]
    fd, tmp = tempfile.mkstemp(prefix=f".{doc.name}.", suffix=".tmp", dir=doc.parent)
    try:
        with os.fdopen(fd, "wb") as out:
            out.write("".join(lines).encode("utf-8"))
        shutil.copymode(doc, tmp)
        os.replace(tmp, doc)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def refresh(doc: Path, root: Path) -> list[str]:
    """Rewrite the generated blocks of ``doc`` whose text is not their command's output (run
    over the archives under ``root``); returns the blocks it changed (``doc:line`` each). A
    malformed marker or a refused command is a one-line ValueError and nothing is written."""
    _, changes = stale_blocks(doc, root)
    write_blocks(doc, changes)
    return [block.where for block, _ in changes]
