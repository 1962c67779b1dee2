"""Statistics over the run folders of an experiment grid (see `layout` for the format).

Everything here works from the folders alone: `load_runs` (`records`, re-exported here) reads
every finished run into a `RunRecord`, and the functions here reduce a list of records to
typed result rows:

- `aggregate`: mean and standard deviation over seeds per (robot, tau, method) -- Table I.
- `compare`: the paired t-test of the reference method (``learned``) against every baseline,
  paired by seed -- Table III (``pooled=True`` pools all budgets of a robot, as the paper did).
- `gap_closed`: how much of the gap between random placement and full sensorisation a method
  closes, ``(random - method) / (random - full)``: 0 = no better than random, 1 = as good as
  sensing every candidate.

**One definition of improvement everywhere** (`improvement`): over the cells that both methods
have (paired by seed, or by (tau, seed) when pooled), ``(mean baseline - mean reference) / mean
baseline`` -- a ratio of means, never a mean of per-pair ratios (which weights a cell with a
small baseline error more, and which for the elephant straddled the 10 % target). The gap
closed uses the same paired means (`gap_closed`).

Errors are the normalised mean squared errors of `layout` (lower is better). A record's
metrics are read through `records.flat_metrics` (``ref_nn1_tau_test_error`` for the nested
``references``), whether it came from a run folder or an archive (`archive`).
"""

from __future__ import annotations

import math
import warnings
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

# The method names and their table order live in the placement registry; FULL (every
# candidate: its tau is N, the per-robot floor), RANDOM (what `gap_closed` measures from),
# ABLATIONS (of Algorithm 1), METHOD_ORDER and method_sort_key are importable from here too.
from ..placement.methods import (
    ABLATIONS,
    FULL,
    LEARNED,
    METHOD_ORDER,
    RANDOM,
    method_sort_key,
)
from .records import RunRecord, flat_metrics, load_run, load_runs

__all__ = [
    "ABLATIONS",
    "FULL",
    "HEADLINE_METRIC",
    "METHOD_ORDER",
    "RANDOM",
    "REFERENCE",
    "TRAIN_RESTARTS",
    "AggregateRow",
    "Comparison",
    "GapClosed",
    "RunRecord",
    "aggregate",
    "compare",
    "compare_to_references",
    "flat_metrics",
    "full_means",
    "gap_closed",
    "improvement",
    "load_run",
    "load_runs",
    "mean_std",
    "method_sort_key",
    "train_restarts_of",
]

#: The `RunConfig` field of a learning curve: how many training restarts a run used (0: all).
TRAIN_RESTARTS = "train_restarts"
#: The headline metric of the tables (see `layout.METRIC_KEYS`).
HEADLINE_METRIC = "test_error_at_best_val"
#: Method that `compare` tests against the others by default.
REFERENCE = LEARNED


@dataclass(frozen=True)
class AggregateRow:
    """Seed statistics of one metric for one (robot, tau, method).

    ``std`` uses ``ddof=1`` (sample standard deviation) when ``n > 1`` and is 0.0 for a single
    seed; ``seeds`` and ``values`` list the per-seed numbers in seed order.
    """

    robot: str
    tau: int
    method: str
    n: int
    mean: float
    std: float
    seeds: tuple[int, ...]
    values: tuple[float, ...]


@dataclass(frozen=True)
class Comparison:
    """Paired t-test of ``reference`` against ``baseline`` for one robot and budget.

    Attributes:
        robot, baseline, reference: what is compared.
        tau: the budget, or None when all budgets were pooled (`compare` with ``pooled``).
        n: number of pairs (seeds -- or (tau, seed) when pooled -- that both methods have).
        reference_mean, baseline_mean: means over those pairs.
        improvement: `improvement` of the paired means, ``(baseline_mean - reference_mean) /
            baseline_mean``; 0.3 means the reference has 30 % less error (nan without pairs).
        t, p: ``scipy.stats.ttest_rel(reference, baseline)`` statistic and two-sided p-value;
            nan with fewer than 2 pairs or when every paired difference is 0 (identical
            methods); when every difference is the same non-zero number scipy gives p = 0.
        better: the reference's mean error is lower than the baseline's over the pairs.
        pairs: the (tau, seed) keys that were paired.
    """

    robot: str
    tau: int | None
    baseline: str
    reference: str
    n: int
    reference_mean: float
    baseline_mean: float
    improvement: float
    t: float
    p: float
    better: bool
    pairs: tuple[tuple[int, int], ...] = field(default=())


@dataclass(frozen=True)
class GapClosed:
    """Share of the random-to-full gap a method closes for one robot and budget (or all
    budgets pooled: ``tau`` None).

    ``value = (random_mean - method_mean) / (random_mean - full_mean)`` over the ``n`` paired
    cells: the (tau, seed) cells where the method and random both have a run and full has
    that seed (full's own tau is N: it pairs by seed, its value repeated for each tau). nan
    without such cells or when random == full.
    """

    robot: str
    tau: int | None
    method: str
    value: float
    method_mean: float
    random_mean: float
    full_mean: float
    n: int = 0


def train_restarts_of(record: RunRecord) -> int:
    """The run's ``train_restarts`` setting (0 -- every training restart -- when its config does
    not record one): runs of one identity that differ in it are points of a learning curve."""
    config = record.config if isinstance(record.config, dict) else {}
    value = config.get(TRAIN_RESTARTS)
    return value if isinstance(value, int) and not isinstance(value, bool) else 0


def _values(
    records: Iterable[RunRecord], metric: str
) -> dict[tuple[str, int, str], dict[int, float]]:
    """``{(robot, tau, method): {seed: value}}`` for the records that have ``metric``."""
    out: dict[tuple[str, int, str], dict[int, float]] = defaultdict(dict)
    for r in records:
        v = r.metric(metric)
        if v is not None:
            out[(r.robot, r.tau, r.method)][r.seed] = v
    return out


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """(mean, standard deviation) of ``values``: the sample std (``ddof=1``) of two or more,
    0.0 of one, nan and nan of none -- what every "mean ± std over seeds" of a table is."""
    a = np.asarray(values, np.float64)
    if len(a) == 0:
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else 0.0


def aggregate(records: Iterable[RunRecord], metric: str = HEADLINE_METRIC) -> list[AggregateRow]:
    """Mean and standard deviation of ``metric`` over seeds per (robot, tau, method).

    Runs that did not record the metric are left out (so ``n`` counts the seeds that did).
    Rows are sorted by robot, tau, then `method_sort_key`.
    """
    rows = []
    for (robot, tau, method), by_seed in _values(records, metric).items():
        seeds = tuple(sorted(by_seed))
        values = tuple(by_seed[s] for s in seeds)
        mean, std = mean_std(values)
        rows.append(AggregateRow(robot, tau, method, len(values), mean, std, seeds, values))
    rows.sort(key=lambda r: (r.robot, r.tau, method_sort_key(r.method)))
    return rows


def improvement(reference_mean: float, baseline_mean: float) -> float:
    """The one definition of improvement: ``(baseline_mean - reference_mean) / baseline_mean``,
    both means over the same paired cells (0.3: the reference has 30 % less error); nan when
    either is nan or the baseline's mean is 0."""
    if not (np.isfinite(reference_mean) and np.isfinite(baseline_mean)) or baseline_mean == 0:
        return math.nan
    return float((baseline_mean - reference_mean) / baseline_mean)


def _paired(ref: Sequence[float], base: Sequence[float]) -> tuple[float, float]:
    """(t, p) of scipy's paired t-test; nan with fewer than 2 pairs."""
    if len(ref) < 2:
        return math.nan, math.nan
    from scipy import stats

    with warnings.catch_warnings():
        # Identical differences (zero variance) give nan with a RuntimeWarning: nan is the answer.
        warnings.simplefilter("ignore", RuntimeWarning)
        res = stats.ttest_rel(np.asarray(ref, np.float64), np.asarray(base, np.float64))
    return float(res.statistic), float(res.pvalue)


def _comparison(
    robot: str,
    tau: int | None,
    baseline: str,
    reference: str,
    ref: dict[tuple[int, int], float],
    base: dict[tuple[int, int], float],
) -> Comparison:
    keys = tuple(sorted(set(ref) & set(base)))
    r = np.array([ref[k] for k in keys], np.float64)
    b = np.array([base[k] for k in keys], np.float64)
    t, p = _paired(r, b)
    r_mean, b_mean = (float(r.mean()), float(b.mean())) if len(keys) else (math.nan, math.nan)
    return Comparison(
        robot=robot,
        tau=tau,
        baseline=baseline,
        reference=reference,
        n=len(keys),
        reference_mean=r_mean,
        baseline_mean=b_mean,
        improvement=improvement(r_mean, b_mean),
        t=t,
        p=p,
        better=bool(len(keys) and r_mean < b_mean),
        pairs=keys,
    )


def compare(
    records: Iterable[RunRecord],
    reference: str = REFERENCE,
    metric: str = HEADLINE_METRIC,
    pooled: bool = False,
) -> list[Comparison]:
    """Paired t-test of ``reference`` against every other method, per (robot, tau, baseline).

    Pairs are the seeds both methods have at that robot and budget (a seed only one of them
    finished is dropped, never imputed). ``full`` is not a baseline: its folder has tau = N, so
    it never shares a budget with the reference.

    Args:
        pooled: pair by (tau, seed) over all budgets of a robot instead (one row per robot and
            baseline, ``tau=None``) -- the paper's Table III tests "the aggregate results" of
            each morphology this way.
    """
    vals = _values(records, metric)
    # {(robot, tau_or_None, method): {(tau, seed): value}}
    grouped: dict[tuple[str, int | None, str], dict[tuple[int, int], float]] = defaultdict(dict)
    for (robot, tau, method), by_seed in vals.items():
        for seed, v in by_seed.items():
            grouped[(robot, None if pooled else tau, method)][(tau, seed)] = v
    out = []
    for (robot, tau, method), base in grouped.items():
        if method in (reference, FULL):
            continue
        ref = grouped.get((robot, tau, reference))
        if ref is None:
            continue
        out.append(_comparison(robot, tau, method, reference, ref, base))
    out.sort(key=lambda c: (c.robot, -1 if c.tau is None else c.tau, method_sort_key(c.baseline)))
    return out


def compare_to_references(
    records: Iterable[RunRecord],
    names: Sequence[str],
    method: str = REFERENCE,
    metric: str = HEADLINE_METRIC,
) -> list[Comparison]:
    """``method``'s network against the reference predictors of its own runs, pooled per
    robot: for each predictor ``name`` of ``names``, the pairs are the (tau, seed) runs of
    ``method`` that recorded both ``metric`` and ``ref_<name>_test_error`` (one run gives
    both numbers: the same split, sensors and targets). Rows are `Comparison` objects with
    ``baseline = name`` and ``tau = None``, sorted by robot, then in ``names`` order."""
    ref: dict[str, dict[tuple[int, int], float]] = defaultdict(dict)
    base: dict[tuple[str, str], dict[tuple[int, int], float]] = defaultdict(dict)
    for r in records:
        v = r.metric(metric)
        if r.method != method or v is None:
            continue
        for name in names:
            b = r.metric(f"ref_{name}_test_error")
            if b is not None:
                ref[r.robot][(r.tau, r.seed)] = v
                base[(r.robot, name)][(r.tau, r.seed)] = b
    return [
        _comparison(robot, None, name, method, ref[robot], base[(robot, name)])
        for robot in sorted(ref)
        for name in names
        if (robot, name) in base
    ]


def full_means(records: Iterable[RunRecord], metric: str = HEADLINE_METRIC) -> dict[str, float]:
    """``{robot: mean of metric over every full-sensorisation run of that robot}`` (any tau)."""
    by_robot: dict[str, list[float]] = defaultdict(list)
    for r in records:
        v = r.metric(metric)
        if r.method == FULL and v is not None:
            by_robot[r.robot].append(v)
    return {robot: float(np.mean(v)) for robot, v in by_robot.items()}


def _full_by_seed(records: Iterable[RunRecord], metric: str) -> dict[str, dict[int, float]]:
    """``{robot: {seed: full's value}}``; a seed with several full budgets gets their mean."""
    got: dict[str, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        v = r.metric(metric)
        if r.method == FULL and v is not None:
            got[r.robot][r.seed].append(v)
    return {
        robot: {s: float(np.mean(v)) for s, v in by_seed.items()} for robot, by_seed in got.items()
    }


def _gap(
    robot: str, tau: int | None, method: str, cells: list[tuple[float, float, float]]
) -> GapClosed:
    """`GapClosed` of ``cells``: (method, random, full) values of the paired cells."""
    if not cells:
        return GapClosed(robot, tau, method, math.nan, math.nan, math.nan, math.nan, 0)
    m, rnd, fl = (float(np.mean(c)) for c in zip(*cells))
    denom = rnd - fl
    value = (rnd - m) / denom if np.isfinite(denom) and denom != 0 else math.nan
    return GapClosed(robot, tau, method, float(value), m, rnd, fl, len(cells))


def gap_closed(
    records: Iterable[RunRecord], metric: str = HEADLINE_METRIC, pooled: bool = False
) -> list[GapClosed]:
    """``(random - method) / (random - full)`` per (robot, tau, method), from the means over
    the paired cells (see `GapClosed`: the seeds -- or (tau, seed) when ``pooled`` -- where
    the method, random and full all have a run).

    Every non-full method of a (robot, tau) gets a row (nan without paired cells); full gets
    none (it closes the gap by definition); random's is 0. Values above 1 mean better than
    full sensing, below 0 worse than random.

    Args:
        pooled: one row per (robot, method) over all its budgets (``tau=None``).
    """
    records = list(records)
    full = _full_by_seed(records, metric)
    vals = _values(records, metric)
    rows: dict[tuple[str, int | None, str], list[tuple[float, float, float]]] = {}
    for (robot, tau, method), by_seed in sorted(vals.items()):
        if method == FULL:
            continue
        cells = rows.setdefault((robot, None if pooled else tau, method), [])
        rnd = vals.get((robot, tau, RANDOM), {})
        fl = full.get(robot, {})
        cells += [(v, rnd[s], fl[s]) for s, v in sorted(by_seed.items()) if s in rnd and s in fl]
    out = [_gap(robot, tau, method, cells) for (robot, tau, method), cells in rows.items()]
    out.sort(key=lambda g: (g.robot, -1 if g.tau is None else g.tau, method_sort_key(g.method)))
    return out
