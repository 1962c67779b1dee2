"""The report's tables as Markdown: Table I (`format_table`), the paired t-tests of Table III
(`format_significance`) and the gap-closed table (`format_gap_table`), from run records
(`stats.load_runs`) or the rows `stats` reduces them to.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence

import numpy as np

from .figures import MISSING as _MISSING
from .stats import (
    FULL,
    HEADLINE_METRIC,
    AggregateRow,
    Comparison,
    GapClosed,
    RunRecord,
    aggregate,
    method_sort_key,
)

__all__ = ["format_gap_table", "format_significance", "format_table", "md_table", "num"]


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
        a = np.asarray(values)
        std = float(a.std(ddof=1)) if len(a) > 1 else 0.0
        out[robot] = AggregateRow(robot, -1, FULL, len(a), float(a.mean()), std, seeds, values)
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


def format_significance(comparisons: Sequence[Comparison], digits: int = 3) -> str:
    """Markdown table of `compare` rows: improvement %, p-value and number of pairs."""
    if not comparisons:
        return "_No method shares seeds with the reference._"
    pooled = all(c.tau is None for c in comparisons)
    header = ["robot"] + ([] if pooled else ["tau"])
    header += ["baseline", "n", "reference mean", "baseline mean", "improvement", "p", "better"]
    rows = []
    for c in comparisons:
        imp = _MISSING if not np.isfinite(c.improvement) else f"{100 * c.improvement:+.1f} %"
        row = [c.robot] + ([] if pooled else [str(c.tau)])
        row += [
            c.baseline,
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
    """Markdown table of `gap_closed` values: rows robot x tau, columns methods."""
    if not gaps:
        return "_No gap can be computed._"
    keys = sorted({(g.robot, g.tau) for g in gaps})
    methods = sorted({g.method for g in gaps}, key=method_sort_key)
    value = {(g.robot, g.tau, g.method): g.value for g in gaps}
    rows = [
        [robot, str(tau), *(num(value.get((robot, tau, m), math.nan), 3) for m in methods)]
        for robot, tau in keys
    ]
    return md_table(["robot", "tau", *methods], rows)
