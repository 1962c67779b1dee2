"""Generate a dataset into a store, resumably, in a local process pool or on Ray.

Every item is computed from its own seed, in whichever worker gets it. Grasp items are
written by the main process as soon as they arrive; a motion restart (a sequence of dependent
optimisation iterations) runs in one worker, which writes its own items (one chunk file per
item, so writers never collide). The store is identical for any number of workers, and a run
that is interrupted (Ctrl-C, kill -9, power loss) continues where it stopped when the same
command is run again.

Rerunning also repairs: every done item's checksum is checked first, and an item that fails it
(a flipped byte, a truncated chunk) is regenerated -- for a motion restart, from its first bad or
missing iteration on, since every later iteration builds on the earlier ones.
"""

from __future__ import annotations

import multiprocessing as mp
import sys
from concurrent.futures import FIRST_COMPLETED, wait

import numpy as np
from tqdm import tqdm

from .. import __version__
from ..parallel import local_executor, pool_results, ray_results
from ..robots import ROBOTS, make_robot
from . import grasp, motion
from .store import DatasetStore

KINDS = ("motion", "grasp-shape", "grasp-stiffness")


def _grasp_item(kind: str, profile: grasp.GraspProfile, params: dict):
    # Warp's verbosity is set where softsense.sim is imported (sim.warp_config), also in
    # spawned workers; setting it here again would override `softsense --verbose`.
    return grasp.simulate_item(kind, profile, params)


def generate(
    kind: str,
    out: str,
    profile: str | motion.MotionProfile = "quick",
    seed: int = 0,
    workers: int | None = None,
    progress: bool | None = None,
    max_items: int | None = None,
    robot: str | None = None,
    ray: str | None = None,
    objective: str | None = None,
) -> DatasetStore:
    """Generate (or finish generating) dataset ``kind`` with ``profile`` into ``out``.

    Args:
        kind: ``motion``, ``grasp-shape`` or ``grasp-stiffness``.
        profile: a profile name of the kind (`motion.PROFILES`, `grasp.PROFILES`), or for
            ``motion`` a `motion.MotionProfile` itself (a custom size, e.g. in tests).
        workers: processes (default: one per CPU core); 1 runs in this process.
        progress: draw a progress bar on stderr: True, False, or None (default) to draw it
            only when stderr is a terminal.
        max_items: (grasp) stop after writing this many new items.
        robot: (motion) the library robot whose motions are generated.
        ray: run the items as Ray tasks: a cluster address, ``auto`` (the running cluster, or
            the Ray instance this process already started), or ``local`` (start one here).
            The store path must then be visible to every node (shared or object storage).
        objective: (motion) the robot's objective by name
            (`softsense.control.open_loop.objective_names`, e.g. ``explore``; None: the
            default); with a ``vary`` profile every restart has it (nothing else cycles).

    Returns:
        The open store.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown dataset kind {kind!r}; choose one of {', '.join(KINDS)}")
    if kind == "motion":
        return _generate_motion(out, robot, profile, seed, workers, progress, ray, objective)
    if objective is not None:
        raise ValueError(f"--objective is for motion datasets; {kind} has none")
    if profile not in grasp.PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose one of {', '.join(grasp.PROFILES)}")
    prof = grasp.PROFILES[profile]
    n = grasp.item_count(kind, prof)
    settings = {
        "kind": kind,
        "profile": grasp.profile_settings(kind, prof),
        "seed": seed,
        "softsense": __version__,
        "generator": "grasp closing trajectory v1",
    }
    store = DatasetStore.create_or_resume(
        out, kind, n, grasp.fields(prof), settings, grasp.dataset_meta(prof)
    )
    valid = _recheck(store)
    todo = [i for i in range(n) if not valid[i]]
    initial = n - len(todo)
    if max_items is not None:
        todo = todo[:max_items]
    params = {i: grasp.item_params(kind, prof, seed, i) for i in todo}
    bar = tqdm(
        total=n,
        initial=initial,
        desc=f"{kind} ({profile})",
        unit="sim",
        file=sys.stderr,
        disable=None if progress is None else not progress,
    )
    workers = workers or mp.cpu_count()
    try:
        jobs = {i: (kind, prof, params[i]) for i in todo}
        if ray is not None:
            results = ray_results(ray, _grasp_item, jobs)
        else:
            results = pool_results(workers, _grasp_item, jobs)
        for i, item in results:  # written by this process as they arrive
            store.write_item(i, item)
            bar.update(1)
    finally:
        bar.close()
    return store


def _recheck(store: DatasetStore) -> np.ndarray:
    """Check the checksum of every done item; the done flag of an item that fails is cleared
    (so it is regenerated), with a note on stderr. Returns the (items,) mask of good items."""
    valid, bad = store.recheck()
    if bad:
        print(
            f"softsense: {len(bad)} done items of {store.path} fail their checksum or cannot be "
            f"read (first: {bad[:5]}); regenerating them",
            file=sys.stderr,
        )
    return valid


def _generate_motion(
    out: str,
    robot_name: str | None,
    profile: str | motion.MotionProfile,
    seed: int,
    workers: int | None,
    progress: bool | None,
    ray: str | None = None,
    objective: str | None = None,
) -> DatasetStore:
    if robot_name not in ROBOTS or robot_name == "gripper2d":
        choices = ", ".join(r for r in ROBOTS if r != "gripper2d")
        raise ValueError(f"motion datasets need --robot, one of {choices}; got {robot_name!r}")
    if isinstance(profile, motion.MotionProfile):
        prof = profile
    elif profile in motion.PROFILES:
        prof = motion.PROFILES[profile]
    else:
        raise ValueError(f"unknown profile {profile!r}; choose one of {', '.join(motion.PROFILES)}")
    robot = make_robot(robot_name)
    objective = motion.chosen_objective(robot, prof, objective)  # None: the default
    settings = {
        "kind": "motion",
        "robot": robot_name,
        "profile": motion.profile_settings(prof),
        "seed": seed,
        "softsense": __version__,
        "generator": "sinusoid-basis backtracking Adam v2",
        # Only a chosen objective is recorded: the default stores stay as they were. The
        # workers read it from here (`motion.run_restart`).
        **({"objective": objective} if objective is not None else {}),
    }
    store = DatasetStore.create_or_resume(
        out,
        "motion",
        motion.item_count(prof),
        motion.fields(robot, prof),
        settings,
        motion.dataset_meta(robot, prof, objective),
    )
    valid = _recheck(store).reshape(prof.restarts, prof.iterations)
    todo = [r for r in range(prof.restarts) if not valid[r].all()]
    bar = tqdm(
        total=store.items,
        # A restart resumes after its last good iteration of an unbroken run from the first.
        initial=int(sum(np.cumprod(v).sum() for v in valid)),
        desc=f"motion {robot_name} ({prof.name})",
        unit="rollout",
        file=sys.stderr,
        disable=None if progress is None else not progress,
    )
    workers = min(workers or mp.cpu_count(), max(1, len(todo)))
    try:
        if ray is not None:
            jobs = {r: (store.path, robot_name, prof, seed, r) for r in todo}
            for _, written in ray_results(ray, motion.run_restart, jobs):
                bar.update(written)
        elif workers <= 1:
            for r in todo:
                bar.update(motion.run_restart(store.path, robot_name, prof, seed, r))
        else:
            # Restarts are independent; each worker writes its own items (one chunk per item,
            # so no two processes ever write the same file).
            # Workers end themselves when this process dies (kill -9 included).
            with local_executor(workers) as pool:
                pending = [
                    pool.submit(motion.run_restart, store.path, robot_name, prof, seed, r)
                    for r in todo
                ]
                while pending:
                    finished, rest = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        fut.result()  # re-raise a worker's error here
                    pending = list(rest)
                    bar.n = int(store.done_mask().sum())
                    bar.refresh()
    finally:
        bar.close()
    return store
