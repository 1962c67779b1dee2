"""Scale-out helpers shared by data generation and experiment sweeps: Ray tasks and a spawn-
based local process pool (Warp and torch are not fork-safe)."""

from __future__ import annotations

import multiprocessing as mp
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager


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
    """The same over a local pool of ``workers`` spawned processes (in this process if 1).

    If the loop is interrupted -- Ctrl-C, SIGTERM (e.g. ``kill``, a cluster's time limit), an
    exception in a job, or the consumer stopping -- the workers are terminated at once. Why:
    a SIGTERM used to kill only this process and leave its workers running their jobs as
    orphans, which then raced a restarted grid for the same run folders (seen in practice).
    Jobs that write checkpoints (training runs, dataset items) resume when rerun."""
    if workers <= 1 or len(jobs) <= 1:
        for key, args in jobs.items():
            yield key, fn(*args)
        return
    with _sigterm_unwinds():
        pool = mp.get_context("spawn").Pool(workers)
        try:
            yield from pool.imap_unordered(_keyed, [(key, fn, args) for key, args in jobs.items()])
            pool.close()
        except BaseException:
            pool.terminate()
            raise
        finally:
            pool.join()


def _keyed(job: tuple) -> tuple[object, object]:
    key, fn, args = job
    return key, fn(*args)


@contextmanager
def _sigterm_unwinds():
    """While active, SIGTERM raises KeyboardInterrupt (so ``finally`` blocks run) instead of
    ending the process on the spot. Only the main thread may set signal handlers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
