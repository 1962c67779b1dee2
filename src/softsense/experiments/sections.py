"""The report's tables, section by section (`table_sections`): what ``softsense report DIR
--format markdown`` prints after the summary (`report.tables_markdown`) and what the report
writes before its figures (`report.write_report`).

In order: Table I (``test_error_at_best_val``, mean ± std over seeds), the network beside its
reference predictors, the paper's ``min_test_error`` only when every run recorded it (new
runs read the test split once and do not), position / body-frame position / velocity RMSE
when recorded, the paired t-tests per budget and pooled per robot (Table III, one definition
of improvement: `stats.improvement`; ablations labelled), learned against its ablations
(pooled) and phase 1's share of the placement (``phase1_rounded``), the network against its
reference predictors, the gap closed per budget and pooled, Table IV (robustness: test error
under corrupted readings) when runs recorded it, the learning curve when runs differ in
``train_restarts`` (`learning_curve`), and issue 17's targets with how each robot's runs were
split (`targets`). Under each table, a note when runs were split by trajectory
(`tables.split_note`). A section that fails becomes a one-line note.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

from .learning_curve import curve_cells, format_learning_curve, main_runs
from .stats import (
    ABLATIONS,
    HEADLINE_METRIC,
    REFERENCE,
    RunRecord,
    compare,
    compare_to_references,
    gap_closed,
)
from .tables import (
    REFERENCE_PREDICTORS,
    format_gap_table,
    format_phase1,
    format_references,
    format_robustness,
    format_significance,
    format_table,
    has_metric,
    reference_names,
    split_note,
)
from .targets import format_targets, split_table

__all__ = ["ERROR_TABLES", "PAPER_METRIC", "table_sections"]

#: The paper's metric (Table I): minimum test error over the epochs. Runs that read the test
#: split once (issue 17) no longer record it; its table is shown only when every run has it.
PAPER_METRIC = "min_test_error"
#: Tables of one more metric each, shown when some run recorded it: (metric, title).
ERROR_TABLES = (
    # The split every choice is made on (issue 17): a default, a setting or an ablation is
    # chosen by this table, never by a test table.
    ("best_val_error", "Validation error at the best epoch (the split choices are made on)"),
    ("test_position_rmse_mm", "Position RMSE (mm, world frame)"),
    ("test_body_position_rmse_mm", "Position RMSE (mm, body frame: best rigid rotation removed)"),
    ("test_velocity_rmse_mm_s", "Velocity RMSE (mm/s)"),
)


def _section(title: str, text: Callable[[], str], note: str = "") -> list[str]:
    try:
        body = text()
    except Exception as e:  # one broken table must not hide the others
        warnings.warn(f"report section {title!r} failed: {e}", RuntimeWarning, stacklevel=2)
        body = f"_Could not compute this section: {type(e).__name__}: {e}_"
    return [f"## {title}", "", body, ""] + ([note, ""] if note else [])


def table_sections(records: list[RunRecord]) -> list[str]:
    """Every table of the report, as Markdown lines (see the module docstring); a table whose
    metric no run recorded is left out, and a table that fails becomes a one-line note. The
    learning curve reads every record; the other tables each problem's main data size
    (`learning_curve.main_runs`)."""
    every = records
    records = main_runs(records)
    note = split_note(records)
    refs = reference_names(records)
    md = _section(
        f"Table I: {HEADLINE_METRIC} (mean ± std over seeds)",
        lambda: format_table(records, HEADLINE_METRIC),
        note,
    )
    lacking = [r for r in records if r.metric(HEADLINE_METRIC) is None]
    if lacking:
        names = ", ".join(f"`runs/{r.robot}/{r.method}/tau{r.tau}/seed{r.seed}`" for r in lacking)
        md += [f"_{len(lacking)} finished run(s) recorded no `{HEADLINE_METRIC}`: {names}._", ""]
    if refs:
        md += _section(
            "Table I, reference predictors: each run's network beside the predictors fitted on "
            "its training split (test error, mean ± std over seeds)",
            lambda: format_references(records),
            note,
        )
    if has_metric(records, PAPER_METRIC, every=True):
        md += _section(
            f"Table I (paper metric): {PAPER_METRIC} (mean ± std over seeds)",
            lambda: format_table(records, PAPER_METRIC),
            note,
        )
    for metric, title in ERROR_TABLES:
        if has_metric(records, metric):
            md += _section(
                f"{title}: {metric} (mean ± std over seeds)",
                lambda metric=metric: format_table(records, metric),
                note,
            )
    definition = (
        "improvement = (mean baseline - mean {ref}) / mean baseline over the {cells} both "
        "methods have; p: paired t-test over the same {cells}; n: number of pairs."
    )
    md += _section(
        f"Significance: {REFERENCE} vs each baseline per budget (paired t-test by seed)",
        lambda: (
            definition.format(ref=REFERENCE, cells="seeds")
            + "\n\n"
            + format_significance(compare(records, REFERENCE, HEADLINE_METRIC))
        ),
        note,
    )
    md += _section(
        "Table III: all budgets pooled per robot (paired by budget and seed)",
        lambda: (
            definition.format(ref=REFERENCE, cells="(tau, seed) cells")
            + "\n\n"
            + format_significance(compare(records, REFERENCE, HEADLINE_METRIC, pooled=True))
        ),
        note,
    )
    ablations = [c for c in compare(records, REFERENCE, HEADLINE_METRIC, pooled=True)
                 if c.baseline in ABLATIONS]  # fmt: skip
    if ablations:
        md += _section(
            f"Ablations: {REFERENCE} vs its ablations (pooled per robot, paired by budget and "
            "seed)",
            lambda: (
                "learned_theta: theta-order rounding; greedy_only: a network trained on random "
                "masks, then greedy selection (no selection layer); learned_retrain: "
                f"{REFERENCE}'s placement, a fresh network trained by the fixed-placement rule. "
                + definition.format(ref=REFERENCE, cells="(tau, seed) cells")
                + "\n\n"
                + format_significance(ablations)
            ),
            note,
        )
    phase1 = format_phase1(records)
    if phase1:
        md += _section(
            "Phase 1's share of the placement: phase1_rounded (sensors phase 1's rounding "
            "placed; greedy selection added the rest), pooled over tau",
            lambda: phase1,
            note,
        )
    if refs:
        md += _section(
            f"Table III, {REFERENCE} network vs the reference predictors on its own runs "
            "(pooled per robot, paired by budget and seed)",
            lambda: (
                "baseline: "
                + "; ".join(f"{n} = {REFERENCE_PREDICTORS.get(n, n)}" for n in refs)
                + ".\n\n"
                + format_significance(compare_to_references(records, refs))
            ),
            note,
        )
    gap = (
        "(mean random - mean method) / (mean random - mean full) over the {cells} where the "
        "method, random and full all have a run; 0 = random placement, 1 = every candidate "
        "sensed."
    )
    md += _section(
        "Gap closed per budget: (random - method) / (random - full)",
        lambda: (
            gap.format(cells="seeds")
            + "\n\n"
            + format_gap_table(gap_closed(records, HEADLINE_METRIC))
        ),
        note,
    )
    md += _section(
        "Gap closed, all budgets pooled per robot",
        lambda: (
            gap.format(cells="(tau, seed) cells")
            + "\n\n"
            + format_gap_table(gap_closed(records, HEADLINE_METRIC, pooled=True))
        ),
        note,
    )
    robust = format_robustness(records)
    if robust:
        md += _section(
            "Table IV: robustness, test error with the tau sensors' readings corrupted at "
            "evaluation time (mean ± std over seeds)",
            lambda: (
                "clean: test_error_at_best_val; noise k %: Gaussian read noise of k % of each "
                "sensor's own std; dropout: one sensor read as its training mean (mean and "
                "worst over the sensors dropped); bias 10 %: every reading offset by 10 % of "
                "its sensor's std.\n\n" + robust
            ),
            note,
        )
    if curve_cells(every):
        md += _section(
            "Learning curve: held-out test error against the number of training restarts "
            "(mean ± std over seeds)",
            lambda: (
                "training restarts: split_train_size, the training restarts a run used "
                "(train_restarts 0: all of them); the network beside the reference predictors "
                "of the same runs.\n\n" + format_learning_curve(every)
            ),
            split_note(every),
        )
    md += _section(
        "Targets (issue 17)",
        lambda: (
            "Each target computed from the tables above; missed when any robot misses it, "
            "not measurable when a robot lacks the runs it needs (named).\n\n"
            + format_targets(records)
            + (
                f"\n\nHow each robot's runs were split:\n\n{split}"
                if (split := split_table(records))
                else ""
            )
        ),
    )
    return md
