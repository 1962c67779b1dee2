"""Every user mistake of issue 15: one line on stderr, exit code 2, and nothing written.

Each row of `CASES` runs ``softsense ARGS`` in this process (``softsense.cli.main``) inside a
scratch folder (also the working directory) and checks: the exit code, exactly one line on
stderr (holding the row's expected text), and that no file under the scratch folder was
created, changed or removed. Every mistake must be caught while the arguments are checked,
before any simulation, data generation or training starts: those entry points are replaced by
a function that fails the test (`no_work`), so a check that comes too late fails fast here
instead of running for minutes.

The broken pipe (``softsense data verify STORE | head``) and the oversized spec file run as
subprocesses.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from softsense.cli import main
from softsense.data.generate import generate as _real_generate


class WorkStarted(AssertionError):
    """A command started real work although its arguments were wrong."""


def _refuse(*args, **kwargs):
    raise WorkStarted("the command started working before rejecting its arguments")


@pytest.fixture(autouse=True)
def no_work(monkeypatch):
    """Replace every entry point that simulates, generates data, trains or builds the demo
    scene (``demo --res 100000`` asked for more memory than the machine has)."""
    import softsense.data
    import softsense.experiments.control_run
    import softsense.experiments.export
    import softsense.experiments.runner
    import softsense.robots
    import softsense.viz.pick
    import softsense.viz.record

    monkeypatch.setattr(softsense.data, "generate", _refuse)
    monkeypatch.setattr(sys.modules["softsense.data.generate"], "generate", _refuse)
    monkeypatch.setattr(softsense.viz.record, "record_rollout", _refuse)
    monkeypatch.setattr(softsense.robots, "crawler2d", _refuse)  # demo's scene (res^2 memory)
    monkeypatch.setattr(softsense.viz.pick, "serve_picker", _refuse)
    monkeypatch.setattr(softsense.experiments.export, "export", _refuse)
    monkeypatch.setattr(softsense.experiments.runner, "pool_results", _refuse)
    monkeypatch.setattr(softsense.experiments.control_run, "run_control", _refuse)


SPEC = """\
name = "slab"
dim = 2
spacing = 0.01
frequency = 3.0
amplitude = {amplitude}
phases = [0]

[material]
E = {E}
nu = 0.3

[[regions]]
shape = {{ type = "box", lo = [0, 0], hi = [0.1, 0.04] }}
group = 0
fiber = [1, 0]
"""


def _spec(E="5e4", amplitude="0.4") -> str:
    return SPEC.format(E=E, amplitude=amplitude)


@dataclass
class Case:
    """One user mistake: ``softsense ARGS`` (``{tmp}`` is the scratch folder) after ``files``
    (name -> text, bytes, or None for a folder; ``store`` copies the smoke store there)."""

    args: list[str]
    expect: str | tuple[str, ...] = ()  # text(s) the stderr line must hold (case-insensitive)
    files: dict = field(default_factory=dict)
    store: str | None = None
    code: int = 2
    owner: str = "cli"  # whose code makes the row pass (cli, runs, data, spec)


UNCREATABLE = "/proc/softsense-x" if os.path.isdir("/proc/self") else None
FILE = {"file.txt": "not a folder\n"}
RUN = {"run": None}

CASES: dict[str, Case] = {
    # --out that cannot be created, or is an existing file
    "generate-out-under-a-file": Case(
        ["data", "generate", "grasp-shape", "--profile", "smoke", "--out", "{tmp}/file.txt/s"],
        "file.txt",
        FILE,
    ),
    "generate-out-is-a-file": Case(
        ["data", "generate", "grasp-shape", "--profile", "smoke", "--out", "{tmp}/file.txt"],
        "existing file",
        FILE,
    ),
    "experiment-out-is-a-file": Case(
        ["experiment", "--profile", "smoke", "--out", "{tmp}/file.txt"], "existing file", FILE
    ),
    "experiment-out-under-a-file": Case(
        ["experiment", "--profile", "smoke", "--out", "{tmp}/file.txt/exp"], "file.txt", FILE
    ),
    "experiment-data-dir-is-a-file": Case(
        ["experiment", "--out", "{tmp}/exp", "--data-dir", "{tmp}/file.txt"],
        "existing file",
        FILE,
    ),
    "export-out-is-a-file": Case(
        ["export", "{tmp}/run", "--out", "{tmp}/file.txt"], "existing file", {**FILE, **RUN}
    ),
    "export-out-under-a-file": Case(
        ["export", "{tmp}/run", "--out", "{tmp}/file.txt/x"], "file.txt", {**FILE, **RUN}
    ),
    "export-missing-run": Case(["export", "{tmp}/nothing"], "does not exist"),
    "simulate-out-is-a-folder": Case(
        ["simulate", "biped2d", "--steps", "5", "--out", "{tmp}/folder"],
        "folder",
        {"folder": None},
    ),
    "simulate-out-under-a-file": Case(
        ["simulate", "biped2d", "--steps", "5", "--out", "{tmp}/file.txt/run.gif"],
        "file.txt",
        FILE,
    ),
    "simulate-summary-under-a-file": Case(
        ["simulate", "biped2d", "--out", "{tmp}/r.gif", "--summary", "{tmp}/file.txt/r.json"],
        "file.txt",
        FILE,
    ),
    "demo-out-is-a-file": Case(["demo", "--out", "{tmp}/file.txt"], "existing file", FILE),
    "show-out-is-a-folder": Case(
        ["show", "biped2d", "--out", "{tmp}/folder"], "folder", {"folder": None}
    ),
    "control-out-is-a-file": Case(
        ["control", "biped2d", "--out", "{tmp}/file.txt"], "existing file", FILE
    ),
    "pick-out-under-a-file": Case(
        ["pick", "biped2d", "--budget", "3", "--out", "{tmp}/file.txt/p.json", "--no-browser"],
        "file.txt",
        FILE,
    ),
    "inspect-picture-is-a-folder": Case(
        ["data", "inspect", "{tmp}/s", "--picture", "{tmp}/folder"],
        "folder",
        {"folder": None},
    ),
    # numbers out of range (the allowed range is in the message)
    "demo-res-100000": Case(["demo", "--res", "100000", "--out", "{tmp}/d"], "[8, 1024]"),
    "demo-seconds-negative": Case(["demo", "--seconds", "-1", "--out", "{tmp}/d"], "(0, 600]"),
    "demo-seconds-nan": Case(["demo", "--seconds", "nan", "--out", "{tmp}/d"], "(0, 600]"),
    "demo-seconds-inf": Case(["demo", "--seconds", "inf", "--out", "{tmp}/d"], "(0, 600]"),
    "pick-port-99999": Case(["pick", "biped2d", "--budget", "3", "--port", "99999"], "65535"),
    "pick-budget-0": Case(["pick", "biped2d", "--budget", "0"], "--budget"),
    "pick-unknown-robot": Case(["pick", "octopus", "--budget", "3"], "octopus"),
    "simulate-unknown-device": Case(
        ["simulate", "biped2d", "--device", "cuda:99", "--out", "{tmp}/r.gif"], "cuda:99"
    ),
    "demo-unknown-device": Case(["demo", "--device", "tpu", "--out", "{tmp}/d"], "tpu"),
    "pick-unknown-device": Case(["pick", "biped2d", "--budget", "3", "--device", "x"], "--device"),
    "simulate-steps-1e20": Case(
        ["simulate", "biped2d", "--steps", "1e20", "--out", "{tmp}/r.gif"], "--steps"
    ),
    "simulate-steps-huge-int": Case(
        ["simulate", "biped2d", "--steps", "1" + "0" * 20, "--out", "{tmp}/r.gif"],
        "10000000",
    ),
    "simulate-steps-0": Case(["simulate", "biped2d", "--steps", "0"], "--steps"),
    "simulate-amplitude-1e30": Case(
        ["simulate", "biped2d", "--amplitude", "1e30", "--out", "{tmp}/r.gif"],
        ("amplitude", "1e+30"),
        owner="spec",
    ),
    "experiment-epochs-negative": Case(
        ["experiment", "--epochs", "-1", "--out", "{tmp}/exp"], "--epochs"
    ),
    "experiment-workers-0": Case(["experiment", "--workers", "0", "--out", "{tmp}/exp"], "[1,"),
    "experiment-budgets-0": Case(["experiment", "--budgets", "0", "--out", "{tmp}/exp"], "[1,"),
    "experiment-seeds-0": Case(["experiment", "--seeds", "0", "--out", "{tmp}/exp"], "--seeds"),
    "experiment-noise-negative": Case(
        ["experiment", "--noise", "-0.5", "--out", "{tmp}/exp"], "--noise"
    ),
    "experiment-frame-stride-0": Case(
        ["experiment", "--frame-stride", "0", "--out", "{tmp}/exp"], "--frame-stride"
    ),
    "generate-workers-0": Case(
        ["data", "generate", "motion", "--profile", "smoke", "--out", "{tmp}/s", "--workers", "0"],
        "[1, 1024]",
    ),
    "control-workers-0": Case(
        ["control", "biped2d", "--workers", "0", "--out", "{tmp}/c"], "--workers"
    ),
    "control-seconds-0": Case(["control", "biped2d", "--seconds", "0", "--out", "{tmp}/c"], "(0,"),
    "bench-sim-steps-0": Case(["bench", "sim", "--steps", "0"], "--steps"),
    # experiment settings: checked before any file is written or data generated
    "experiment-unknown-method": Case(
        ["experiment", "--methods", "learned", "bogus", "--profile", "smoke", "--out", "{tmp}/x"],
        "bogus",
        owner="runs",
    ),
    "experiment-unknown-task": Case(
        ["experiment", "--tasks", "juggling", "--profile", "smoke", "--out", "{tmp}/x"],
        "juggling",
        owner="runs",
    ),
    "experiment-unknown-robot": Case(
        ["experiment", "--robots", "octopus", "--profile", "smoke", "--out", "{tmp}/x"],
        "octopus",
        owner="runs",
    ),
    "experiment-unknown-profile": Case(
        ["experiment", "--profile", "huge", "--out", "{tmp}/x"], "huge", owner="runs"
    ),
    "experiment-unknown-estimator": Case(
        ["experiment", "--estimator", "guess", "--out", "{tmp}/x"], "guess", owner="runs"
    ),
    "experiment-manual-without-dir": Case(
        ["experiment", "--methods", "manual", "--profile", "smoke", "--out", "{tmp}/x"],
        "--manual-dir",
        owner="runs",
    ),
    "experiment-manual-dir-missing": Case(
        ["experiment", "--methods", "manual", "--manual-dir", "{tmp}/none", "--out", "{tmp}/x"],
        "none",
        owner="runs",
    ),
    "generate-unknown-kind": Case(["data", "generate", "weather", "--out", "{tmp}/s"], "weather"),
    "experiment-out-inside-a-store": Case(
        ["experiment", "--profile", "smoke", "--out", "{tmp}/grasp.zarr/exp"],
        "store",
        store="grasp.zarr",
        owner="runs",
    ),
    "experiment-out-is-a-store": Case(
        ["experiment", "--profile", "smoke", "--out", "{tmp}/grasp.zarr"],
        "store",
        store="grasp.zarr",
        owner="runs",
    ),
    # stores
    "verify-garbage-done-metadata": Case(
        ["data", "verify", "{tmp}/grasp.zarr"],
        ("grasp.zarr", "done"),
        {"grasp.zarr/done/zarr.json": b"{ not json"},
        store="grasp.zarr",
        code=1,  # `data verify` exits 1 when it finds a problem in a store (its --help)
        owner="data",
    ),
    "verify-missing-store": Case(["data", "verify", "{tmp}/nothing.zarr"], "nothing.zarr", code=1),
    # spec files
    "spec-E-1e300": Case(
        ["simulate", "{tmp}/e.toml", "--out", "{tmp}/r.gif"],
        ("material.E", "1e+300"),
        {"e.toml": _spec(E="1e300")},
        owner="spec",
    ),
    "spec-E-1e-300": Case(
        ["simulate", "{tmp}/e.toml", "--out", "{tmp}/r.gif"],
        ("material.E", "1e-300"),
        {"e.toml": _spec(E="1e-300")},
        owner="spec",
    ),
    "spec-amplitude-1e30": Case(
        ["simulate", "{tmp}/a.toml", "--out", "{tmp}/r.gif"],
        ("amplitude", "1e+30"),
        {"a.toml": _spec(amplitude="1e30")},
        owner="spec",
    ),
    "spec-not-utf8": Case(
        ["simulate", "{tmp}/latin1.toml", "--out", "{tmp}/r.gif"],
        "latin1.toml",
        {"latin1.toml": _spec().replace('"slab"', '"sl\xe4b"').encode("latin-1")},
        owner="spec",
    ),
    "spec-missing": Case(["simulate", "{tmp}/nothing.toml"], "nothing.toml"),
    # argparse: no abbreviations; a wrong flag names its subcommand and its --help
    "abbreviated-flag": Case(
        ["demo", "--sec", "0.1", "--out", "{tmp}/d"], ("unrecognized arguments: --sec", "demo")
    ),
    "abbreviated-flag-experiment": Case(
        ["experiment", "--meth", "learned", "--out", "{tmp}/x"], "--meth"
    ),
    "wrong-flag-on-a-subcommand": Case(
        ["data", "generate", "grasp-shape", "--out", "{tmp}/s", "--bogus"],
        ("--bogus", "softsense data generate --help"),
    ),
    "wrong-flag-on-a-nested-subcommand": Case(
        ["bench", "sim", "--bogus"], ("--bogus", "softsense bench sim --help")
    ),
    "missing-argument": Case(["pick", "biped2d"], ("--budget", "softsense pick --help")),
    "bad-choice": Case(
        ["experiment", "--rounding", "nearest", "--out", "{tmp}/x"], "softsense experiment"
    ),
    "unknown-command": Case(["frobnicate"], "frobnicate"),
    # report
    "report-missing-folder": Case(["report", "{tmp}/nothing"], "nothing"),
    "report-empty-folder": Case(["report", "{tmp}/folder"], "--out", {"folder": None}),
    "report-a-file": Case(["report", "{tmp}/file.txt"], "file.txt", FILE),
    "report-unfinished-run": Case(
        ["report", "{tmp}/exp"],
        "none finished",
        {"exp/runs/biped2d/random/tau3/seed0": None},
        owner="runs",
    ),
}
if UNCREATABLE:  # Linux: nothing can be created in /proc, not even by root
    for name, args in {
        "generate-out-in-proc": ["data", "generate", "grasp-shape", "--out", UNCREATABLE],
        "experiment-out-in-proc": ["experiment", "--profile", "smoke", "--out", UNCREATABLE],
        "export-out-in-proc": ["export", "{tmp}/run", "--out", UNCREATABLE],
        "simulate-out-in-proc": ["simulate", "biped2d", "--out", UNCREATABLE + ".gif"],
        "demo-out-in-proc": ["demo", "--out", UNCREATABLE],
        "control-out-in-proc": ["control", "biped2d", "--out", UNCREATABLE],
    }.items():
        CASES[name] = Case(args, "/proc", dict(RUN))


def _write(root: Path, files: dict) -> None:
    for name, content in files.items():
        path = root / name
        if content is None:
            path.mkdir(parents=True, exist_ok=True)
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)


def snapshot(root: Path) -> dict[str, bytes | None]:
    """Every file (its bytes) and folder (None) below ``root``, by relative path."""
    return {
        str(p.relative_to(root)): (None if p.is_dir() else p.read_bytes())
        for p in sorted(root.rglob("*"))
    }


@pytest.mark.parametrize("case", CASES.values(), ids=CASES.keys())
def test_user_mistake_is_one_line_exit_2_nothing_written(case, tmp_path, monkeypatch, capsys):
    if case.store:
        shutil.copytree(_smoke_store(), tmp_path / case.store)
    _write(tmp_path, case.files)
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    args = [a.replace("{tmp}", str(tmp_path)) for a in case.args]

    code = main(args)

    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert code == case.code, (case.owner, captured.err)
    assert len(lines) == 1, (case.owner, captured.err)
    expect = (case.expect,) if isinstance(case.expect, str) else case.expect
    for text in expect:
        assert text.lower() in lines[0].lower(), (case.owner, lines[0])
    assert "Traceback" not in captured.err
    assert snapshot(tmp_path) == before, "the mistake changed the file system"


_STORE: list[Path] = []


def _smoke_store() -> Path:
    """A finished grasp-shape smoke store, made once on first use (rows copy it)."""
    if not _STORE:
        path = Path(tempfile.mkdtemp(prefix="softsense-mistakes-")) / "grasp.zarr"
        _real_generate("grasp-shape", str(path), profile="smoke", workers=1, progress=False)
        _STORE.append(path)
    return _STORE[0]


def test_pick_port_in_use_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen(1)
        port = busy.getsockname()[1]
        code = main(["pick", "biped2d", "--budget", "3", "--port", str(port), "--no-browser"])
    err = capsys.readouterr().err.splitlines()
    assert code == 2 and len(err) == 1
    assert f"127.0.0.1:{port}" in err[0] and "--port" in err[0]
    assert list(tmp_path.iterdir()) == []


def _softsense(*args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "softsense.cli", *args],
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        **kwargs,
    )


def test_verify_into_a_closed_pipe_is_quiet(tmp_path):
    """``softsense data verify STORE | head -0``: no BrokenPipeError traceback, exit 141."""
    store = tmp_path / "grasp.zarr"
    shutil.copytree(_smoke_store(), store)
    proc = _softsense("data", "verify", str(store), stdout=subprocess.PIPE)
    proc.stdout.close()  # the reader goes away before the report is printed
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert err == ""


def test_oversized_spec_file_is_refused_quickly(tmp_path):
    """A 50 MB YAML spec is refused by its size before parsing (it used to hang the parser)."""
    spec = tmp_path / "big.yaml"
    line = "# " + "x" * 98 + "\n"
    with spec.open("w") as f:
        f.write("name: big\ndim: 2\n")
        f.write(line * (50 * 1024 * 1024 // len(line)))
    proc = _softsense("simulate", str(spec), "--out", str(tmp_path / "r.gif"))
    try:
        code = proc.wait(timeout=60)
    finally:
        proc.kill()
    err = proc.stderr.read().decode().splitlines()
    assert code == 2, err
    assert len(err) == 1 and "big.yaml" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.yaml"]
