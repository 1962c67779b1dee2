"""Phase 3 of ``softsense place`` (`place.place`): the answer, from a finished grid.

`choose_run` picks, among the grid's learned runs at the budget, the one with the lowest
validation error (``best_val_error``; the lowest seed on a tie) -- never the test error, which
is reported and not used (issue 17: choices on validation only). `write_answer` writes from it

- ``OUT/placement.json``: exactly tau sensors, as candidate indices (the run's `Placement`),
  particle indices of the robot (the store's ``meta["candidates"]``) and rest positions (m,
  the robot's own frame), with the robot, budget, seed, objective, profile, split and the
  run's validation and test errors (normalised MSE; position RMSE in mm);
- ``OUT/placement.png``: the robot's body at rest with the sensors marked
  (`softsense.viz.plots.placement_picture`);
- ``OUT/report.md`` and ``OUT/report.html``: the answer, then the grid's own report
  (`report.write_report`: Table I of learned / random / QR on the held-out test split as mean
  ± std over seeds, the reference predictors, the paired t-tests, figures in
  ``OUT/report_files/``);
- ``OUT/observer/``: the chosen run's deployed observer (`export.export`, ONNX), or a note in
  the report when the ``export`` extra is not installed. An observer already exported from
  the same run and sensors is kept (a rerun does not export it again).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

from .config import GridConfig
from .layout import is_done, read_json, run_dir, write_json

__all__ = ["LearnedRun", "choose_run", "learned_runs", "write_answer"]

#: How the chosen run is chosen, as placement.json and the report say it.
RULE = (
    "the learned run (of seeds 0..K-1) with the lowest validation error; its test error is "
    "reported, never used to choose"
)


class LearnedRun:
    """One finished learned run of the grid: ``seed``, ``folder`` and its ``metrics.json``."""

    def __init__(self, seed: int, folder: Path, metrics: dict) -> None:
        self.seed, self.folder, self.metrics = seed, folder, metrics

    @property
    def val_error(self) -> float:
        """Lowest validation error of the run (normalised MSE; NaN when missing)."""
        value = self.metrics.get("best_val_error")
        return float(value) if isinstance(value, (int, float)) else math.nan

    @property
    def test_error(self) -> float | None:
        """Test error at the best-validation epoch (read once, after training)."""
        value = self.metrics.get("test_error_at_best_val")
        return float(value) if isinstance(value, (int, float)) else None


def learned_runs(grid: GridConfig, problem: str, budget: int) -> list[LearnedRun]:
    """The grid's learned runs of ``problem`` at ``budget``, seeds 0..K-1; ValueError (one
    line) when one is not finished (the grid stopped early: rerun the command)."""
    runs = []
    for seed in range(grid.seeds):
        folder = run_dir(grid.out, problem, "learned", budget, seed)
        if not is_done(folder):
            raise ValueError(
                f"the learned run {folder} is not finished; rerun the same softsense place "
                "command to finish the grid"
            )
        runs.append(LearnedRun(seed, folder, read_json(folder / "metrics.json")))
    return runs


def choose_run(runs: list[LearnedRun]) -> LearnedRun:
    """The run of lowest validation error (lowest seed on a tie); runs without a finite
    validation error are never chosen. ValueError (one line) when none has one."""
    scored = [r for r in runs if math.isfinite(r.val_error)]
    if not scored:
        raise ValueError("no learned run recorded a finite validation error; nothing to choose")
    return min(scored, key=lambda r: (r.val_error, r.seed))


def _observer(run: LearnedRun, folder: Path) -> str:
    """Export ``run``'s observer into ``folder`` unless an export of the same run and sensors
    is there; returns the report's line about it."""
    from ..placement import Placement
    from .export import export

    indices = Placement.load(run.folder / "placement.json").indices
    described = folder / "observer.json"
    if (folder / "observer.onnx").is_file() and described.is_file():
        have = read_json(described)
        if have.get("seed") == run.seed and have["inputs"][0]["sensor_indices"] == indices:
            return (
                f"The deployed observer is in `{folder.name}/` (`observer.onnx`, `observer.json`)."
            )
    try:
        export(run.folder, "onnx", folder)
    except (ImportError, RuntimeError) as e:  # the optional extra, or no exporter worked
        return f"_The observer was not exported ({' '.join(str(e).split())}); softsense export {run.folder} --out {folder} does it once that is fixed._"
    return f"The deployed observer is in `{folder.name}/` (`observer.onnx`, `observer.json`)."


def _placement(run: LearnedRun, grid: GridConfig, problem: str, body, settings: dict) -> dict:
    """``placement.json``'s content for ``run`` (see the module docstring)."""
    from ..data.motion import PROFILES, restart_objectives
    from ..data.store import open_dataset
    from ..placement import Placement
    from .runner import dataset_path
    from .tasks import TASKS

    chosen = Placement.load(run.folder / "placement.json")
    store = open_dataset(dataset_path(grid, TASKS["proprioception"], problem))
    candidates = store.meta["candidates"]
    m = run.metrics
    objective = settings["objective"]
    return {
        "robot": body.name,
        "problem": problem,
        "budget": chosen.budget,
        "method": "learned",
        "seed": run.seed,
        "objective": objective,
        "objectives": list(restart_objectives(body, PROFILES[settings["profile"]], objective)),
        "profile": settings["profile"],
        "particle_indices": [int(candidates[i]) for i in chosen.indices],
        "candidate_indices": list(chosen.indices),
        "rest_positions": chosen.rest_positions,
        "units": {"rest_positions": "m", "errors": "normalised MSE of the body state"},
        "validation_error": run.val_error,
        "test_error": run.test_error,
        "test_position_rmse_mm": m.get("test_position_rmse_mm"),
        "split_unit": m.get("split_unit"),
        "run": run.folder.relative_to(Path(grid.out).parent).as_posix(),
        "chosen_by": RULE,
    }


def _answer_section(answer: dict, runs: list[LearnedRun], observer: str) -> list[str]:
    """The report's opening: the placement, how it was chosen, the learned runs' errors."""
    from .tables import md_table, num

    split = answer["split_unit"]
    note = (
        "The test split holds restarts no run trained or chose on."
        if split == "restart"
        else f"The runs were split by {split}: a test rollout may be one optimiser step from a "
        "training rollout of its restart, so the test error is optimistic (use a profile with "
        "at least 6 restarts, e.g. heldout)."
    )
    rows = [
        [
            str(r.seed),
            num(r.val_error),
            num(r.test_error),
            "chosen" if r.seed == answer["seed"] else "",
        ]
        for r in runs
    ]
    sensors = [
        [str(p), str(c), ", ".join(f"{v:.4f}" for v in pos)]
        for p, c, pos in zip(
            answer["particle_indices"], answer["candidate_indices"], answer["rest_positions"]
        )
    ]
    return [
        f"# softsense place: {answer['robot']}, tau = {answer['budget']}",
        "",
        f"Chosen: {RULE} -- seed {answer['seed']}, validation error "
        f"{num(answer['validation_error'])}, test error {num(answer['test_error'])} "
        f"(profile {answer['profile']}, objective {answer['objective'] or 'the profile default'}). "
        + note,
        "",
        "![placement](placement.png)",
        "",
        md_table(["particle", "candidate", "rest position (m)"], sensors),
        "",
        md_table(["learned seed", "validation error", "test error", ""], rows),
        "",
        observer,
        "",
        "The comparison with random and QR placements follows: the grid's report (tables on the "
        "held-out test split, mean ± std over seeds, paired t-tests).",
        "",
    ]


def write_answer(
    out: Path,
    grid: GridConfig,
    problem: str,
    body,
    settings: dict,
    say: Callable[[str], None] = print,
) -> dict:
    """Write ``OUT/placement.json``, ``placement.png``, ``report.md``/``.html`` and
    ``observer/`` from the finished ``grid`` (see the module docstring); returns the
    placement's content. ``problem``: the name the grid files the runs under (the robot's,
    or ``<robot>-<objective>``); ``body``: the `Robot` (its rest positions are drawn)."""
    from ..viz import plots
    from .markdown import markdown_to_html
    from .report import write_report

    runs = learned_runs(grid, problem, settings["budget"])
    run = choose_run(runs)
    answer = _placement(run, grid, problem, body, settings)
    write_json(out / "placement.json", answer)
    plots.placement_picture(
        body.name,
        answer["rest_positions"],
        out / "placement.png",
        f"{body.name}: learned tau = {answer['budget']} (seed {run.seed})",
        body=body.x,
    )
    observer = _observer(run, out / "observer")
    md_path = write_report(grid.out, path=out / "report.md")
    grid_report = md_path.read_text(encoding="utf-8").split("\n", 1)[1]  # its title goes
    text = "\n".join(_answer_section(answer, runs, observer)) + "\n## The grid\n" + grid_report
    md_path.write_text(text, encoding="utf-8")
    md_path.with_suffix(".html").write_text(markdown_to_html(text), encoding="utf-8")
    say(
        f"sensors at particles {answer['particle_indices']} (learned seed {run.seed}, "
        f"validation {answer['validation_error']:.4g}, test {answer['test_error']:.4g}); wrote "
        f"{out / 'placement.json'}, placement.png, report.md, report.html, observer/"
    )
    return answer
