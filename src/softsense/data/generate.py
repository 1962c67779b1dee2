"""Generate a dataset into a store, resumably, in a local process pool.

Every item is computed from its own seed, in whichever worker gets it, and written by the main
process as soon as it arrives: the store is identical for any number of workers, and a run
that is interrupted (Ctrl-C, kill -9, power loss) continues where it stopped when the same
command is run again.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict

from tqdm import tqdm

from .. import __version__
from . import grasp
from .store import DatasetStore

KINDS = ("grasp-shape", "grasp-stiffness")


def _grasp_item(kind: str, profile: grasp.GraspProfile, params: dict):
    import warp as wp

    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING
    return grasp.simulate_item(kind, profile, params)


def generate(
    kind: str,
    out: str,
    profile: str = "quick",
    seed: int = 0,
    workers: int | None = None,
    progress: bool = True,
    max_items: int | None = None,
) -> DatasetStore:
    """Generate (or finish generating) dataset ``kind`` with ``profile`` into ``out``.

    Args:
        kind: ``grasp-shape`` or ``grasp-stiffness``.
        workers: processes (default: one per CPU core); 1 runs in this process.
        max_items: stop after writing this many new items (for tests of resumption).

    Returns:
        The open store.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown dataset kind {kind!r}; choose one of {', '.join(KINDS)}")
    if profile not in grasp.PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose one of {', '.join(grasp.PROFILES)}")
    prof = grasp.PROFILES[profile]
    n = grasp.item_count(kind, prof)
    settings = {
        "kind": kind,
        "profile": asdict(prof),
        "seed": seed,
        "softsense": __version__,
        "generator": "grasp closing trajectory v1",
    }
    store = DatasetStore.create_or_resume(
        out, kind, n, grasp.fields(prof), settings, grasp.dataset_meta(prof)
    )
    done = store.done_mask()
    todo = [i for i in range(n) if not done[i]]
    if max_items is not None:
        todo = todo[:max_items]
    params = {i: grasp.item_params(kind, prof, seed, i) for i in todo}
    bar = tqdm(
        total=n,
        initial=n - len([i for i in range(n) if not done[i]]),
        desc=f"{kind} ({profile})",
        unit="sim",
        file=sys.stderr,
        disable=not progress,
    )
    workers = workers or mp.cpu_count()
    try:
        if workers <= 1 or len(todo) <= 1:
            for i in todo:
                store.write_item(i, _grasp_item(kind, prof, params[i]))
                bar.update(1)
        else:
            ctx = mp.get_context("spawn")  # Warp and torch are not fork-safe
            with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
                pending = {pool.submit(_grasp_item, kind, prof, params[i]): i for i in todo}
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        store.write_item(pending.pop(fut), fut.result())
                        bar.update(1)
    finally:
        bar.close()
    return store
