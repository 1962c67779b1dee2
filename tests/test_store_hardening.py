"""Issue 15, dataset stores and workers: a kill while a store is created, rerunning `generate`
repairs what `verify` finds, unreadable array metadata, `inspect` on motion stores, and local
workers that end with their parent."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import zarr

from softsense.cli import main
from softsense.data import DatasetError, generate, open_dataset, verify
from softsense.data.inspect import picture, summarize

from .test_parallel import ROOT, _alive, _wait_for

GRASP = {"profile": "smoke", "workers": 1, "progress": False}
MOTION = {"profile": "smoke", "robot": "biped2d", "workers": 1, "progress": False}


def _files(path: Path) -> dict[str, bytes]:
    """Every file under ``path`` (relative name -> bytes)."""
    return {
        str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def grasp_ref(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("hardening") / "grasp"
    generate("grasp-shape", str(path), **GRASP)
    return path


@pytest.fixture(scope="module")
def motion_ref(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("hardening") / "motion"
    generate("motion", str(path), **MOTION)
    return path


@pytest.fixture(scope="module")
def grasp_created(tmp_path_factory) -> Path:
    """The grasp-shape smoke store right after an uninterrupted creation (no items yet)."""
    path = tmp_path_factory.mktemp("hardening") / "created"
    generate("grasp-shape", str(path), max_items=0, **GRASP)
    return path


class SimulatedKill(RuntimeError):
    """Raised in place of a write, as if the process had been killed right there."""


def _kill_at(monkeypatch, target, name: str, k: int, only=lambda *a: True) -> list[int]:
    """Make the ``k``-th call of ``target.name`` that ``only(*args)`` selects raise
    `SimulatedKill` before it writes anything; returns the call counter."""
    original = getattr(target, name)
    calls = [0]

    def wrapper(*args, **kwargs):
        if only(*args):
            calls[0] += 1
            if calls[0] == k:
                raise SimulatedKill(f"killed at call {k}")
        return original(*args, **kwargs)

    monkeypatch.setattr(target, name, wrapper)
    return calls


def _metadata_write(store, key, value) -> bool:
    return key.endswith("zarr.json")


# -- must fix 2: a kill while a store is created ---------------------------------------------


def test_a_kill_at_any_metadata_write_of_a_creation_is_finished_by_the_rerun(
    monkeypatch, tmp_path, grasp_created
):
    """Every write of a ``zarr.json`` (the group, each array, the attributes) is a possible
    kill point: the rerun gives the byte-identical store of an uninterrupted creation, and
    the cut-off store never passes `verify`."""
    want = _files(grasp_created)
    k = 1
    while True:
        path = tmp_path / f"k{k}"
        with monkeypatch.context() as m:
            _kill_at(m, zarr.storage.LocalStore, "set", k, only=_metadata_write)
            try:
                generate("grasp-shape", str(path), max_items=0, **GRASP)
            except SimulatedKill:
                killed = True
            else:
                killed = False
        if not killed:  # k is past the last metadata write of a creation
            break
        with pytest.raises(DatasetError):
            verify(str(path))
        generate("grasp-shape", str(path), max_items=0, **GRASP)
        assert _files(path) == want, f"killed at metadata write {k}"
        k += 1
    assert k > 8  # the group, its 7 arrays and the attributes: each one write


def test_a_kill_at_any_attribute_write_then_rerun_gives_the_uninterrupted_store(
    monkeypatch, tmp_path, motion_ref
):
    """The whole motion smoke dataset after a kill at each write of the group attributes
    (today there is one; Zarr 3 used to rewrite zarr.json once per key)."""
    want = _files(motion_ref)
    for k in range(1, 7):
        path = tmp_path / f"k{k}"
        with monkeypatch.context() as m:
            _kill_at(m, zarr.Group, "update_attributes", k)
            try:
                generate("motion", str(path), **MOTION)
            except SimulatedKill:
                pass
            else:
                break
        assert not open_dataset_ok(path)
        generate("motion", str(path), **MOTION)
        assert _files(path) == want, f"killed at attribute write {k}"
    assert k > 1  # at least one kill happened


def open_dataset_ok(path: Path) -> bool:
    try:
        verify(str(path))
    except DatasetError:
        return False
    return True


def _drop_attributes(path: Path, keep: tuple[str, ...]) -> None:
    g = zarr.open_group(str(path), mode="r+")
    g.attrs.put({k: v for k, v in g.attrs.asdict().items() if k in keep})


@pytest.mark.parametrize(
    "keep, with_items",
    [
        (("schema", "items"), False),  # killed before `settings`: was refused forever
        (("schema", "items", "settings", "fields"), True),  # before `meta`: verified, unusable
    ],
)
def test_a_store_left_with_incomplete_attributes_is_flagged_and_finished(
    tmp_path, grasp_ref, grasp_created, keep, with_items
):
    """Stores an older softsense left after a kill between attribute writes (and, before
    `meta`, a rerun that then generated every item)."""
    ref = grasp_ref if with_items else grasp_created
    path = tmp_path / "store"
    shutil.copytree(ref, path)
    _drop_attributes(path, keep)
    (path / "zarr.0123456789abcdef0123456789abcdef.partial").write_text("{")  # kill in a write
    with pytest.raises(DatasetError, match="missing attribute.*'meta'.*rerun"):
        verify(str(path))
    assert main(["data", "verify", str(path)]) == 1
    generate("grasp-shape", str(path), max_items=None if with_items else 0, **GRASP)
    assert _files(path) == _files(ref)
    assert open_dataset(path).meta["candidate_rest_positions"]


def test_a_foreign_zarr_group_is_never_taken_over(tmp_path):
    path = tmp_path / "theirs"
    g = zarr.open_group(str(path), mode="w")
    g.create_array("foo", shape=(3,), dtype="float32")[:] = 1.0
    before = _files(path)
    with pytest.raises(DatasetError, match="not an unfinished softsense dataset.*not changed"):
        generate("grasp-shape", str(path), max_items=0, **GRASP)
    assert _files(path) == before
    g.attrs.put({"schema": {"kind": "grasp-shape", "version": 1}})  # ours in name only
    before = _files(path)
    with pytest.raises(DatasetError, match="not changed"):
        generate("grasp-shape", str(path), max_items=0, **GRASP)
    assert _files(path) == before


# -- must fix 3: rerunning generate repairs what verify finds ---------------------------------


def _chunk(path: Path, array: str, item: int) -> Path:
    """The chunk file of ``item`` (its first chunk along the item axis) of ``array``."""
    files = sorted(p for p in (path / array / "c" / str(item)).rglob("*") if p.is_file())
    if (path / array / "c" / str(item)).is_file():
        files = [path / array / "c" / str(item)]
    assert files, f"no chunk of item {item} in {array}"
    return files[0]


def test_rerun_regenerates_corrupted_done_grasp_items(tmp_path, grasp_ref):
    path = tmp_path / "grasp"
    shutil.copytree(grasp_ref, path)
    chunk = _chunk(path, "readings", 1)
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF  # a flipped byte
    chunk.write_bytes(bytes(data))
    label = _chunk(path, "label", 2)
    label.write_bytes(label.read_bytes()[:3])  # a truncated chunk
    zarr.open_group(str(path), mode="r+")["object_size"][5] = 0.5  # data not matching its sum
    with pytest.raises(DatasetError, match="checksum mismatch|unreadable"):
        verify(str(path))
    assert main(["data", "generate", "grasp-shape", "--profile", "smoke", "--out", str(path),
                 "--workers", "1"]) == 0  # fmt: skip
    assert verify(str(path))["verified"]
    assert _files(path) == _files(grasp_ref)


def _damage_motion(path: Path, how: str) -> None:
    g = zarr.open_group(str(path), mode="r+")
    if how == "corrupt-then-resumed":
        # Item 0 corrupted, item 1 not done yet (a kill): the resume used to replay item 0's
        # state unchecked and write item 1 from it under a valid checksum.
        g["weights"][0] = np.asarray(g["weights"][0]) + 1.0
        g["done"][1] = 0
    elif how == "earlier-done-flag-removed":  # used to report 3/4 items forever
        g["done"][0] = 0
    elif how == "truncated-chunk":
        chunk = _chunk(path, "adam", 2)
        chunk.write_bytes(chunk.read_bytes()[:5])
    else:
        raise AssertionError(how)


@pytest.mark.parametrize("how", ["corrupt-then-resumed", "earlier-done-flag-removed",
                                 "truncated-chunk"])  # fmt: skip
def test_rerun_repairs_a_motion_store_from_its_first_bad_iteration(tmp_path, motion_ref, how):
    path = tmp_path / "motion"
    shutil.copytree(motion_ref, path)
    _damage_motion(path, how)
    with pytest.raises(DatasetError):
        verify(str(path))
    store = generate("motion", str(path), **MOTION)
    assert store.done_mask().all()
    assert verify(str(path))["verified"]
    assert _files(path) == _files(motion_ref)


def test_a_replayed_iteration_is_checked_even_when_run_alone(tmp_path, motion_ref):
    """`run_restart` (what a worker or a Ray task runs) checks what it replays by itself."""
    from softsense.data.motion import PROFILES, run_restart

    path = tmp_path / "motion"
    shutil.copytree(motion_ref, path)
    _damage_motion(path, "corrupt-then-resumed")
    assert run_restart(str(path), "biped2d", PROFILES["smoke"], 0, 0) == 2  # both redone
    assert _files(path) == _files(motion_ref)


# -- unreadable array metadata ------------------------------------------------------------------


@pytest.mark.parametrize("array", ["done", "readings"])
def test_garbage_array_metadata_is_named_by_verify_and_repaired_by_generate(
    tmp_path, motion_ref, capsys, array
):
    path = tmp_path / "motion"
    shutil.copytree(motion_ref, path)
    (path / array / "zarr.json").write_text("this is not JSON")
    with pytest.raises(DatasetError, match=rf"{path}.*array '{array}' has unreadable metadata"):
        verify(str(path))
    capsys.readouterr()
    assert main(["data", "verify", str(path)]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "softsense data generate" in err
    generate("motion", str(path), **MOTION)
    assert _files(path) == _files(motion_ref)


# -- inspect on both kinds ------------------------------------------------------------------


@pytest.mark.parametrize("which", ["grasp", "motion"])
def test_inspect_summarizes_and_pictures_grasp_and_motion_stores(
    tmp_path, grasp_ref, motion_ref, capsys, which
):
    path = grasp_ref if which == "grasp" else motion_ref
    png = picture(str(path), tmp_path / "p.png")  # motion stores: KeyError 'label' before
    assert iio.imread(png).std() > 1.0
    summary = summarize(str(path))
    assert summary["done"] == summary["items"] > 0
    assert set(summary["channels"]) == set(open_dataset(path).meta["channels"])
    if which == "grasp":
        assert sum(summary["class_counts"].values()) == summary["items"]
    else:
        lo, hi = summary["loss_range"]
        assert np.isfinite(lo) and lo <= hi and summary["restarts"] == 2
    capsys.readouterr()
    assert main(["data", "inspect", str(path), "--picture", str(tmp_path / "cli.png")]) == 0
    assert json.loads(capsys.readouterr().out.rsplit("\nwrote ", 1)[0])["kind"] == summary["kind"]


# -- must fix 5: workers end with their parent ------------------------------------------------


def _children(pid: int) -> list[int]:
    """Pids of the live processes whose parent is ``pid`` (Linux /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


POOL_SCRIPT = """
import sys
from softsense.parallel import pool_results
from tests.parallel_helpers import record_pid_and_sleep
jobs = {i: (sys.argv[1], 120.0) for i in range(2)}
for _ in pool_results(2, record_pid_and_sleep, jobs):
    pass
"""

EXECUTOR_SCRIPT = """
import sys
from softsense.parallel import local_executor
from tests.parallel_helpers import record_pid_and_sleep
with local_executor(2) as pool:
    for f in [pool.submit(record_pid_and_sleep, sys.argv[1], 120.0) for _ in range(2)]:
        f.result()
"""


@pytest.mark.parametrize("script", [POOL_SCRIPT, EXECUTOR_SCRIPT], ids=["pool", "executor"])
def test_workers_exit_soon_after_a_kill_9_of_their_parent(tmp_path, script):
    """`pool_results` (grasp items, experiment grids) and `local_executor` (motion restarts):
    after SIGKILL of the parent, no worker, nor the resource tracker, stays behind."""
    env = os.environ | {"PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    parent = subprocess.Popen([sys.executable, "-c", script, str(tmp_path)], cwd=ROOT, env=env)
    spawned: list[int] = []
    try:
        assert _wait_for(lambda: len(list(tmp_path.glob("*.pid"))) == 2, 60), "workers never ran"
        workers = [int(p.stem) for p in tmp_path.glob("*.pid")]
        spawned = sorted(set(_children(parent.pid)) | set(workers))
        assert set(workers) <= set(spawned) and all(_alive(pid) for pid in workers)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=30)
        assert _wait_for(lambda: not any(_alive(pid) for pid in spawned), 15), [
            pid for pid in spawned if _alive(pid)
        ]
    finally:
        parent.kill()
        for pid in spawned:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def _spawn_workers(pid: int) -> list[int]:
    out = []
    for child in _children(pid):
        try:
            cmd = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmd:
            out.append(child)
    return out


def test_motion_generation_workers_stop_after_a_kill_9_of_the_cli(tmp_path):
    """The case seen: after kill -9 of `softsense data generate motion`, its workers went on
    writing into the store."""
    path = tmp_path / "motion"
    args = ["data", "generate", "motion", "--robot", "biped2d", "--profile", "quick",
            "--out", str(path), "--workers", "2"]  # fmt: skip
    cli = subprocess.Popen(
        [sys.executable, "-m", "softsense.cli", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    spawned: list[int] = []
    try:
        assert _wait_for(lambda: len(_spawn_workers(cli.pid)) == 2, 60), "no workers"
        spawned = _children(cli.pid)
        cli.send_signal(signal.SIGKILL)
        cli.wait(timeout=30)
        assert _wait_for(lambda: not any(_alive(pid) for pid in spawned), 15), [
            pid for pid in spawned if _alive(pid)
        ]
        assert open_dataset(path).done_mask().sum() < open_dataset(path).items
    finally:
        cli.kill()
        for pid in spawned:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
