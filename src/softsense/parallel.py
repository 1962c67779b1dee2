"""Scale-out helpers shared by data generation and experiment sweeps: Ray tasks and a spawn-
based local process pool (Warp and torch are not fork-safe)."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait


def ray_results(address: str, fn: Callable, jobs: dict) -> Iterator[tuple[object, object]]:
    """Run ``fn(*args)`` for every ``key: args`` of ``jobs`` as Ray tasks; yield
    ``(key, result)`` as they finish. ``address``: a cluster address, ``auto`` or ``local``."""
    import ray

    if not ray.is_initialized():
        ray.init(
            address=None if address == "local" else address,
            include_dashboard=False,
            log_to_driver=False,
        )
    remote = ray.remote(fn)
    pending = {remote.remote(*args): key for key, args in jobs.items()}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        for ref in ready:
            yield pending.pop(ref), ray.get(ref)


def pool_results(workers: int, fn: Callable, jobs: dict) -> Iterator[tuple[object, object]]:
    """The same over a local pool of ``workers`` spawned processes (in this process if 1)."""
    if workers <= 1 or len(jobs) <= 1:
        for key, args in jobs.items():
            yield key, fn(*args)
        return
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        pending = {pool.submit(fn, *args): key for key, args in jobs.items()}
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                yield pending.pop(fut), fut.result()
