"""The local process pool: results per key, and no orphan workers after an interruption."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from softsense.parallel import pool_results

from .parallel_helpers import square

ROOT = Path(__file__).resolve().parents[1]


def test_pool_results_gives_every_key_its_result():
    jobs = {f"k{i}": (i,) for i in range(5)}
    assert dict(pool_results(2, square, jobs)) == {f"k{i}": i * i for i in range(5)}


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie (exited, not yet reaped by its parent) counts as gone.
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.exists() and stat.read_text().split(")")[-1].split()[0] == "Z")


def _wait_for(condition, seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.1)
    return condition()


def test_sigterm_stops_the_workers_too(tmp_path):
    """`kill` on the parent (what a scheduler does) used to leave its workers running."""
    script = (
        "from softsense.parallel import pool_results\n"
        "from tests.parallel_helpers import record_pid_and_sleep\n"
        f"jobs = {{i: ({str(tmp_path)!r}, 120.0) for i in range(2)}}\n"
        "for _ in pool_results(2, record_pid_and_sleep, jobs):\n"
        "    pass\n"
    )
    env = os.environ | {"PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    parent = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, env=env)
    try:
        assert _wait_for(lambda: len(list(tmp_path.glob("*.pid"))) == 2, 60), "workers never ran"
        workers = [int(p.stem) for p in tmp_path.glob("*.pid")]
        assert all(_alive(pid) for pid in workers)
        parent.send_signal(signal.SIGTERM)
        assert parent.wait(timeout=30) != 0  # interrupted, not a clean finish
        assert _wait_for(lambda: not any(_alive(pid) for pid in workers), 30)
    finally:
        parent.kill()
        for p in tmp_path.glob("*.pid"):
            try:
                os.kill(int(p.stem), signal.SIGKILL)
            except ProcessLookupError:
                pass
