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
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .. import __version__
from ..parallel import local_executor, pool_results, ray_results
from ..robots import (
    ROBOTS,
    Robot,
    is_library_robot,
    make_robot,
    resolve_robot,
    robot_fingerprint,
)
from ..robots.resolve import MESH_SUFFIXES, SPEC_SUFFIXES
from . import disturbed, grasp, motion
from .store import DatasetError, DatasetStore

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
    robot: str | Path | Robot | None = None,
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
        robot: (motion) the robot whose motions are generated: a library name, a spec file
            (``.toml``/``.yaml``/``.yml``), a mesh file (``.stl``/``.obj``/``.ply``; build it
            with `softsense.robots.resolve_robot` to give its spacing and other options) or a
            `Robot`. A library robot's store records its name; any other robot's also its
            `softsense.robots.robot_fingerprint` (``settings["robot_fingerprint"]``) and its
            body (``meta["body_rest_positions"]``), and resuming with another robot refuses.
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
        # The simulator stores H = F - I since issue 19 (float32 keeps small strains): a store
        # made before reads other numbers, so it is not resumed with this code.
        "sim_state": "H = F - I",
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


def _motion_robot(robot: str | Path | Robot | None) -> tuple[Robot, str | Robot, dict]:
    """(the robot, what the workers build it from, the settings that name it) of a motion
    dataset: a library robot (by name, or a `Robot` equal to it) is named by its name only,
    so its stores keep the settings they always had; any other robot (a spec or mesh file, a
    `Robot`) by its name and `robot_fingerprint`, and the workers get the `Robot` itself (it
    pickles, for a process pool and for Ray)."""
    if robot is not None:
        library = isinstance(robot, str) and robot in ROBOTS
        built = make_robot(robot) if library else resolve_robot(robot)
        library = library or is_library_robot(built)
    if robot is None or (library and built.name == "gripper2d"):
        choices = ", ".join(r for r in ROBOTS if r != "gripper2d")
        raise ValueError(
            f"motion datasets need --robot: a library robot ({choices}), a spec file "
            f"({', '.join(SPEC_SUFFIXES)}) or a mesh file ({', '.join(MESH_SUFFIXES)}); "
            f"got {robot if robot is None else built.name!r}"
        )
    if library:
        return built, built.name, {"robot": built.name}
    if built.num_groups == 0:
        raise ValueError(
            f"robot {built.name!r} has no actuator groups, and motion data optimises their "
            "controllers: give it some (a spec region's group = 0, 1, ...; --groups for a mesh)"
        )
    return built, built, {"robot": built.name, "robot_fingerprint": robot_fingerprint(built)}


def _check_same_robot(out: str, settings: dict) -> None:
    """A one-line `DatasetError` when ``out`` already holds motion data of another robot (a
    different name or `robot_fingerprint`), saying what differs and what to do; anything
    else is left to `DatasetStore.create_or_resume`."""
    try:
        import zarr

        have = dict(zarr.open_group(out, mode="r").attrs).get("settings")
    except Exception:  # no store there, or not a readable one: create_or_resume decides
        return
    if not isinstance(have, dict) or have.get("kind") != "motion":
        return
    keys = ("robot", "robot_fingerprint")
    stored, asked = ([d.get(k) for k in keys] for d in (have, settings))
    if stored == asked:
        return

    def named(name, fingerprint) -> str:
        return f"{name!r} ({fingerprint or 'the library robot'})"

    what = []
    if stored[0] != asked[0]:
        what.append("its name")
    if stored[1] != asked[1]:
        what.append("its particles, groups, clamps, materials or frequency (fingerprint)")
    raise DatasetError(
        f"{out} holds motion data of robot {named(*stored)}, not of {named(*asked)}: "
        f"{' and '.join(what)} differ; it was not changed. Resume with the robot it was "
        "made with, or choose another --out (or delete it) to start anew"
    )


def _generate_motion(
    out: str,
    robot_ref: str | Path | Robot | None,
    profile: str | motion.MotionProfile,
    seed: int,
    workers: int | None,
    progress: bool | None,
    ray: str | None = None,
    objective: str | None = None,
) -> DatasetStore:
    if isinstance(profile, motion.MotionProfile):
        prof = profile
    elif profile in motion.PROFILES:
        prof = motion.PROFILES[profile]
    else:
        raise ValueError(f"unknown profile {profile!r}; choose one of {', '.join(motion.PROFILES)}")
    robot, worker_robot, named = _motion_robot(robot_ref)
    if prof.disturbed:
        disturbed.check_disturbed_robot(robot, prof.name)  # walkers only, before any write
    objective = motion.chosen_objective(robot, prof, objective)  # None: the default
    settings = {
        "kind": "motion",
        **named,
        "profile": motion.profile_settings(prof),
        "seed": seed,
        "softsense": __version__,
        "generator": "sinusoid-basis backtracking Adam v2",
        # The simulator stores H = F - I since issue 19 (float32 keeps small strains): a store
        # made before reads other numbers, so it is not resumed with this code.
        "sim_state": "H = F - I",
        # Only a chosen objective is recorded: the default stores stay as they were. The
        # workers read it from here (`motion.run_restart`).
        **({"objective": objective} if objective is not None else {}),
        # Only a disturbed profile records how its restarts' scenarios are chosen.
        **({"disturbances": disturbed.MIX} if prof.disturbed else {}),
    }
    _check_same_robot(str(out), settings)
    store = DatasetStore.create_or_resume(
        out,
        "motion",
        motion.item_count(prof),
        motion.fields(robot, prof),
        settings,
        # A user robot's store keeps its body: figures draw it (no library to rebuild it from).
        motion.dataset_meta(
            robot, prof, objective, body=not isinstance(worker_robot, str), seed=seed
        ),
    )
    valid = _recheck(store).reshape(prof.restarts, prof.iterations)
    todo = [r for r in range(prof.restarts) if not valid[r].all()]
    bar = tqdm(
        total=store.items,
        # A restart resumes after its last good iteration of an unbroken run from the first.
        initial=int(sum(np.cumprod(v).sum() for v in valid)),
        desc=f"motion {robot.name} ({prof.name})",
        unit="rollout",
        file=sys.stderr,
        disable=None if progress is None else not progress,
    )
    workers = min(workers or mp.cpu_count(), max(1, len(todo)))
    try:
        if ray is not None:
            jobs = {r: (store.path, worker_robot, prof, seed, r) for r in todo}
            for _, written in ray_results(ray, motion.run_restart, jobs):
                bar.update(written)
        elif workers <= 1:
            for r in todo:
                bar.update(motion.run_restart(store.path, worker_robot, prof, seed, r))
        else:
            # Restarts are independent; each worker writes its own items (one chunk per item,
            # so no two processes ever write the same file).
            # Workers end themselves when this process dies (kill -9 included).
            with local_executor(workers) as pool:
                pending = [
                    pool.submit(motion.run_restart, store.path, worker_robot, prof, seed, r)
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
