"""The results the docs quote are generated, not typed (issue 17, item 6).

docs/results.md and README.md quote tables only inside blocks of the form::

    <!-- generated: softsense report results/<grid> --format markdown -->
    ...the command's output, byte for byte...
    <!-- end generated -->

The marker line names the command (one or several archive folders under ``results/``,
relative to the repository root, and any option of ``softsense report`` other than
``--archive``, e.g. ``--section HEADING``). The tests below run every block's command
in-process from a committed archive (``runs.csv`` + ``grid.json``: reading it takes well under
a second) and fail, naming the block, when its text is not exactly the command's output: a hand
edit, or a table that the code or the archive changed since it was written. Refresh every block
with ``softsense report --refresh docs/results.md README.md`` (tests/test_doc_blocks.py tests
it); the blocks are parsed by `softsense.experiments.doc_blocks`, the commands run here through
``softsense.cli.main``, as a person would run them.
"""

from __future__ import annotations

import contextlib
import io
import re
import shlex
from pathlib import Path

import pytest

from softsense.cli import build_parser, main
from softsense.experiments.archive import RUNS_FILE, is_archive, write_archive
from softsense.experiments.doc_blocks import Block, generated_blocks
from softsense.experiments.layout import run_dir, write_json

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = (ROOT / "docs" / "results.md", ROOT / "README.md")
#: Where committed archives live (issue 17: "committed under results/").
RESULTS = "results"
#: The command that rewrites every stale block (the failure message of a stale block names it).
REFRESH = "softsense report --refresh docs/results.md README.md"


def block_argv(block: Block, root: Path) -> tuple[list[str], list[str]]:
    """The ``softsense`` arguments of ``block``'s command, and what is wrong with it (only
    ``softsense report ... --format markdown`` of existing archive folders under
    ``results/`` is run: nothing that writes files, no path of one machine)."""
    name = block.name
    try:
        words = shlex.split(block.command)
    except ValueError as err:
        return [], [f"{name}: the command cannot be parsed ({err})"]
    if words[:2] != ["softsense", "report"]:
        return [], [f"{name}: a generated block's command must be 'softsense report ...'"]
    argv = words[1:]
    try:
        with contextlib.redirect_stderr(io.StringIO()) as err:
            args = build_parser().parse_args(argv)
    except SystemExit:
        return [], [f"{name}: softsense report refuses the arguments: {err.getvalue().strip()}"]
    problems = []
    if args.format != "markdown":
        problems.append(f"{name}: the command must print Markdown (--format markdown)")
    if args.archive is not None:
        problems.append(f"{name}: the command must not write an archive (drop --archive)")
    for folder in args.dir:
        path = Path(folder)
        if path.is_absolute() or ".." in path.parts or path.parts[:1] != (RESULTS,):
            problems.append(
                f"{name}: {folder} is not a folder under {RESULTS}/ given relative to the "
                "repository root"
            )
        elif not (root / path).is_dir():
            problems.append(f"{name}: the archive folder {folder} does not exist")
        elif not is_archive(root / path):
            problems.append(f"{name}: {folder} is not an archive (it has no {RUNS_FILE})")
    return argv, problems


def run_command(argv: list[str], root: Path) -> tuple[int, str, str]:
    """``softsense.cli.main(argv)`` run from ``root``: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.chdir(root), contextlib.redirect_stdout(out):
        with contextlib.redirect_stderr(err):
            code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _first_difference(expected: str, got: str) -> str:
    """Where ``got`` (the block) first differs from ``expected`` (the command's output)."""
    want, have = expected.splitlines(keepends=True), got.splitlines(keepends=True)
    for number, (a, b) in enumerate(zip(want, have), start=1):
        if a != b:
            return f"output line {number} is {a!r}, the block has {b!r}"
    if len(want) != len(have):
        return f"the output has {len(want)} lines, the block {len(have)}"
    return "the texts differ"  # same lines, so a difference in the last line's end


def block_problems(block: Block, root: Path) -> list[str]:
    """Why ``block`` is not its command's output (empty when it is, byte for byte)."""
    argv, problems = block_argv(block, root)
    if problems:
        return problems
    code, out, err = run_command(argv, root)
    if code != 0:
        return [f"{block.name}: the command failed (exit {code}): {err.strip()}"]
    if out != block.body:
        return [
            f"{block.name}: the block is not the command's output ({_first_difference(out, block.body)}); "
            f"run {REFRESH}"
        ]
    return []


def document_problems(doc: Path, root: Path) -> list[str]:
    """Every problem of ``doc``'s generated blocks (its markers, commands and texts)."""
    blocks, problems = generated_blocks(doc)
    for block in blocks:
        problems += block_problems(block, root)
    return problems


def archives(root: Path) -> list[Path]:
    """The archive folders (holding ``runs.csv``) under ``root/results``."""
    results = root / RESULTS
    return sorted(p.parent for p in results.rglob(RUNS_FILE)) if results.is_dir() else []


# --- the repository's documents ----------------------------------------------------------


@pytest.mark.parametrize("doc", DOCUMENTS, ids=lambda d: d.name)
def test_generated_blocks_are_the_commands_output(doc):
    problems = document_problems(doc, ROOT)
    assert not problems, "\n".join(problems)


def unquoted_archives(doc: Path, root: Path) -> list[str]:
    """The archives under ``root/results`` that no generated block of ``doc`` reads (with no
    archive committed, nothing is asked of ``doc``)."""
    quoted = set()
    for block in generated_blocks(doc)[0]:
        argv, problems = block_argv(block, root)
        if not problems:
            quoted |= {(root / d).resolve() for d in build_parser().parse_args(argv).dir}
    return [str(p.relative_to(root)) for p in archives(root) if p.resolve() not in quoted]


def test_results_quote_every_committed_archive():
    """Once results/ holds an archive, docs/results.md quotes a generated block of each."""
    doc = ROOT / "docs" / "results.md"
    missing = unquoted_archives(doc, ROOT)
    assert not missing, f"docs/results.md quotes no generated block of {', '.join(missing)}"
    if not archives(ROOT):
        # No archive yet: then no block can name one either (a block would fail above).
        assert not [b for d in DOCUMENTS for b in generated_blocks(d)[0]]


# --- the checker itself, on planted documents --------------------------------------------


def _fake_run(out: Path, robot: str, method: str, seed: int, value: float) -> None:
    """A finished run folder with just enough for the tables."""
    path = run_dir(out, robot, method, 4, seed)
    path.mkdir(parents=True)
    write_json(
        path / "config.json",
        {"robot": robot, "method": method, "budget": 4, "seed": seed, "task": "proprioception",
         "data": f"{robot}-smoke.zarr", "manual": None, "epochs": 3, "split_seed": None},
    )  # fmt: skip
    write_json(path / "placement.json", {"indices": [0, 1, 2, 3], "budget": 4})
    write_json(
        path / "metrics.json",
        {"task": "proprioception", "test_error_at_best_val": value, "best_val_error": value,
         "best_epoch": 2, "epochs": 3, "split_unit": "restart", "wall_s": 1.0},
    )  # fmt: skip
    (path / "done").write_text("")


def _archive(dest: Path, robot: str) -> None:
    """``dest``: the archive of a grid of ``robot``, learned and random, 3 seeds."""
    exp = dest.parent.parent / f"exp-{dest.name}"
    for seed in range(3):
        _fake_run(exp, robot, "learned", seed, 0.2 + 0.01 * seed)
        _fake_run(exp, robot, "random", seed, 0.4 - 0.02 * seed)
    write_json(exp / "grid.json", {"robots": [robot], "budgets": [4], "seeds": 3})
    write_archive(exp, dest)


@pytest.fixture()
def planted(tmp_path) -> Path:
    """A repository root with one archive, ``results/grid``: arm2d, 2 methods x 3 seeds."""
    root = tmp_path / "repo"
    _archive(root / RESULTS / "grid", "arm2d")
    return root


COMMAND = "softsense report results/grid --format markdown"


def _output(root: Path, command: str = COMMAND) -> str:
    code, out, err = run_command(shlex.split(command)[1:], root)
    assert code == 0, err
    return out


def _doc(root: Path, text: str) -> Path:
    doc = root / "results.md"
    doc.write_text(text, encoding="utf-8")
    return doc


def test_a_block_equal_to_the_output_passes_and_a_changed_one_fails(planted):
    out = _output(planted)
    assert "learned" in out and "random" in out  # the planted runs are in the tables
    good = f"# Results\n\n<!-- generated: {COMMAND} -->\n{out}<!-- end generated -->\n\nText.\n"
    assert document_problems(_doc(planted, good), planted) == []
    assert archives(planted) == [planted / RESULTS / "grid"]

    # One digit changed by hand: the block is named, with the line that differs.
    line = next(i for i, s in enumerate(out.splitlines()) if re.search(r"\d\.\d", s))
    edited = out.splitlines(keepends=True)
    edited[line] = re.sub(
        r"(\d)\.(\d)", lambda m: f"{(int(m[1]) + 1) % 10}.{m[2]}", edited[line], count=1
    )
    bad = good.replace(out, "".join(edited))
    problems = document_problems(_doc(planted, bad), planted)
    assert len(problems) == 1
    assert problems[0].startswith(f"results.md:3 ({COMMAND}): the block is not the command's")
    assert f"output line {line + 1}" in problems[0]
    assert problems[0].endswith(f"run {REFRESH}")  # and says how to refresh it

    # A missing trailing newline, or a line more, is a difference too (byte for byte).
    for body in (out.rstrip("\n") + "\n\n", out + "extra\n", out.replace("\n", "\r\n")):
        text = good.replace(out, body)
        assert document_problems(_doc(planted, text), planted), repr(body[-10:])


def test_several_blocks_and_several_folders(planted):
    """Two blocks, one of them reading two archives as one report: each is checked."""
    _archive(planted / RESULTS / "more", "biped2d")
    one = _output(planted)
    both = "softsense report results/grid results/more --format markdown"
    two = _output(planted, both)
    assert "biped2d" in two and "arm2d" in two and "biped2d" not in one
    good = (
        f"<!-- generated: {COMMAND} -->\n{one}<!-- end generated -->\n\nBetween.\n"
        f"<!-- generated: {both} -->\n{two}<!-- end generated -->\n"
    )
    assert document_problems(_doc(planted, good), planted) == []
    second = one.count("\n") + 5  # the line of the second block's marker
    # The second block holds the first one's output: only the second is named.
    problems = document_problems(_doc(planted, good.replace(two, one)), planted)
    assert len(problems) == 1 and problems[0].startswith(f"results.md:{second} ({both}):")
    # A command that fails (the same runs twice are refused): the block names it.
    twice = "softsense report results/grid results/grid --format markdown"
    text = f"<!-- generated: {twice} -->\n{one}<!-- end generated -->\n"
    problems = document_problems(_doc(planted, text), planted)
    assert len(problems) == 1 and "the command failed (exit 2)" in problems[0], problems


def test_a_block_of_selected_sections(planted):
    """A marker may pass ``--section``: the block is that part of the output only."""
    command = f"{COMMAND} --section 'Table III'"
    part = _output(planted, command)
    assert part.startswith("## Table III") and part != _output(planted)
    text = f"<!-- generated: {command} -->\n{part}<!-- end generated -->\n"
    assert document_problems(_doc(planted, text), planted) == []
    whole = text.replace(part, _output(planted))  # the whole report where one section belongs
    assert len(document_problems(_doc(planted, whole), planted)) == 1
    unknown = f"<!-- generated: {COMMAND} --section Nothing -->\nx\n<!-- end generated -->\n"
    problems = document_problems(_doc(planted, unknown), planted)
    assert len(problems) == 1 and "the command failed (exit 2)" in problems[0], problems


@pytest.mark.parametrize(
    ("command", "message"),
    [
        ("softsense report results/missing --format markdown", "results/missing does not exist"),
        ("softsense report results --format markdown", "results is not an archive"),
        ("softsense report results/grid", "must print Markdown"),
        ("softsense report results/grid --format markdown --archive results/x", "--archive"),
        ("softsense report /abs/grid --format markdown", "not a folder under results/"),
        ("softsense report results/../results/grid --format markdown", "not a folder under"),
        ("softsense experiment --out results/grid", "must be 'softsense report ...'"),
        ("softsense report results/grid --format pdf", "refuses the arguments"),
        ("softsense report 'results/grid --format markdown", "cannot be parsed"),
    ],
)
def test_a_bad_command_is_named_and_not_run(planted, command, message):
    text = f"Intro.\n<!-- generated: {command} -->\nold table\n<!-- end generated -->\n"
    problems = document_problems(_doc(planted, text), planted)
    assert problems and all(p.startswith(f"results.md:2 ({command})") for p in problems)
    assert any(message in p for p in problems), problems
    assert not (planted / RESULTS / "x").exists()  # nothing was written


def test_malformed_markers_are_reported(planted):
    out = _output(planted)
    cases = {
        f"<!-- generated: {COMMAND} -->\n{out}": "without <!-- end generated -->",
        "x\n<!-- end generated -->\n": "results.md:2: <!-- end generated --> without a start",
        (
            f"<!-- generated: {COMMAND} -->\n<!-- generated: {COMMAND} -->\n{out}"
            "<!-- end generated -->\n"
        ): "starts inside the block of line 1",
        f"see <!-- generated: {COMMAND} --> here\n": "must stand alone on its line",
    }
    for text, message in cases.items():
        blocks, problems = generated_blocks(_doc(planted, text))
        assert any(message in p for p in problems), (text, problems)


def test_an_archive_without_a_block_is_named(planted, tmp_path):
    doc = _doc(planted, "# Results\n\nNo tables yet.\n")
    assert unquoted_archives(doc, planted) == ["results/grid"]
    _doc(planted, f"<!-- generated: {COMMAND} -->\nstale\n<!-- end generated -->\n")
    assert unquoted_archives(doc, planted) == []  # quoted (the text is checked apart)
    assert unquoted_archives(doc, tmp_path / "empty") == []  # no results/ folder: nothing


def test_no_blocks_means_no_problems_and_the_blocks_are_found(tmp_path):
    doc = _doc(tmp_path, "# Results\n\nNo tables yet.\n")
    assert generated_blocks(doc) == ([], [])
    assert archives(tmp_path) == []
    body = "| a |\n| --- |\n| 1 |\n"
    doc = _doc(tmp_path, f"<!-- generated: {COMMAND} -->\n{body}<!-- end generated -->\n")
    assert generated_blocks(doc) == ([Block(doc, 1, COMMAND, body)], [])
