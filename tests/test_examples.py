"""The examples double as smoke tests of the public API; the benchmark entry points say what
they are doing while they run (and only where someone is watching)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from softsense.bench.sim_bench import run_sim_benchmark

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_gradient_descent_on_actuation_makes_the_crawler_walk():
    history = _load("differentiable_rollout").main(iterations=4)
    assert history[-1] > history[0] + 0.01  # at least 1 cm further after 3 Adam steps


def _phase_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("bench sim 2D:")]


def test_bench_sim_announces_each_phase_on_stderr(capsys):
    r = run_sim_benchmark(dim=2, steps=2, backward_steps=2, repeats=1, peer=False, progress=True)
    out, err = capsys.readouterr()
    lines = _phase_lines(err)
    assert [line.split(" ", 4)[3] for line in lines[:-1]] == ["[1/4]", "[2/4]", "[3/4]", "[4/4]"]
    assert "compiling" in lines[0] and "forward: best of 1 runs of 2 steps" in lines[1]
    assert "forward+backward" in lines[2] and "forward+backward" in lines[3]
    assert lines[-1].startswith("bench sim 2D: done")
    assert not _phase_lines(out)  # stdout stays the result's (e.g. --json)
    assert r["forward_pps"] > 0 and r["backward_pps"] > 0


def test_bench_sim_is_quiet_when_stderr_is_not_a_terminal(capsys):
    run_sim_benchmark(dim=2, steps=2, backward_steps=2, repeats=1, peer=False)  # progress=None
    out, err = capsys.readouterr()
    assert not _phase_lines(err) and not _phase_lines(out)
