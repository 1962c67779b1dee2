"""Jobs for the process-pool tests (importable by spawned workers)."""

from __future__ import annotations

import os
import time
from pathlib import Path


def record_pid_and_sleep(folder: str, seconds: float) -> int:
    """Write this worker's pid into ``folder``, then sleep ``seconds``; returns the pid."""
    (Path(folder) / f"{os.getpid()}.pid").write_text("")
    time.sleep(seconds)
    return os.getpid()


def square(x: int) -> int:
    return x * x
