"""``softsense report --refresh DOC ...``: one command rewrites every generated block.

A planted repository (``results/grid``, the tiny archive of tests/test_results_docs.py) and a
document with one fresh block and one stale one: the refresh rewrites only the stale block, to
the command's output byte for byte (the same output ``softsense report`` prints, so the checker
of tests/test_results_docs.py then passes), and leaves every other byte of the file as it was.
``--check`` writes nothing; a malformed marker or a command other than ``softsense report ...
--format markdown`` stops it with one line (exit 2) before anything is written.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from softsense.experiments.doc_blocks import Block, generated_blocks, refresh, render_block

from .test_results_docs import COMMAND, RESULTS, _archive, _output, document_problems, run_command

SECTION = f"{COMMAND} --section 'Table III'"


@pytest.fixture()
def repo(tmp_path) -> Path:
    """A repository root with one archive, ``results/grid``: arm2d, 2 methods x 3 seeds."""
    root = tmp_path / "repo"
    _archive(root / RESULTS / "grid", "arm2d")
    return root


def _text(root: Path, stale: str = "| old | table |\n") -> tuple[str, str, int]:
    """A document (with a non-ASCII character, CRLF prose and no final newline) whose first
    block is its command's output and whose second holds ``stale``; also the fresh text of
    the second block and the line of its marker."""
    whole, part = _output(root), _output(root, SECTION)
    head = f"# Results \u03c4\r\n\r\n<!-- generated: {COMMAND} -->\n{whole}<!-- end generated -->\n"
    text = f"{head}\nProse.\r\n<!-- generated: {SECTION} -->\n{stale}<!-- end generated -->\nEnd."
    return text, part, head.count("\n") + 3


def _write(root: Path, text: str, name: str = "results.md") -> Path:
    doc = root / name
    doc.write_bytes(text.encode("utf-8"))
    return doc


def test_refresh_rewrites_only_the_stale_block_byte_for_byte(repo):
    text, part, line = _text(repo)
    doc = _write(repo, text)
    doc.chmod(0o640)
    assert len(document_problems(doc, repo)) == 1  # the checker sees the stale block

    code, out, err = run_command(["report", "--refresh", "results.md"], repo)
    assert (code, err) == (0, "")
    assert out == f"results.md:{line} refreshed\n1 of 2 blocks refreshed\n"
    # Exactly the stale block's text replaced by the command's output; every other byte kept.
    assert doc.read_bytes() == text.replace("| old | table |\n", part).encode("utf-8")
    assert document_problems(doc, repo) == []
    assert doc.stat().st_mode & 0o777 == 0o640  # the atomic rewrite keeps the permissions
    assert [p.name for p in repo.glob("*.md*")] == ["results.md"]  # no temporary left

    # Nothing stale: nothing written (the same file, not a rewritten copy).
    inode = doc.stat().st_ino
    code, out, _ = run_command(["report", "--refresh", "results.md"], repo)
    assert (code, out) == (0, "0 of 2 blocks refreshed\n")
    assert doc.stat().st_ino == inode


def test_refresh_empty_and_several_documents_and_root(repo, tmp_path):
    """An empty block is filled; several documents are refreshed by one command; ``--root``
    names the repository when the command runs elsewhere (DOC paths stay the caller's)."""
    text, part, line = _text(repo, stale="")
    _write(repo, text)
    readme = _write(repo, f"<!-- generated: {COMMAND} -->\nold\n<!-- end generated -->\n", "R.md")
    argv = ["report", "--refresh", "repo/results.md", "repo/R.md", "--root", "repo"]
    code, out, err = run_command(argv, tmp_path)
    assert (code, err) == (0, "")
    assert (
        out == f"repo/results.md:{line} refreshed\nrepo/R.md:1 refreshed\n2 of 3 blocks refreshed\n"
    )
    marker = f"<!-- generated: {SECTION} -->\n"
    assert (repo / "results.md").read_bytes() == text.replace(marker, marker + part).encode()
    assert document_problems(readme, repo) == []
    assert refresh(readme, repo) == []  # the function: the blocks it changed, none now


def test_check_lists_the_stale_blocks_and_writes_nothing(repo):
    text, _, line = _text(repo)
    doc = _write(repo, text)
    inode = doc.stat().st_ino
    code, out, err = run_command(["report", "--refresh", "results.md", "--check"], repo)
    assert (code, err) == (1, "")
    assert out.splitlines() == [
        f"results.md:{line} is stale",
        "1 of 2 blocks stale; run softsense report --refresh results.md",
    ]
    assert doc.read_bytes() == text.encode("utf-8") and doc.stat().st_ino == inode
    doc.write_bytes(text.replace("| old | table |\n", _output(repo, SECTION)).encode("utf-8"))
    code, out, _ = run_command(["report", "--refresh", "results.md", "--check"], repo)
    assert (code, out) == (0, "0 of 2 blocks stale\n")


def test_a_malformed_marker_stops_it_before_anything_is_written(repo):
    text, _, _ = _text(repo)
    good = _write(repo, text)  # stale, but listed first: still not written
    bad = _write(repo, f"x\n<!-- generated: {COMMAND} -->\nold\n", "bad.md")
    code, out, err = run_command(["report", "--refresh", "results.md", "bad.md"], repo)
    assert (code, out) == (2, "")
    assert err == (
        "softsense: error: bad.md:2: generated block without <!-- end generated -->; "
        "nothing was refreshed\n"
    )
    assert good.read_bytes() == text.encode("utf-8")
    assert bad.read_bytes().decode() == f"x\n<!-- generated: {COMMAND} -->\nold\n"
    with pytest.raises(ValueError, match="bad.md:2: generated block without"):
        refresh(bad, repo)


@pytest.mark.parametrize(
    ("command", "message"),
    [
        ("softsense experiment --out results/grid", "must be 'softsense report DIR"),
        ("python -c 'print(1)'", "must be 'softsense report DIR"),
        ("python report results/grid --format markdown", "must be 'softsense report DIR"),
        ("softsense data results/grid --format markdown", "must be 'softsense report DIR"),
        ("softsense report results/grid", "--format"),
        ("softsense report results/grid --format report", "invalid choice"),
        ("softsense report results/grid --format markdown --archive results/x", "--archive"),
        ("softsense report results/grid --format markdown --refresh results.md", "--refresh"),
        ("softsense report /abs/grid --format markdown", "not a folder given relative"),
        ("softsense report results/../results/grid --format markdown", "not a folder given"),
        ("softsense report results/missing --format markdown", "results/missing does not"),
        ("softsense report 'results/grid --format markdown", "cannot be parsed"),
        (f"{COMMAND} --section Nothing", "no report section starts with 'Nothing'"),
    ],
)
def test_a_command_other_than_a_markdown_report_is_refused(repo, command, message):
    text = f"Intro.\n<!-- generated: {command} -->\nold table\n<!-- end generated -->\n"
    doc = _write(repo, text)
    block = Block(doc, 2, command, "old table\n")
    assert generated_blocks(doc) == ([block], [])
    with pytest.raises(ValueError) as refused:
        render_block(block, repo)
    why = str(refused.value)
    assert why.startswith(f"{doc}:2: ") and message in why and "\n" not in why, why
    code, out, err = run_command(["report", "--refresh", "results.md"], repo)
    assert code == 2 and out == "" and err.startswith("softsense: error: results.md:2: ")
    assert doc.read_bytes().decode() == text and not (repo / RESULTS / "x").exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["report", "results/grid", "--refresh", "results.md"], "documents only, not DIR"),
        (["report", "--refresh", "results.md", "--format", "markdown"], "not --format"),
        (["report", "results/grid", "--check"], "--check: only with --refresh"),
        (["report"], "give DIR"),
        (["report", "--refresh", "results.md", "--root", "nowhere"], "--root nowhere is not"),
    ],
)
def test_misused_flags_are_one_line_errors(repo, argv, message):
    _write(repo, "No blocks.\n")
    code, out, err = run_command(argv, repo)
    assert code == 2 and out == "" and message in err and err.count("\n") == 1, err


def test_the_report_forms_are_unchanged_and_help_explains_refresh(repo):
    code, out, _ = run_command(["report", "results/grid", "--format", "markdown"], repo)
    assert code == 0 and out == _output(repo) and out.startswith("# softsense experiment")
    code, out, _ = run_command(["report", "--help"], repo)
    flat = " ".join(out.split())
    assert code == 0 and "--refresh DOC [DOC ...]" in flat and "--check" in flat
    assert "softsense report --refresh docs/results.md README.md" in flat
