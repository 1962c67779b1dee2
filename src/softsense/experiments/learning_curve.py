"""The learning curve of issue 17 (item 7): held-out test error against the number of training
restarts, from runs that differ only in ``train_restarts`` (a `RunSettings` field).

A learning curve is several grids, one ``softsense experiment --train-restarts K --out DIR_K``
each (a run folder's path has no room for K), reported together (`archive.load_sources`).
Runs of one identity (problem, method, tau, seed) and different ``train_restarts`` are then
distinct records: `main_runs` keeps, per problem, those of the main data size (``0``: every
training restart, else the largest K) for every other table, and `format_learning_curve`
sets them all side by side: per problem, method and tau, one row per K with the number of
training restarts actually used (the ``split_train_size`` metric), the network's test error
and the reference predictors' (no sensors, ridge on the run's own sensors, 1-NN on all
candidates), mean ± std over seeds. `learning_curve_plot` draws the same numbers.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path

from .stats import HEADLINE_METRIC, RunRecord, mean_std, method_sort_key, train_restarts_of
from .tables import REFERENCE_PREDICTORS, md_table, num

__all__ = [
    "CURVE_REFERENCES",
    "curve_cells",
    "format_learning_curve",
    "learning_curve_plot",
    "main_runs",
]

#: The reference predictors a learning curve shows beside the network, in column order (each
#: only when some run of the table has it: ``ridge_all`` came later than the others).
CURVE_REFERENCES = ("mean", "ridge_tau", "nn1_all", "ridge_all")
#: The metric that says how many training restarts (or items) a run used.
TRAIN_SIZE = "split_train_size"

Cells = dict[tuple[str, str, int], dict[int, list[RunRecord]]]


def main_runs(records: Iterable[RunRecord]) -> list[RunRecord]:
    """The runs every table but the learning curve reads: per problem, those of its main data
    size (``train_restarts`` 0, every training restart, when the problem has such runs; else
    the largest ``train_restarts``). Records of a single grid are returned as they are."""
    records = list(records)
    sizes: dict[str, set[int]] = defaultdict(set)
    for r in records:
        sizes[r.robot].add(train_restarts_of(r))
    main = {p: 0 if 0 in ks else max(ks) for p, ks in sizes.items()}
    return [r for r in records if train_restarts_of(r) == main[r.robot]]


def curve_cells(records: Iterable[RunRecord]) -> Cells:
    """``{(problem, method, tau): {train_restarts: runs}}`` for every (problem, method, tau)
    with runs of at least two ``train_restarts`` values (a curve has two points or more)."""
    cells: Cells = defaultdict(lambda: defaultdict(list))
    for r in records:
        cells[(r.robot, r.method, r.tau)][train_restarts_of(r)].append(r)
    return {
        key: dict(by_k)
        for key, by_k in sorted(
            cells.items(), key=lambda kv: (kv[0][0], kv[0][2], method_sort_key(kv[0][1]))
        )
        if len(by_k) > 1
    }


def _sizes(runs: list[RunRecord]) -> list[int]:
    return sorted({int(v) for r in runs if (v := r.metric(TRAIN_SIZE)) is not None})


def _order(k: int, runs: list[RunRecord]) -> tuple[float, int]:
    """Rows by the number of training restarts used (K when unrecorded; K = 0 is all: last)."""
    sizes = _sizes(runs)
    return (float(sizes[0]) if sizes else float(k) if k else float("inf"), k)


def _stats(runs: list[RunRecord], metric: str) -> tuple[float, float, int]:
    """(mean, std, n) of ``metric`` over the ``runs`` that have it (`stats.mean_std`)."""
    values = [v for r in runs if (v := r.metric(metric)) is not None]
    return (*mean_std(values), len(values))


def _mean_std(runs: list[RunRecord], metric: str, digits: int) -> str:
    mean, std, n = _stats(runs, metric)
    return "–" if not n else f"{num(mean, digits)} ± {num(std, digits)}"


def format_learning_curve(records: Iterable[RunRecord], digits: int = 3) -> str:
    """The learning curve as Markdown: one table per (problem, method, tau) of `curve_cells`,
    rows by the number of training restarts used (``split_train_size``; ``train_restarts`` 0
    is all of them), columns the seeds ``n``, the network's headline test error and the
    `CURVE_REFERENCES` predictors' (mean ± std over seeds). "" when no curve is found."""
    cells = curve_cells(records)
    md = []
    for (problem, method, tau), by_k in cells.items():
        runs_of_cell = [r for runs in by_k.values() for r in runs]
        refs = [
            n
            for n in CURVE_REFERENCES
            if any(r.metric(f"ref_{n}_test_error") is not None for r in runs_of_cell)
        ]
        rows = []
        for k, runs in sorted(by_k.items(), key=lambda kv: _order(*kv)):
            sizes = _sizes(runs)
            rows.append(
                [
                    "/".join(map(str, sizes)) or "–",
                    f"{k} (all)" if k == 0 else str(k),
                    str(_stats(runs, HEADLINE_METRIC)[2]),
                    _mean_std(runs, HEADLINE_METRIC, digits),
                    *(_mean_std(runs, f"ref_{n}_test_error", digits) for n in refs),
                ]
            )
        header = ["training restarts", "train_restarts", "n", "network"]
        header += [REFERENCE_PREDICTORS[n] for n in refs]
        md += [f"### {problem}, {method}, tau = {tau}", "", md_table(header, rows), ""]
    return "\n".join(md).rstrip()


def learning_curve_plot(
    records: Iterable[RunRecord], problem: str, tau: int, path: str | Path
) -> Path:
    """Test error (mean ± std over seeds) against the training restarts used, for every
    method with a curve at (``problem``, ``tau``), with the first method's reference
    predictors dashed; written as a PNG to ``path``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from softsense.viz.plots import METHOD_COLORS

    fig = Figure(figsize=(5.0, 3.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    mine = {m: by_k for (p, m, t), by_k in curve_cells(records).items() if (p, t) == (problem, tau)}
    if not mine:
        raise ValueError(f"no learning curve of {problem} at tau = {tau}")
    for i, (method, by_k) in enumerate(mine.items()):
        points = sorted(by_k.items(), key=lambda kv: _order(*kv))
        x = [(_sizes(runs) or [k])[0] for k, runs in points]
        lines = [(HEADLINE_METRIC, method, "-")]
        if i == 0:
            lines += [
                (f"ref_{n}_test_error", REFERENCE_PREDICTORS[n], "--") for n in CURVE_REFERENCES
            ]
        for metric, label, style in lines:
            got = [_stats(runs, metric) for _, runs in points]
            if not any(n for _, _, n in got):
                continue
            color = METHOD_COLORS.get(method) if style == "-" else None
            ax.errorbar(x, [g[0] for g in got], yerr=[g[1] for g in got], fmt=style + "o",
                        color=color, label=label, capsize=3, markersize=4)  # fmt: skip
    ax.set_xlabel("training restarts")
    ax.set_ylabel("test error (normalised)")
    ax.set_title(f"{problem}, tau = {tau}: learning curve")
    ax.legend(fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", bbox_inches="tight")
    return path
