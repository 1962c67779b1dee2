"""Store helpers of the data tests: the fields a motion store has, and a `softsense data generate`
run in a subprocess SIGKILLed mid-way."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import zarr

#: The per-item fields of a motion store of a fixed-controller profile (smoke, quick, paper),
#: in store order: what every such store has had since the format was written.
MOTION_ITEM_FIELDS = (
    "readings",
    "target_x",
    "target_v",
    "com",
    "com_v",
    "time",
    "restart",
    "iteration",
    "loss",
    "weights",
    "adam",
)


def kill_after_first_item(args: list[str], store_path, timeout: float = 180.0) -> int:
    """Run ``softsense ARGS`` and kill -9 it as soon as one item is done; returns how many
    items were done at the kill (the caller checks that this is fewer than all)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "softsense.cli", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + timeout
    try:
        while time.time() < deadline and proc.poll() is None:
            try:
                done = int(np.asarray(zarr.open_group(str(store_path), mode="r")["done"][:]).sum())
            except Exception:  # the store is still being created
                done = 0
            if done >= 1:
                os.kill(proc.pid, signal.SIGKILL)
                return done
            time.sleep(0.005)
        raise AssertionError("the generation finished (or hung) before it could be killed")
    finally:
        proc.wait(timeout=60)


def assert_stores_identical(path_a, path_b) -> None:
    """Every field, the checksums and the done flags of two stores are byte-identical."""
    from softsense.data import open_dataset

    a, b = open_dataset(path_a), open_dataset(path_b)
    names = [*a.fields, "checksum", "done"]
    assert list(a.fields) == list(b.fields)
    for name in names:
        assert a.load(name).tobytes() == b.load(name).tobytes(), name
