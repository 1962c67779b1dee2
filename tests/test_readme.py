"""The documentation runs as written: every ```python block of the README (and of the other
user-facing Markdown files) is executed, so a snippet cannot drift from the code again.

A block whose first line is ``# continues the block above`` runs after the block before it, in
the same Python session (the README says so); every other block starts a fresh session. Each
session is a subprocess with a time limit, in its own empty temporary folder (plus a copy of
``examples/``, which the robot-spec README reads), so whatever a block writes stays there.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# Every user-facing Markdown file: a python block added to any of them is run too.
DOCUMENTS = [
    ROOT / "README.md",
    *sorted((ROOT / "docs").glob("*.md")),
    *sorted((ROOT / "examples").rglob("*.md")),
]
CONTINUES = "# continues the block above"
TIMEOUT_S = 300  # one session; the README's blocks take seconds each (small sizes on purpose)

# A fenced block: an opening ```python line (optionally indented), its body, a closing ```.
_FENCE = re.compile(
    r"^(?P<indent>[ \t]*)```python[ \t]*\n(?P<body>.*?)^(?P=indent)```[ \t]*$", re.M | re.S
)

# Runs the blocks of one session in one namespace; each block is compiled under its document's
# path and first line, so a traceback points at the README line that failed.
_RUNNER = """
import json, sys
namespace = {"__name__": "__main__"}
for path, line, code in json.load(open(sys.argv[1])):
    exec(compile("\\n" * (line - 1) + code, path, "exec"), namespace)
"""


def python_blocks(path: Path) -> list[tuple[int, str]]:
    """``(first line of the code, code)`` of every ```python block of ``path``, in order."""
    text = path.read_text(encoding="utf-8")
    blocks = []
    for m in _FENCE.finditer(text):
        first = text.count("\n", 0, m.start("body")) + 1
        indent = len(m.group("indent"))
        code = "".join(line[indent:] for line in m.group("body").splitlines(keepends=True))
        blocks.append((first, code))
    return blocks


def sessions(path: Path) -> list[list[tuple[int, str]]]:
    """The blocks of ``path`` grouped into sessions: a continuing block joins the previous."""
    out: list[list[tuple[int, str]]] = []
    for first, code in python_blocks(path):
        if code.lstrip().startswith(CONTINUES):
            assert out, f"{path.name}:{first}: the first block cannot continue a block above"
            out[-1].append((first, code))
        else:
            out.append([(first, code)])
    return out


CASES = [
    pytest.param(doc, session, id=f"{doc.relative_to(ROOT)}:{session[0][0]}")
    for doc in DOCUMENTS
    for session in sessions(doc)
]


def test_the_documents_have_python_blocks_and_the_readme_chains_its_simulator_blocks():
    assert len(python_blocks(ROOT / "README.md")) >= 5
    readme = sessions(ROOT / "README.md")
    # The simulator's blocks (build, gradient, torch bridge) are one session, in that order.
    assert any(len(s) == 3 for s in readme), [[first for first, _ in s] for s in readme]
    for doc in [ROOT / "docs" / "data.md", ROOT / "examples" / "robots" / "README.md"]:
        assert python_blocks(doc), f"{doc} has no ```python block"


def test_block_extraction_finds_indented_blocks_and_continuations(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text(
        "text\n```python\nx = 1\n```\n\n- item\n  ```python\n  # continues the block above\n"
        "  y = x + 1\n  ```\n```bash\nls\n```\n```python\nz = 3\n```\n"
    )
    blocks = python_blocks(doc)
    assert blocks == [
        (3, "x = 1\n"),
        (8, "# continues the block above\ny = x + 1\n"),
        (15, "z = 3\n"),
    ]
    assert [[first for first, _ in s] for s in sessions(doc)] == [[3, 8], [15]]


@pytest.mark.parametrize(("doc", "session"), CASES)
def test_python_blocks_run_as_written(doc, session, tmp_path):
    shutil.copytree(ROOT / "examples", tmp_path / "examples")
    blocks = tmp_path / "blocks.json"
    blocks.write_text(json.dumps([[str(doc), first, code] for first, code in session]))
    runner = tmp_path / "run_blocks.py"
    runner.write_text(_RUNNER)
    proc = subprocess.run(
        [sys.executable, str(runner), str(blocks)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    lines = ", ".join(str(first) for first, _ in session)
    assert proc.returncode == 0, (
        f"{doc.name} block(s) at line {lines} failed (exit {proc.returncode}):\n"
        f"{proc.stderr[-4000:]}"
    )


def _make_demo_out(makefile: str) -> str:
    """The folder of ``make demo``: the ``--out`` of its recipe, a ``$(VAR)`` resolved."""
    recipe = makefile[makefile.index("\ndemo:") :].split("\n\n")[0]
    out = re.search(r"--out (\S+)", recipe).group(1)
    var = re.fullmatch(r"\$\((\w+)\)", out)
    if var:
        out = re.search(rf"^{var.group(1)} \??= *(\S+)$", makefile, re.M).group(1)
    return out.rstrip("/")


def test_make_demo_and_softsense_demo_write_different_folders():
    from softsense.cli import build_parser

    makefile = (ROOT / "Makefile").read_text()
    out = _make_demo_out(makefile)
    assert out != str(build_parser().parse_args(["demo"]).out).rstrip("/")
    assert f"{out}/" in (ROOT / ".gitignore").read_text().split()
    clean = makefile[makefile.index("\nclean:") :].split("\n\n")[0]
    assert out in clean or "$(DEMO_OUT)" in clean
    readme = (ROOT / "README.md").read_text()
    assert f"`{out}/report.md`" in readme  # where the README tells a reader to look
