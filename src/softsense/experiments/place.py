"""``softsense place``: where one robot should carry its tau sensors, end to end.

`place` answers the README's question for one robot (a library name, a ``.toml``/``.yaml``
spec or an ``.stl``/``.obj``/``.ply`` mesh) in three phases, each resumable and each announced
on stderr (a line per phase; the bars of `softsense.data.generate.generate` and
`softsense.experiments.runner.run_grid` on a terminal):

1. **data**: the robot's motion store ``OUT/data/<name>-motion-<profile>.zarr``
   (`softsense.data.generate.generate`, which resumes itself);
2. **grid**: the experiment grid ``OUT/grid`` (`run_grid`, as ``softsense experiment``
   runs it) with the methods `PLACE_METHODS` (learned, random, qr) at the one budget, seeds
   0..K-1, on the profile's split (by restart for `DEFAULT_PROFILE`: ``heldout`` has 18
   restarts; ``smoke`` has 2 and is split by trajectory, which its report says); finished
   runs are skipped, unfinished ones resume;
3. **answer** (`place_answer.write_answer`): of the learned runs, the one with the lowest
   *validation* error (never the test error) gives ``OUT/placement.json``,
   ``OUT/placement.png``, ``OUT/report.md`` / ``OUT/report.html`` (the grid's report under
   the answer) and ``OUT/observer/`` (its ONNX export).

``OUT/place-settings.json`` records what the folder was made for (robot name and fingerprint,
budget, objective, profile, seeds, training settings, mesh options). Rerunning with the same
settings resumes; with other ones it refuses, naming each difference, before anything is
written (`settings_changes`). ``--workers`` may differ between runs: it changes the speed,
never the numbers.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, replace
from pathlib import Path

from .config import GridConfig, RunConfig, RunSettings, run_settings
from .layout import read_json, write_json

__all__ = [
    "DEFAULT_PROFILE",
    "DEFAULT_SEEDS",
    "MESH_OPTIONS",
    "PLACE_METHODS",
    "SETTINGS_FILE",
    "place",
    "settings_changes",
]

#: The methods a placement is compared with: Algorithm 1 against its two standard baselines.
PLACE_METHODS = ("learned", "random", "qr")
#: The motion profile `place` uses by default: 18 restarts, enough to split by restart.
DEFAULT_PROFILE = "heldout"
#: Seeds 0..K-1 of every method (each seed holds out other restarts).
DEFAULT_SEEDS = 3
#: What `place` records of the folder's settings (``OUT/place-settings.json``).
SETTINGS_FILE = "place-settings.json"
#: The options that fill a mesh (`softsense.robots.resolve_robot`), with the CLI's flags.
MESH_OPTIONS = ("spacing", "scale", "youngs", "poisson", "density", "groups", "clamp")


def _say(message: str) -> None:
    """One progress line on stderr."""
    print(f"softsense place: {message}", file=sys.stderr, flush=True)


def _resolve(robot: str | Path, mesh: dict):
    """The `Robot` of ``robot`` (`softsense.robots.resolve_robot`), and whether it is a
    library robot (its name is then what the data and the grid are given)."""
    from ..robots import ROBOTS, is_library_robot, resolve_robot

    resolved = resolve_robot(robot, **mesh)
    library = is_library_robot(resolved)
    if not library and resolved.name in ROBOTS:
        raise ValueError(
            f"{robot} names its robot {resolved.name!r}, a library robot's name; give it "
            "another name (its runs and data are filed under it)"
        )
    return resolved, library


def _check(robot, library: bool, budget: int, profile: str, seeds: int, objective, run):
    """ValueError (one line) for a setting `place` cannot run; returns the motion profile and
    the objective's canonical name (None: the profile's default)."""
    from ..data import motion

    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ValueError(f"--budget must be an integer >= 1 (sensors), got {budget!r}")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"--seeds must be an integer >= 1 (seeds 0..K-1), got {seeds!r}")
    if profile not in motion.PROFILES:
        raise ValueError(
            f"unknown --profile {profile!r}; choose one of {', '.join(motion.PROFILES)}"
        )
    prof = motion.PROFILES[profile]
    candidates = motion.candidate_count(robot, prof)  # a small robot has fewer than the profile
    if budget > candidates:
        raise ValueError(
            f"--budget {budget} exceeds the {candidates} candidate sensors of {robot.name} with "
            f"the {profile!r} profile; choose a budget from 1 to {candidates}"
        )
    if library and robot.name == "gripper2d":
        raise ValueError("gripper2d has grasp datasets, not motion ones; place another robot")
    if robot.num_groups == 0:
        raise ValueError(
            f"robot {robot.name} has no actuator groups: its motion data needs at least one "
            "actuated group (a spec region with group = 0, or --groups K for a mesh)"
        )
    objective = motion.chosen_objective(robot, prof, objective)
    for method in PLACE_METHODS:  # the run settings, as every run of the grid will check them
        RunConfig(robot=robot.name, method=method, budget=budget, seed=0, data="", **asdict(run))
    return prof, objective


def settings_changes(want: dict, have: dict, prefix: str = "") -> list[str]:
    """What differs between the settings `place` would record (``want``) and those a folder
    holds (``have``), one ``name: old -> new`` per setting (``--workers`` is not a setting);
    a table on both sides (``run``, ``mesh_options``) is compared key by key, so a changed
    training setting reads ``run.epochs: 2 -> 3``."""
    changes = []
    for key in sorted(set(want) | set(have)):
        new, old = want.get(key), have.get(key)
        if new == old:
            continue
        if isinstance(new, dict) and isinstance(old, dict):
            changes += settings_changes(new, old, f"{prefix}{key}.")
        else:
            changes.append(f"{prefix}{key}: {json.dumps(old)} -> {json.dumps(new)}")
    return changes


def _claim(out: Path, settings: dict) -> None:
    """Write ``OUT/place-settings.json``, or check an existing one: ValueError naming every
    change when the folder was made for other settings, or when ``out`` holds files that
    `place` did not write."""
    from .validation import check_output_folder

    check_output_folder(out, "--out")
    path = out / SETTINGS_FILE
    if path.is_file():
        try:
            have = read_json(path)
        except (OSError, ValueError) as e:
            raise ValueError(
                f"{path} is unreadable ({e}); delete it or choose another --out"
            ) from None
        changes = settings_changes(settings, have)
        if changes:
            raise ValueError(
                f"--out {out} holds a placement made with other settings ({'; '.join(changes)}); "
                "rerun with those settings to resume it, or choose another --out"
            )
        return
    if out.is_dir() and any(out.iterdir()):
        raise ValueError(
            f"--out {out} is not empty and was not written by softsense place; choose a new "
            "or empty folder"
        )
    out.mkdir(parents=True, exist_ok=True)
    write_json(path, settings)


def place(
    robot,
    budget: int,
    out: str | Path,
    *,
    objective: str | None = None,
    profile: str = DEFAULT_PROFILE,
    seeds: int = DEFAULT_SEEDS,
    run: RunSettings | dict | None = None,
    workers: int | None = None,
    progress: bool = True,
    **mesh,
) -> dict:
    """Generate ``robot``'s motion data, run the grid of `PLACE_METHODS` at ``budget`` and
    write the answer into ``out`` (see the module docstring); returns ``placement.json``'s
    content.

    Args:
        robot: a library name, a spec (``.toml``/``.yaml``/``.yml``) or mesh (``.stl``/
            ``.obj``/``.ply``) path, or a `Robot`.
        budget: tau, the number of sensors, 1 to the profile's candidates.
        objective: the motion objective by name (`softsense.control.open_loop.objective_names`
            of the robot, e.g. ``reach``, ``walk``, ``explore``); None: the profile's default
            (``heldout`` cycles through the robot's objectives).
        profile: the motion profile (`softsense.data.motion.PROFILES`).
        seeds: K, every method runs seeds 0..K-1 (each its own held-out split).
        run: training settings (`RunSettings` or a dict of its fields; None: the defaults).
        workers: processes for data and training (None: one per CPU core).
        progress: bars on stderr (on a terminal); the phase lines are always printed.
        mesh: `MESH_OPTIONS` for a mesh robot (`softsense.robots.resolve_robot`'s options):
            ``spacing`` (m, required), ``scale``, ``youngs`` (Pa), ``poisson``, ``density``
            (kg/m^3), ``groups`` (actuator slabs), ``clamp`` (``bottom`` / ``none``).

    Raises:
        ValueError: (one line) a setting that cannot run, or ``out`` made for other settings;
            nothing is written then.
    """
    from ..data.generate import generate
    from ..robots import robot_fingerprint
    from .place_answer import write_answer
    from .runner import dataset_path, run_grid
    from .tasks import TASKS

    mesh = {k: v for k, v in mesh.items() if v is not None}
    unknown = [k for k in mesh if k not in MESH_OPTIONS]
    if unknown:
        raise ValueError(f"unknown mesh options {unknown}; choose from {', '.join(MESH_OPTIONS)}")
    run = RunSettings() if run is None else run_settings(run)
    body, library = _resolve(robot, mesh)
    prof, objective = _check(body, library, budget, profile, seeds, objective, run)
    out = Path(out)
    settings = {
        "robot": body.name,
        "robot_fingerprint": robot_fingerprint(body),
        "mesh_options": mesh,
        "budget": budget,
        "objective": objective,
        "profile": profile,
        "seeds": seeds,
        "methods": list(PLACE_METHODS),
        "run": asdict(run),
    }
    _claim(out, settings)
    # The grid (re)generates a library robot's store without an objective, and a store made
    # with one differs from that: a library robot with a chosen objective is filed under
    # "<name>-<objective>" as a robot of its own (its store then records its fingerprint).
    data_robot = body.name if library else body
    if library and objective is not None:
        data_robot = replace(body, name=f"{body.name}-{objective}")
    problem = data_robot if isinstance(data_robot, str) else data_robot.name
    grid = GridConfig(
        robots=[problem],
        budgets=[budget],
        methods=list(PLACE_METHODS),
        seeds=seeds,
        profile=profile,
        out=str(out / "grid"),
        data_dir=str(out / "data"),
        run=run,
    )
    store = dataset_path(grid, TASKS["proprioception"], problem)
    _say(
        f"[1/3] motion data: {body.name}, profile {profile} ({prof.restarts} restarts x "
        f"{prof.iterations} iterations), objective {objective or 'the profile default'} -> {store}"
    )
    generate(
        "motion",
        str(store),
        profile=profile,
        robot=data_robot,
        workers=workers,
        progress=None if progress else False,  # None: a bar on a terminal
        objective=objective,
    )
    _say(
        f"[2/3] grid: {', '.join(PLACE_METHODS)} at tau = {budget}, seeds 0..{seeds - 1} -> "
        f"{grid.out}"
    )
    run_grid(grid, workers=workers, progress=progress)
    _say(f"[3/3] answer: the learned run of lowest validation error -> {out}")
    return write_answer(out, grid, problem, body, settings, say=_say)
