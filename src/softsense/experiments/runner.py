"""Run an experiment grid: datasets first (generated or reused), then every run not yet done,
in a local process pool or on Ray. A run's folder is written by the worker that trains it;
finished runs (``done`` file) are skipped, unfinished ones resume from their checkpoint, so an
interrupted grid continues where it stopped when the same command is run again.

Every setting is checked (`validation.validate_grid`) before a file is written or data is
generated. A run whose checkpoint cannot be read (truncated, refused, of another network) is
named in a warning line, its checkpoint kept aside as ``checkpoint.pt.corrupt-<n>``, and it
trains from scratch while the grid goes on (`train.train_run` with
``bad_checkpoint="retrain"``). However the grid ends, it leaves ``OUT/archive/`` (`archive`:
the metrics of every finished run, from which ``softsense report OUT/archive --format
markdown`` prints the tables)."""

from __future__ import annotations

import multiprocessing as mp
import sys
from dataclasses import asdict
from pathlib import Path

from ..parallel import pool_results, ray_results
from ..placement.methods import ABLATIONS, FULL, LEARNED, MANUAL, METHODS, make_method
from ..text import one_line
from .config import GridConfig, RunConfig, run_settings
from .layout import is_done, read_json, run_dir, write_json
from .tasks import TASKS, LearningTask
from .validation import validate_grid


def dataset_path(grid: GridConfig, task: LearningTask, problem: str) -> Path:
    """Where the grid's dataset of ``problem`` (a robot for proprioception, or a grasp task)
    of ``task`` lives (`LearningTask.dataset_file`)."""
    base = Path(grid.data_dir) if grid.data_dir else Path(grid.out) / "data"
    return base / task.dataset_file(problem, grid.profile)


def _problems(grid: GridConfig) -> list[tuple[LearningTask, str, str]]:
    """(task, robot, problem) of every problem of the grid (`LearningTask.problems`)."""
    unknown = [t for t in grid.tasks if t not in TASKS]
    if unknown:
        raise ValueError(f"unknown tasks {unknown}; choose from {', '.join(TASKS)}")
    return [
        (TASKS[name], robot, problem)
        for name in grid.tasks
        for robot, problem in TASKS[name].problems(grid.robots)
    ]


def plan_runs(grid: GridConfig) -> list[RunConfig]:
    """Every run of the grid; ``full`` once per problem and seed, with budget N (all the
    profile's candidates). Learned runs come first: they take longest, so the pool's tail is
    short."""
    unknown = [m for m in grid.methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown methods {unknown}; choose from {', '.join(METHODS)}")
    if grid.seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {grid.seeds}")
    runs = []
    order = sorted(grid.methods, key=lambda m: m not in (LEARNED, *ABLATIONS))
    for task, robot, problem in _problems(grid):
        settings = task.settings(asdict(run_settings(grid.run)))
        candidates = task.candidates(grid.profile)
        data = str(dataset_path(grid, task, problem))
        for method in order:
            budgets = [candidates] if method == FULL else grid.budgets
            for budget in budgets:
                for seed in range(grid.seeds):
                    manual = None
                    if method == MANUAL:
                        manual = str(_manual_file(grid, problem, budget))
                    runs.append(
                        RunConfig(
                            robot=robot,
                            method=method,
                            budget=budget,
                            seed=seed,
                            data=data,
                            task=task.name,
                            manual=manual,
                            **settings,
                        )
                    )
    return runs


def _manual_file(grid: GridConfig, problem: str, budget: int) -> Path:
    if not grid.manual_dir:
        raise ValueError(
            "method 'manual' needs --manual-dir, a folder of placement JSON files named "
            "<robot or task>-tau<budget>.json (e.g. written with softsense pick)"
        )
    return Path(grid.manual_dir) / f"{problem}-tau{budget}.json"


def folder_of(grid: GridConfig, cfg: RunConfig) -> Path:
    return run_dir(grid.out, cfg.problem, cfg.method, cfg.budget, cfg.seed)


def ensure_datasets(grid: GridConfig, workers: int | None, ray: str | None, progress: bool):
    """Generate (or finish) the dataset of every problem of the grid."""
    from ..data.generate import generate
    from ..robots import ROBOTS

    for task, robot, problem in _problems(grid):
        if robot not in ROBOTS:  # a user robot: its store is there (validate_grid checked)
            continue
        generate(
            task.dataset_kind,
            str(dataset_path(grid, task, problem)),
            profile=grid.profile,
            robot=task.dataset_robot(robot),
            workers=workers,
            progress=None if progress else False,  # None: a bar only on a terminal
            ray=ray,
        )


def _train(cfg_dict: dict, folder: str, progress: bool = False) -> dict:
    """Train one run of a grid -- unless it was finished since the grid was planned (by
    another grid or script writing the same folder), whose metrics are then returned: a
    grid's plan can be hours old when a run's turn comes. An unreadable checkpoint is set
    aside and the run retrained (see the module docstring); ``progress``: the run's own bar
    (only for runs trained in the grid's process, where bars cannot interleave)."""
    from .train import train_run

    if is_done(Path(folder)):
        return read_json(Path(folder) / "metrics.json")
    return train_run(RunConfig(**cfg_dict), folder, progress=progress, bad_checkpoint="retrain")


def stale_reason(cfg: RunConfig, folder: Path) -> str | None:
    """Why the finished run in ``folder`` is not what ``cfg`` asks for, or None if it is:
    its stored settings differ (named leaf by leaf), or it is a fixed placement that trained
    another number of epochs than `RunConfig.fixed_epochs` (a folder written before that
    rule, when fixed placements trained only ``epochs``)."""
    from ..data.store import settings_differences  # data (Zarr, robots) only when needed

    try:
        stored = read_json(folder / "config.json")
        trained = read_json(folder / "metrics.json").get("epochs")
    except (OSError, ValueError) as err:
        return f"unreadable ({err})"
    differences = settings_differences(asdict(cfg), stored)
    if differences:
        return "; ".join(differences)
    fixed_length = make_method(cfg.method, cfg.manual).fixed_length
    if fixed_length and trained is not None and trained != cfg.fixed_epochs:
        return f"trained {trained} epochs, a fixed placement now trains {cfg.fixed_epochs}"
    return None


def _warn_stale(finished: list[tuple[RunConfig, Path]], out: str) -> None:
    """Tell on stderr which ``finished`` (config, folder) runs the grid keeps although they
    differ from it."""
    reasons = ((f, stale_reason(cfg, f)) for cfg, f in finished)
    stale = [(f, why) for f, why in reasons if why]
    if not stale:
        return
    lines = [f"  {Path(f).relative_to(out)}: {why}" for f, why in stale[:5]]
    more = [f"  ... and {len(stale) - 5} more"] if len(stale) > 5 else []
    print(
        f"warning: {len(stale)} finished run(s) differ from this grid's settings and are kept "
        "as they are; delete a run's folder to train it again:",
        *lines,
        *more,
        sep="\n",
        file=sys.stderr,
    )


def run_grid(
    grid: GridConfig,
    workers: int | None = None,
    ray: str | None = None,
    progress: bool = True,
) -> list[Path]:
    """Generate the datasets, then train every unfinished run; returns every run folder.

    Raises ValueError (`validate_grid`) before anything is written when a setting is wrong.
    ``progress``: bars on stderr (quiet when it is not a terminal): the datasets', the
    grid's (runs done, and what is training) and, when runs train in this process (one
    worker), each run's (phase, epochs)."""
    from tqdm import tqdm

    validate_grid(grid, workers)
    out = Path(grid.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"out (--out) {out} cannot be created: {err.strerror or err}") from None
    write_json(out / "grid.json", asdict(grid))
    ensure_datasets(grid, workers, ray, progress)
    runs = plan_runs(grid)
    folders = [folder_of(grid, cfg) for cfg in runs]
    workers = workers or mp.cpu_count()
    todo_runs = [(cfg, f) for cfg, f in zip(runs, folders) if not is_done(f)]
    in_process = not ray and (workers <= 1 or len(todo_runs) <= 1)  # as `pool_results` runs
    todo = {str(f): (asdict(cfg), str(f), progress and in_process) for cfg, f in todo_runs}
    _warn_stale([(cfg, f) for cfg, f in zip(runs, folders) if str(f) not in todo], grid.out)
    bar = tqdm(
        total=len(runs),
        initial=len(runs) - len(todo),
        desc="experiment runs",
        unit="run",
        file=sys.stderr,
        disable=None if progress else True,  # None: quiet when stderr is not a terminal
    )
    pending = [Path(f).relative_to(grid.out) for f in todo]

    def status(last: str = "") -> None:
        """The bar's postfix: the last result and what trains now (in order when in this
        process; a count on a pool or Ray, where runs finish in any order)."""
        if not pending:
            now = "all runs trained"
        elif in_process:
            now = f"training {pending[0]}"
        else:
            now = f"training {min(len(pending), workers)} of {len(pending)} left"
        bar.set_postfix_str(f"{last}; {now}" if last else now)

    status()
    try:
        results = ray_results(ray, _train, todo) if ray else pool_results(workers, _train, todo)
        for folder, metrics in results:
            done = Path(folder).relative_to(grid.out)
            if done in pending:
                pending.remove(done)
            bar.update(1)
            status(f"{done}: {metrics['test_error_at_best_val']:.4f}")
    finally:
        bar.close()
        _archive(out)
    return folders


def _archive(out: Path) -> None:
    """Write ``OUT/archive/`` (`archive.write_archive`: every finished run's metrics, what
    the tables are made of) at the end of a grid, finished or interrupted; a failure is a
    warning line on stderr, never the grid's error."""
    from .archive import write_archive

    try:
        write_archive(out, out / "archive")
    except Exception as err:  # the runs are safe in their folders: say so, keep the error
        print(f"warning: OUT/archive not written: {one_line(err)}", file=sys.stderr)
