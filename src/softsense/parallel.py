"""Scale-out helpers shared by data generation and experiment sweeps: Ray tasks and spawn-
based local process pools (Warp and torch are not fork-safe).

Every local worker ends itself soon after its parent process dies, however the parent died
(``kill -9`` included): see `exit_with_parent`. Ray tasks are Ray's business.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager

#: Exit status of a worker that ended itself because its parent died.
ORPHAN_EXIT_CODE = 75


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
        pool = mp.get_context("spawn").Pool(workers, initializer=exit_with_parent)
        try:
            yield from pool.imap_unordered(_keyed, [(key, fn, args) for key, args in jobs.items()])
            pool.close()
        except BaseException:
            pool.terminate()
            raise
        finally:
            pool.join()


def local_executor(workers: int) -> ProcessPoolExecutor:
    """A `ProcessPoolExecutor` of ``workers`` spawned processes that end with their parent
    (`exit_with_parent`); for callers that submit jobs and poll, e.g. to show progress."""
    return ProcessPoolExecutor(
        max_workers=workers, mp_context=mp.get_context("spawn"), initializer=exit_with_parent
    )


def exit_with_parent(poll_s: float = 0.5) -> None:
    """Pool initializer: a daemon thread ends this process (``os._exit``) once its parent has
    died, within about ``poll_s`` seconds.

    Why: a ``kill -9`` of the CLI used to leave its spawn workers (and, through them, the
    multiprocessing resource tracker) running for minutes, still writing into the dataset store
    or run folder the next command then resumed. The thread waits on the parent's sentinel
    (`multiprocessing.parent_process`: a pipe the parent holds on POSIX, its process handle on
    Windows), and on POSIX also checks that the parent pid has not changed (re-parenting), in
    case the sentinel is not available. In a process that is not a multiprocessing child it
    only watches the parent pid.
    """
    parent = mp.parent_process()
    ppid = os.getppid()
    sentinel = getattr(parent, "sentinel", None)

    def watch() -> None:
        while True:
            if sentinel is not None:
                try:
                    if mp.connection.wait([sentinel], timeout=poll_s):
                        break
                except OSError:  # the sentinel cannot be waited on: fall back to the pid
                    time.sleep(poll_s)
            else:
                time.sleep(poll_s)
            if os.name == "posix" and os.getppid() != ppid:
                break
        os._exit(ORPHAN_EXIT_CODE)

    threading.Thread(target=watch, name="softsense-exit-with-parent", daemon=True).start()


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
