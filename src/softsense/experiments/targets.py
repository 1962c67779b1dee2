"""Issue 17's targets, each computed from the run records: the measured number against the
target, and whether it is met, missed or not measurable (and what is missing).

`target_rows` gives one `TargetRow` per target, `format_targets` the Markdown table of them
and `split_table` how each proprioception robot's runs were split (``split_unit``). The
numbers come from `stats` alone, so the targets say what Table III, the gap-closed table and
the reference table say:

- learned beats random on every robot, p < 0.05 pooled over tau (`stats.compare`, pooled);
  by >= 30 % on arm2d and arm3d, >= 10 % on elephant2d and hexapod3d (`PAPER_MARGINS`, the
  paper's margins; `stats.improvement` of the paired means);
- learned is at least as good as the best of `STRONG_BASELINES` on every robot (learned's
  paired mean against each one's, pooled);
- learned closes >= 60 % of the random -> full gap on average over the robots
  (`stats.gap_closed`, pooled);
- learned beats 1-NN and ridge on its own tau sensors and the per-particle training mean on
  every robot (`stats.compare_to_references`: the references of learned's own runs);
- tactile tau = 5: grasp-shape error <= 1/4 of random's, grasp-stiffness <= 1/2 (ratio of
  the means over the seeds both have, `TACTILE_RATIOS`).

A robot is a problem whose task names its problems after robots (proprioception). A target
is *missed* when any robot it covers misses it, else *not measurable* when a robot lacks the
runs it needs (named), else *met*. A target read from runs split by trajectory (test motions
next to training motions) says "not on held-out restarts", in its status too: the issue asks
for every target on held-out restarts.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from .stats import (
    HEADLINE_METRIC,
    LEARNED,
    RANDOM,
    Comparison,
    RunRecord,
    compare,
    compare_to_references,
    gap_closed,
)
from .tables import REFERENCE_PREDICTORS, _p, md_table, num
from .tasks import task_of_problem

__all__ = [
    "GAP_TARGET",
    "PAPER_MARGINS",
    "REFERENCE_TARGETS",
    "STRONG_BASELINES",
    "TACTILE_RATIOS",
    "TargetRow",
    "format_targets",
    "robots_of",
    "split_table",
    "target_rows",
]

MET, MISSED, NOT_MEASURABLE = "met", "missed", "not measurable"
#: The paper's margins of learned over random, per robot (pooled improvement).
PAPER_MARGINS = {"arm2d": 0.30, "arm3d": 0.30, "elephant2d": 0.10, "hexapod3d": 0.10}
#: The baselines learned must match or beat on every robot.
STRONG_BASELINES = ("qr", "variance", "farthest_point", "ridge_greedy", "greedy_only")
#: The share of the random -> full gap learned must close on average over robots.
GAP_TARGET = 0.60
#: The reference predictors of its own runs learned must beat on every robot.
REFERENCE_TARGETS = ("nn1_tau", "ridge_tau", "mean")
#: Tactile problems: (budget, the largest ratio learned / random of their mean errors).
TACTILE_RATIOS = {"grasp-shape": (5, 0.25), "grasp-stiffness": (5, 0.50)}
#: Significance level of "learned beats random".
ALPHA = 0.05


@dataclass(frozen=True)
class TargetRow:
    """One target: what it asks, the measured number(s), ``met`` / ``missed`` / ``not
    measurable``, what is missing (``""`` unless not measurable or partly so) and how the runs
    it read were split (``held_out``: "held-out restarts", "not on held-out restarts (...)",
    "held-out items", ...)."""

    target: str
    measured: str
    status: str
    missing: str
    held_out: str


@dataclass(frozen=True)
class _Check:
    """One robot's part of a target: ok (None: not measurable), its number, what is missing."""

    robot: str
    ok: bool | None
    measured: str
    missing: str = ""


def _label(name: str) -> str:
    """A reference predictor's name in a list: "1-NN, own sensors" -> "1-NN (own sensors)"."""
    label = REFERENCE_PREDICTORS.get(name, name)
    return label.replace(", ", " (", 1) + ")" if ", " in label else label


def _pct(x: float) -> str:
    return "–" if not np.isfinite(x) else f"{100 * x:+.1f} %"


def robots_of(records: Iterable[RunRecord]) -> list[str]:
    """The problems whose task names its problems after their robots (proprioception)."""
    found: dict[str, str | None] = {}
    for r in records:
        task = r.config.get("task") if isinstance(r.config, dict) else None
        if found.get(r.robot) is None:
            found[r.robot] = task if isinstance(task, str) else None
    return sorted(p for p, task in found.items() if task_of_problem(p, task).robot is None)


def _held_out(records: list[RunRecord], problems: Iterable[str], methods: Iterable[str]) -> str:
    """How the runs of ``methods`` on ``problems`` were split, as the targets table says it."""
    problems, methods = set(problems), set(methods)
    units: dict[str, set[str]] = defaultdict(set)
    for r in records:
        if r.robot in problems and r.method in methods:
            units[r.text("split_unit") or "not recorded"].add(r.robot)
    if not units:
        return "–"
    if "trajectory" in units:
        return f"not on held-out restarts ({', '.join(sorted(units['trajectory']))})"
    if "not recorded" in units:
        return f"split not recorded ({', '.join(sorted(units['not recorded']))})"
    return ", ".join(f"held-out {unit}s" for unit in sorted(units))


def _row(target: str, checks: list[_Check], held_out: str, empty: str) -> TargetRow:
    """The target's row from its robots' checks (``empty``: what is missing without any)."""
    if not checks:
        return TargetRow(target, "–", NOT_MEASURABLE, empty, held_out)
    measured = "; ".join(f"{c.robot}: {c.measured}" for c in checks)
    missing = "; ".join(c.missing for c in checks if c.missing)
    if any(c.ok is False for c in checks):
        status = f"{MISSED} ({', '.join(c.robot for c in checks if c.ok is False)})"
    elif any(c.ok is None for c in checks):
        status = NOT_MEASURABLE
    else:
        status = MET
    if held_out.startswith("not on held-out restarts"):
        status += ", not on held-out restarts"
    return TargetRow(target, measured, status, missing, held_out)


def _pooled(records: list[RunRecord]) -> dict[tuple[str, str], Comparison]:
    return {
        (c.robot, c.baseline): c for c in compare(records, LEARNED, HEADLINE_METRIC, pooled=True)
    }


def _random_check(robot: str, c: Comparison | None, margin: float | None) -> _Check:
    if c is None or c.n < (1 if margin is not None else 2):
        return _Check(robot, None, "–", f"no {LEARNED}/{RANDOM} pairs of {robot}")
    if margin is not None:
        return _Check(robot, c.improvement >= margin, f"{_pct(c.improvement)} (n = {c.n})")
    ok = c.better and np.isfinite(c.p) and c.p < ALPHA
    return _Check(robot, bool(ok), f"{_pct(c.improvement)}, p = {_p(c.p)} (n = {c.n})")


def _strong_check(robot: str, pooled: dict[tuple[str, str], Comparison]) -> _Check:
    got = [pooled[(robot, b)] for b in STRONG_BASELINES if (robot, b) in pooled]
    got = [c for c in got if c.n]
    lacking = [b for b in STRONG_BASELINES if b not in {c.baseline for c in got}]
    missing = f"no {', '.join(lacking)} runs paired with {LEARNED} on {robot}" if lacking else ""
    if not got:
        return _Check(robot, None, "–", missing)
    best = min(got, key=lambda c: c.baseline_mean)
    measured = (
        f"{LEARNED} {num(best.reference_mean)} vs best {best.baseline} {num(best.baseline_mean)}"
    )
    if any(c.reference_mean > c.baseline_mean for c in got):
        worse = ", ".join(c.baseline for c in got if c.reference_mean > c.baseline_mean)
        return _Check(robot, False, f"{measured} (worse than {worse})", missing)
    return _Check(robot, None if lacking else True, measured, missing)


def _references_check(robot: str, refs: dict[tuple[str, str], Comparison]) -> _Check:
    got = [refs[(robot, n)] for n in REFERENCE_TARGETS if (robot, n) in refs and refs[(robot, n)].n]
    lacking = [n for n in REFERENCE_TARGETS if n not in {c.baseline for c in got}]
    missing = f"no {', '.join(lacking)} reference in {LEARNED}'s runs of {robot}" if lacking else ""
    if not got:
        return _Check(robot, None, "–", missing)
    parts = ", ".join(f"{_label(c.baseline)} {num(c.baseline_mean)}" for c in got)
    measured = f"{LEARNED} {num(got[0].reference_mean)} vs {parts}"
    ok = all(c.better for c in got)
    return _Check(robot, False if not ok else None if lacking else True, measured, missing)


def _gap_row(records: list[RunRecord], robots: list[str], held_out: str) -> TargetRow:
    gaps = {
        g.robot: g for g in gap_closed(records, HEADLINE_METRIC, pooled=True) if g.method == LEARNED
    }
    values = {r: gaps[r].value for r in robots if r in gaps and np.isfinite(gaps[r].value)}
    lacking = [r for r in robots if r not in values]
    target = f"{LEARNED} closes >= {100 * GAP_TARGET:.0f} % of the random -> full gap on average over robots"
    if not values:
        what = f"no {LEARNED}, {RANDOM} and full runs paired on {', '.join(lacking) or 'any robot'}"
        return TargetRow(target, "–", NOT_MEASURABLE, what, held_out)
    mean = float(np.mean(list(values.values())))
    measured = (
        f"mean {100 * mean:.1f} % ("
        + ", ".join(f"{r} {100 * v:.1f} %" for r, v in values.items())
        + ")"
    )
    missing = (
        f"no {LEARNED}, {RANDOM} and full runs paired on {', '.join(lacking)}" if lacking else ""
    )
    status = NOT_MEASURABLE if lacking else MET if mean >= GAP_TARGET else MISSED
    if held_out.startswith("not on held-out restarts"):
        status += ", not on held-out restarts"
    return TargetRow(target, measured, status, missing, held_out)


def _tactile_row(records: list[RunRecord], problem: str) -> TargetRow:
    tau, ratio = TACTILE_RATIOS[problem]
    target = f"{problem}, tau = {tau}: {LEARNED}'s error <= {ratio:g} x {RANDOM}'s"
    held_out = _held_out([r for r in records if r.tau == tau], [problem], (LEARNED, RANDOM))
    got = [c for c in compare(records, LEARNED, HEADLINE_METRIC) if c.robot == problem]
    c = next((c for c in got if c.tau == tau and c.baseline == RANDOM and c.n), None)
    if c is None or not c.baseline_mean:
        what = f"no {LEARNED}/{RANDOM} pairs of {problem} at tau = {tau}"
        return TargetRow(target, "–", NOT_MEASURABLE, what, held_out)
    value = c.reference_mean / c.baseline_mean
    measured = f"{num(c.reference_mean)} / {num(c.baseline_mean)} = {num(value)} (n = {c.n})"
    return TargetRow(target, measured, MET if value <= ratio else MISSED, "", held_out)


def target_rows(records: Iterable[RunRecord]) -> list[TargetRow]:
    """Every target of issue 17 computed from ``records`` (one data size: `main_runs`), in the
    issue's order: learned vs random (p, then the margins per robot), vs the strong baselines,
    the gap closed, vs the reference predictors, the two tactile ratios."""
    records = list(records)
    robots = robots_of(records)
    pooled = _pooled(records)
    none = "no proprioception runs"
    vs_random = _held_out(records, robots, (LEARNED, RANDOM))
    rows = [
        _row(
            f"{LEARNED} beats {RANDOM} on every robot, p < {ALPHA:g} pooled over tau",
            [_random_check(r, pooled.get((r, RANDOM)), None) for r in robots],
            vs_random,
            none,
        )
    ]
    for robot, margin in PAPER_MARGINS.items():
        held_out = _held_out(records, [robot], (LEARNED, RANDOM))
        check = _random_check(robot, pooled.get((robot, RANDOM)), margin)
        rows.append(
            _row(
                f"{LEARNED} beats {RANDOM} by >= {100 * margin:.0f} % on {robot}",
                [check],
                held_out,
                "",
            )
        )
    rows.append(
        _row(
            f"{LEARNED} at least as good as the best of {', '.join(STRONG_BASELINES)} on every "
            "robot",
            [_strong_check(r, pooled) for r in robots],
            _held_out(records, robots, (LEARNED, *STRONG_BASELINES)),
            none,
        )
    )
    rows.append(_gap_row(records, robots, _held_out(records, robots, (LEARNED, RANDOM, "full"))))
    refs = {(c.robot, c.baseline): c for c in compare_to_references(records, REFERENCE_TARGETS)}
    names = ", ".join(_label(n) for n in REFERENCE_TARGETS)
    rows.append(
        _row(
            f"{LEARNED} beats the reference predictors ({names}) on every robot",
            [_references_check(r, refs) for r in robots],
            _held_out(records, robots, (LEARNED,)),
            none,
        )
    )
    return rows + [_tactile_row(records, problem) for problem in TACTILE_RATIOS]


def format_targets(records: Iterable[RunRecord]) -> str:
    """The targets as a Markdown table: target, measured, status, missing, held out."""
    rows = [
        [t.target, t.measured, t.status, t.missing or "–", t.held_out] for t in target_rows(records)
    ]
    return md_table(["target", "measured", "status", "missing", "held out"], rows)


def split_table(records: Iterable[RunRecord]) -> str:
    """How each proprioception robot's runs were split: the ``split_unit`` of its runs, with
    how many runs each (``restart``: held-out restarts; ``trajectory``: test motions next to
    training motions). "" without proprioception runs."""
    records = list(records)
    robots = robots_of(records)
    if not robots:
        return ""
    rows = []
    for robot in robots:
        units = Counter(r.text("split_unit") or "not recorded" for r in records if r.robot == robot)
        text = ", ".join(f"{u} ({n} runs)" for u, n in sorted(units.items()))
        held = "yes" if set(units) == {"restart"} else "no" if "trajectory" in units else "–"
        rows.append([robot, text, held])
    return md_table(["robot", "split_unit", "held-out restarts"], rows)
