"""The report's tables as Markdown: Table I (`format_table`), the reference predictors beside
each network (`format_references`), the paired t-tests of Table III (`format_significance`)
and the gap-closed table (`format_gap_table`), from run records (`stats.load_runs`, or an
archive's `archive.read_archive`) or the rows `stats` reduces them to; `split_note` flags runs
whose test motions are neighbours of training motions.

Every function here is deterministic: the same records give the same text, byte for byte.
"""

from __future__ import annotations

import math
import re
from collections import defaultdict
from collections.abc import Iterable, Sequence

import numpy as np

from .figures import MISSING as _MISSING
from .stats import (
    ABLATIONS,
    FULL,
    HEADLINE_METRIC,
    AggregateRow,
    Comparison,
    GapClosed,
    RunRecord,
    aggregate,
    flat_metrics,
    mean_std,
    method_sort_key,
)

__all__ = [
    "REFERENCE_PREDICTORS",
    "ROBUSTNESS",
    "format_phase1",
    "format_robustness",
    "format_gap_table",
    "format_references",
    "format_significance",
    "format_table",
    "has_metric",
    "md_table",
    "num",
    "reference_names",
    "split_note",
]

#: The reference predictors of ``metrics.json``'s ``references`` (issue 17) in table order,
#: with their column heading; a predictor not named here gets a column too, after these.
REFERENCE_PREDICTORS = {
    "nn1_tau": "1-NN, own sensors",
    "ridge_tau": "ridge, own sensors",
    "nn1_all": "1-NN, all candidates",
    "ridge_all": "ridge, all candidates",
    "mean": "mean, no sensors",
}
#: Table IV's corruptions of the tau sensors' readings at evaluation time (``metrics.json``'s
#: ``robustness``, flattened as ``robustness_<key>``), in column order, with their heading.
ROBUSTNESS = {
    "noise_1": "noise 1 %",
    "noise_5": "noise 5 %",
    "noise_10": "noise 10 %",
    "dropout_mean": "dropout (mean)",
    "dropout_worst": "dropout (worst)",
    "bias_10": "bias 10 %",
}
_REFERENCE_METRIC = re.compile(r"ref_(?P<name>.+)_test_error$")
#: The note under a table with runs split by trajectory (`split_note`).
TRAJECTORY_NOTE = "split by trajectory: test motions are neighbours of training motions"


def num(x: float, digits: int = 3) -> str:
    """A number with ``digits`` significant digits (``nan`` as a dash)."""
    if x is None or not np.isfinite(x):
        return _MISSING
    return f"{x:.{digits}g}"


def _p(p: float) -> str:
    if p is None or not np.isfinite(p):
        return _MISSING
    if p == 0:  # scipy's answer when every paired difference is the same non-zero number
        return "0"
    return f"{p:.2e}" if p < 1e-3 else f"{p:.3f}"


def has_metric(records: Iterable[RunRecord], metric: str, every: bool = False) -> bool:
    """Whether any (``every``: each) of ``records`` recorded the scalar ``metric``."""
    got = [r.metric(metric) is not None for r in records]
    return bool(got) and (all(got) if every else any(got))


def reference_names(records: Iterable[RunRecord]) -> list[str]:
    """The reference predictors some record has a ``test_error`` of, in table order."""
    found = set()
    for r in records:
        for key in flat_metrics(r.metrics):
            m = _REFERENCE_METRIC.match(key)
            if m and r.metric(key) is not None:
                found.add(m["name"])
    known = [n for n in REFERENCE_PREDICTORS if n in found]
    return known + sorted(found - set(known))


def split_note(records: Iterable[RunRecord]) -> str:
    """A one-line Markdown note naming the problems whose runs were split by trajectory
    (``split_unit: "trajectory"`` in their metrics), or "" when none was."""
    records = list(records)
    flagged = [r for r in records if r.text("split_unit") == "trajectory"]
    if not flagged:
        return ""
    problems = ", ".join(sorted({r.robot for r in flagged}))
    return f"> **Note:** {TRAJECTORY_NOTE} ({len(flagged)} of {len(records)} runs: {problems})."


def md_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _robot_rows(rows: Iterable[AggregateRow]) -> tuple[list[tuple[str, int]], list[str]]:
    """The (robot, tau) row keys (full's own tau excluded) and the non-full methods, sorted."""
    keys, methods = set(), set()
    for r in rows:
        if r.method != FULL:
            keys.add((r.robot, r.tau))
            methods.add(r.method)
    return sorted(keys), sorted(methods, key=method_sort_key)


def _full_rows(rows: Iterable[AggregateRow]) -> dict[str, AggregateRow]:
    """The robot's full-sensorisation statistics; several full budgets are pooled."""
    by_robot: dict[str, list[AggregateRow]] = defaultdict(list)
    for r in rows:
        if r.method == FULL:
            by_robot[r.robot].append(r)
    out = {}
    for robot, rs in by_robot.items():
        if len(rs) == 1:
            out[robot] = rs[0]
            continue
        values = tuple(v for r in rs for v in r.values)
        seeds = tuple(s for r in rs for s in r.seeds)
        mean, std = mean_std(values)
        out[robot] = AggregateRow(robot, -1, FULL, len(values), mean, std, seeds, values)
    return out


def format_table(
    records: Iterable[RunRecord],
    metric: str = HEADLINE_METRIC,
    digits: int = 3,
    methods: Sequence[str] | None = None,
) -> str:
    """Table I of the paper as Markdown: rows robot x tau, columns methods, ``mean ± std``.

    The last column is the robot's full-sensorisation run (every candidate a sensor; the same
    value on each of the robot's rows, as the paper's ditto marks). The lowest mean of each row
    among the placement methods (full excluded: it is the floor, not a competitor) is bold.
    Numbers have ``digits`` significant digits; a missing cell is a dash.

    Args:
        records: finished runs (`load_runs`).
        metric: a scalar key of ``metrics.json``.
        methods: columns to show (default: every method found, in `METHOD_ORDER`).
    """
    rows = aggregate(records, metric)
    if not rows:
        return f"_No finished runs report `{metric}`._"
    keys, found = _robot_rows(rows)
    methods = [m for m in (methods or found) if m != FULL]
    full = _full_rows(rows)
    cell = {(r.robot, r.tau, r.method): r for r in rows}

    def fmt(r: AggregateRow | None) -> str:
        return _MISSING if r is None else f"{num(r.mean, digits)} ± {num(r.std, digits)}"

    header = ["robot", "tau", *methods] + ([f"{FULL} (all candidates)"] if full else [])
    out_rows = []
    for robot, tau in keys:
        got = [cell.get((robot, tau, m)) for m in methods]
        means = [g.mean for g in got if g is not None and np.isfinite(g.mean)]
        best = min(means) if means else math.nan
        cells = [f"**{fmt(g)}**" if g is not None and g.mean == best else fmt(g) for g in got]
        if full:
            cells.append(fmt(full.get(robot)))
        out_rows.append([robot, str(tau), *cells])
    return md_table(header, out_rows)


def _mean_std(r: AggregateRow | None, digits: int) -> str:
    return _MISSING if r is None else f"{num(r.mean, digits)} ± {num(r.std, digits)}"


def format_references(records: Iterable[RunRecord], digits: int = 3) -> str:
    """The network beside the reference predictors of its own run, as Markdown: rows
    (robot, tau, method) of the runs that recorded references, columns ``network`` (the
    headline metric) and each predictor found (`reference_names`: 1-NN and ridge on the run's
    own sensors, 1-NN on all candidates, the training mean), ``mean ± std`` over seeds of
    their test errors; the lowest mean of each row in bold."""
    records = list(records)
    names = reference_names(records)
    if not names:
        return "_No finished run recorded reference predictors._"
    metrics = [HEADLINE_METRIC, *(f"ref_{n}_test_error" for n in names)]
    cells = [{(a.robot, a.tau, a.method): a for a in aggregate(records, m)} for m in metrics]
    keys = sorted(
        set().union(*(c.keys() for c in cells[1:])),
        key=lambda k: (k[0], k[1], method_sort_key(k[2])),
    )
    rows = []
    for key in keys:
        got = [c.get(key) for c in cells]
        means = [g.mean for g in got if g is not None and np.isfinite(g.mean)]
        best = min(means) if means else math.nan
        row = [
            f"**{_mean_std(g, digits)}**"
            if g is not None and g.mean == best
            else _mean_std(g, digits)
            for g in got
        ]
        rows.append([key[0], str(key[1]), key[2], *row])
    header = ["robot", "tau", "method", "network"]
    header += [REFERENCE_PREDICTORS.get(n, n) for n in names]
    return md_table(header, rows)


def format_significance(comparisons: Sequence[Comparison], digits: int = 3) -> str:
    """Markdown table of `compare` rows: the paired means, the improvement
    (`stats.improvement` of those means, in %), the paired t-test's p-value and the number of
    pairs ``n``; an ablation of Algorithm 1 (`placement.methods.ABLATIONS`) is labelled so."""
    if not comparisons:
        return "_No method shares seeds with the reference._"
    pooled = all(c.tau is None for c in comparisons)
    reference = comparisons[0].reference
    header = ["robot"] + ([] if pooled else ["tau"])
    header += ["baseline", "n", f"{reference} mean", "baseline mean", "improvement", "p", "better"]
    rows = []
    for c in comparisons:
        imp = _MISSING if not np.isfinite(c.improvement) else f"{100 * c.improvement:+.1f} %"
        row = [c.robot] + ([] if pooled else [str(c.tau)])
        row += [
            f"{c.baseline} (ablation)" if c.baseline in ABLATIONS else c.baseline,
            str(c.n),
            num(c.reference_mean, digits),
            num(c.baseline_mean, digits),
            imp,
            _p(c.p),
            "yes" if c.better else "no",
        ]
        rows.append(row)
    return md_table(header, rows)


def format_gap_table(gaps: Sequence[GapClosed]) -> str:
    """Markdown table of `gap_closed` values: rows robot x tau (or robot alone when every row
    is pooled over tau), columns methods."""
    if not gaps:
        return "_No gap can be computed._"
    pooled = all(g.tau is None for g in gaps)
    keys = sorted({(g.robot, -1 if g.tau is None else g.tau) for g in gaps})
    methods = sorted({g.method for g in gaps}, key=method_sort_key)
    value = {(g.robot, -1 if g.tau is None else g.tau, g.method): g.value for g in gaps}
    rows = [
        [robot, *([] if pooled else [str(tau)])]
        + [num(value.get((robot, tau, m), math.nan), 3) for m in methods]
        for robot, tau in keys
    ]
    return md_table(["robot", *([] if pooled else ["tau"]), *methods], rows)


def format_robustness(records: Iterable[RunRecord], digits: int = 3) -> str:
    """Table IV as Markdown: per problem and tau (a ``###`` heading each), rows the methods
    whose runs recorded a corruption of `ROBUSTNESS`, columns ``clean`` (the headline metric)
    and each corruption's test error, ``mean ± std`` over seeds. "" when no run has one."""
    records = list(records)
    metrics = [HEADLINE_METRIC, *(f"robustness_{k}" for k in ROBUSTNESS)]
    cells = [{(a.robot, a.tau, a.method): a for a in aggregate(records, m)} for m in metrics]
    keys = sorted(
        set().union(*(c.keys() for c in cells[1:])),
        key=lambda k: (k[0], k[1], method_sort_key(k[2])),
    )
    md: list[str] = []
    for problem, tau in sorted({(k[0], k[1]) for k in keys}):
        rows = [
            [key[2], *(_mean_std(c.get(key), digits) for c in cells)]
            for key in keys
            if key[:2] == (problem, tau)
        ]
        header = ["method", "clean", *ROBUSTNESS.values()]
        md += [f"### {problem}, tau = {tau}", "", md_table(header, rows), ""]
    return "\n".join(md).rstrip()


def format_phase1(records: Iterable[RunRecord], digits: int = 3) -> str:
    """How many of the tau sensors phase 1's rounding placed (``phase1_rounded``; greedy
    selection added the rest), per problem and learned-like method, pooled over tau: runs,
    mean ± std of ``phase1_rounded`` and the mean tau. "" when no run recorded it."""
    got: dict[tuple[str, str], list[tuple[float, int]]] = defaultdict(list)
    for r in records:
        v = r.metric("phase1_rounded")
        if v is not None:
            got[(r.robot, r.method)].append((v, r.tau))
    rows = []
    for (problem, method), pairs in sorted(
        got.items(), key=lambda kv: (kv[0][0], method_sort_key(kv[0][1]))
    ):
        mean, std = mean_std([v for v, _ in pairs])
        mean_tau = float(np.mean([t for _, t in pairs]))
        placed = f"{num(mean, digits)} ± {num(std, digits)}"
        rows.append([problem, method, str(len(pairs)), placed, num(mean_tau, digits)])
    if not rows:
        return ""
    return md_table(["robot", "method", "runs", "phase 1 placed", "mean tau"], rows)
