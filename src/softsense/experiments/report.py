"""The experiment report: tables (Table I / III of the paper), significance tests, the
gap-closed table and per-robot figures, written as Markdown and HTML from the run folders --
or the same tables alone from an archive (`archive`).

``write_report(out)`` writes ``OUT/report.md``, ``OUT/report.html`` and the pictures in
``OUT/report_files/``. It needs nothing but the folders (see `layout`): a section whose data is
missing (no learned runs, no theta, no latent traversal, ...) is replaced by a one-line note,
and a figure that fails to draw becomes a note too, so a partial grid still gets a report.
``out`` may be an experiment folder, one run folder or any folder in between
(`layout.run_folders`), or an archive folder (``runs.csv``: then the report has the tables and
no figures). A finished run whose files cannot be read is left out of the tables and listed,
with the reason, under "Skipped runs".

``tables_markdown(source)`` is every table of the report as one Markdown document (what
``softsense report DIR --format markdown`` prints): the same runs give the same text byte for
byte, whether read from the run folders or from their archive -- no dates, paths or timings.
Several folders (the grids of a learning curve, one per ``--train-restarts``) report as one
(`archive.load_sources`), from their folders or from one archive of them, byte for byte.

The tables are `sections.table_sections` (Table I, references, Table III, ablations, gap
closed, Table IV, the learning curve, issue 17's targets); the figures per robot are drawn
here, and the learning curve's figure when runs differ in ``train_restarts``.

The HTML is converted from the Markdown by `markdown.markdown_to_html` (re-exported here)
with markdown-it-py (CommonMark plus GFM pipe tables), so the HTML says what the Markdown
says, as any Markdown viewer would show it.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

from .archive import Source, load_sources
from .figures import MISSING as _MISSING
from .figures import Figures, pick_run, safe_name
from .layout import METRIC_KEYS, run_folders
from .learning_curve import curve_cells, learning_curve_plot, main_runs
from .markdown import markdown_to_html
from .sections import ERROR_TABLES, PAPER_METRIC, table_sections
from .stats import (
    FULL,
    HEADLINE_METRIC,
    REFERENCE,
    RunRecord,
    method_sort_key,
    train_restarts_of,
)
from .tables import (
    format_gap_table,
    format_significance,
    format_table,
    has_metric,
    md_table,
    num,
)
from .tasks import task_of_problem

__all__ = [
    "ERROR_TABLES",
    "PAPER_METRIC",
    "format_gap_table",
    "format_significance",
    "format_table",
    "markdown_to_html",
    "no_runs_message",
    "table_sections",
    "tables_markdown",
    "write_report",
]


def no_runs_message(folder: str | Path) -> str:
    """One line saying why ``folder`` gives no report and what to pass instead (for a
    command that found no finished runs in it)."""
    folder = Path(folder)
    expected = (
        "pass an archive folder (holding runs.csv, written by softsense report OUT --archive), "
        "the folder given to softsense experiment --out (the one holding runs/), or a "
        "folder below it down to one run folder OUT/runs/<robot>/<method>/tau<N>/seed<S>"
    )
    if not folder.exists():
        return f"{folder} does not exist; {expected}"
    if not folder.is_dir():
        return f"{folder} is a file, not a folder; {expected}"
    runs = run_folders(folder)
    if runs:
        return (
            f"{folder} holds {len(runs)} run folder(s), none finished yet: rerun the same "
            "softsense experiment command to finish them"
        )
    return f"{folder} holds no run folders; {expected}"


def _skipped_section(skipped: list[tuple[str, str]]) -> list[str]:
    """The runs `load_runs` could not read (folder relative to the source, reason): they are
    in no table."""
    if not skipped:
        return []
    md = [
        "## Skipped runs",
        "",
        f"{len(skipped)} finished run(s) could not be read and are left out of every table "
        "and figure above; fix or delete the file named (deleting the run folder makes the "
        "next softsense experiment train it again):",
        "",
    ]
    for name, reason in skipped:
        md.append(f"- `{name}`: {' '.join(reason.split())}")
    return md + [""]


def _recorded_task(records: list[RunRecord]) -> str | None:
    """The ``task`` the first of ``records`` that names one recorded in ``config.json``."""
    for r in records:
        task = r.config.get("task") if isinstance(r.config, dict) else None
        if isinstance(task, str):
            return task
    return None


def _robot_section(robot: str, records: list[RunRecord], figs: Figures) -> list[str]:
    """Figures of one robot (a problem: a robot, or a task filed under its name): convergence
    per tau, theta, placements, contributions, then its task's section (`tasks`: the latent
    traversal, confusion matrices, predicted stiffness)."""
    from softsense.viz import plots  # viz is imported lazily: tables need no matplotlib

    md = [f"## {robot}", ""]
    mine = [r for r in records if r.robot == robot]
    task = task_of_problem(robot, _recorded_task(mine))
    taus = sorted({r.tau for r in mine if r.method != FULL})
    methods = sorted({r.method for r in mine if r.method != FULL}, key=method_sort_key)

    md += ["### Convergence", ""]
    if not taus:
        md += ["_No placement runs (only full sensorisation)._", ""]
    for tau in taus:
        md += [
            figs.draw(
                f"{safe_name(robot)}_tau{tau}_convergence.png",
                lambda p, tau=tau: plots.convergence_plot(mine, robot, tau, p),
                f"{robot} convergence tau={tau}",
            ),
            "",
        ]

    md += ["### Selection probabilities", ""]
    run = pick_run(mine, lambda r: r.method == REFERENCE and r.theta is not None)
    if run is None:
        md += [f"_No {REFERENCE} run of {robot} saved theta._", ""]
    else:
        md += [
            f"{REFERENCE}, tau = {run.tau}, seed {run.seed}; highlighted: the final placement.",
            "",
            figs.draw(
                f"{safe_name(robot)}_tau{run.tau}_seed{run.seed}_theta.png",
                lambda p: plots.theta_plot(
                    run.theta,
                    p,
                    selected=run.placement.get("indices"),
                    title=f"{robot}, tau = {run.tau}",
                ),
                f"{robot} theta evolution",
            ),
            "",
        ]

    md += ["### Placements", ""]
    if not taus:
        md += ["_No placements to draw._", ""]
    else:
        md.append("Seed 0 (or the lowest seed that finished) of each method.")
        md.append("")
        rows = []
        for tau in taus:
            cells = []
            for method in methods:
                r = pick_run(mine, lambda r, m=method, t=tau: r.method == m and r.tau == t)
                if r is None:
                    cells.append(_MISSING)
                elif r.rest_positions is None:
                    cells.append("no rest positions")
                else:
                    cells.append(
                        figs.draw(
                            f"{safe_name(robot)}_{safe_name(method)}_tau{tau}_seed{r.seed}_placement.png",
                            lambda p, r=r: plots.placement_picture(
                                robot,
                                r.rest_positions,
                                p,
                                f"{r.method}, tau = {r.tau}",
                                body=task.body(),
                                data=r.config.get("data"),
                            ),
                            f"{method} tau={tau}",
                        )
                    )
            rows.append([str(tau), *cells])
        md += [md_table(["tau", *methods], rows), ""]

    md += ["### Sensor contributions", ""]
    drew = False
    for tau in taus:
        r = pick_run(
            mine,
            lambda r, t=tau: (
                r.method == REFERENCE
                and r.tau == t
                and r.rest_positions is not None
                and isinstance(r.metrics.get("contributions"), list)
                and len(r.metrics["contributions"]) == len(r.rest_positions)
            ),
        )
        if r is None:
            continue
        drew = True
        on = r.metric(HEADLINE_METRIC)
        md += [
            f"tau = {tau}, seed {r.seed}: test error with each sensor alone switched off"
            + (f" (all sensors on: {num(on)})." if on is not None else "."),
            "",
            figs.draw(
                f"{safe_name(robot)}_tau{tau}_seed{r.seed}_contributions.png",
                lambda p, r=r: plots.contribution_map(
                    robot,
                    r.rest_positions,
                    r.metrics["contributions"],
                    p,
                    title=f"{robot}, tau = {r.tau}: sensor contributions",
                    body=task.body(),
                    data=r.config.get("data"),
                ),
                f"{robot} contributions tau={tau}",
            ),
            "",
        ]
    if not drew:
        md += [f"_No {REFERENCE} run of {robot} recorded contributions._", ""]

    return md + task.report_section(robot, mine, figs)


def _summary(source: Source) -> list[str]:
    """The report's opening lines: what was read, and what the errors are."""
    records = source.records
    robots = sorted({r.robot for r in records})
    methods = sorted({r.method for r in records}, key=method_sort_key)
    seeds = sorted({r.seed for r in records})
    n = source.unfinished
    metrics = f"`{HEADLINE_METRIC}`: {METRIC_KEYS[HEADLINE_METRIC]}"
    if has_metric(records, PAPER_METRIC, every=True):
        metrics += f"; `{PAPER_METRIC}`: the paper's metric, minimum test error over all epochs"
    sizes = sorted({train_restarts_of(r) for r in records})
    curve = []
    if len(sizes) > 1:
        named = ", ".join(f"{k} (all)" if k == 0 else str(k) for k in sizes)
        curve = [
            f"- train_restarts: {named}; the learning curve sets them side by side, every "
            "other table reads each problem's runs of its largest training set (0, all "
            "training restarts, where present)"
        ]
    return [
        "# softsense experiment report",
        "",
        f"- runs: {len(records)} finished"
        + (f", {n} unfinished (ignored)" if n else "")
        + (
            f", {len(source.skipped)} unreadable (skipped, see Skipped runs)"
            if source.skipped
            else ""
        ),
        f"- robots: {', '.join(robots) or _MISSING}",
        f"- methods: {', '.join(methods) or _MISSING}",
        f"- seeds: {', '.join(map(str, seeds)) or _MISSING}",
        *curve,
        "",
        f"Errors are mean squared errors of the normalised targets (lower is better); {metrics}.",
        "",
    ]


def _text(md: list[str]) -> str:
    return "\n".join(md).rstrip() + "\n"


def tables_markdown(source: Source | str | Path | Sequence[str | Path]) -> str:
    """Every table of the report of ``source`` (a `Source`, or one or several folders for
    `archive.load_sources`) as one Markdown document: the opening summary, the tables and the
    skipped runs, no figures. Deterministic: the same runs give the same text, byte for byte,
    from their folders or from their archive."""
    if not isinstance(source, Source):
        source = load_sources(source)
    md = _summary(source)
    if not source.records:
        md += ["_No finished runs: nothing to report yet._", ""]
    else:
        md += table_sections(source.records)
    return _text(md + _skipped_section(source.skipped))


def select_sections(md: str, headings: Sequence[str]) -> str:
    """The ``## `` sections of ``md`` whose heading starts with one of ``headings`` (each
    section from its heading to the next ``## ``), in the document's order, joined as one
    document: what README.md and docs/results.md quote of a report. ValueError (one line)
    naming the headings there are when one of ``headings`` matches no section."""
    sections = ["## " + part for part in md.split("\n## ")[1:]]
    titles = [s.splitlines()[0][3:] for s in sections]
    missing = [h for h in headings if not any(t.startswith(h) for t in titles)]
    if missing:
        raise ValueError(
            f"no report section starts with {missing[0]!r}; the sections are: " + "; ".join(titles)
        )
    chosen = [
        s.rstrip() for s, t in zip(sections, titles) if any(t.startswith(h) for h in headings)
    ]
    return "\n\n".join(chosen) + "\n"


def _curve_figures(records: list[RunRecord], figs: Figures) -> list[str]:
    """The learning curve's figure per (problem, tau) with one (`learning_curve`)."""
    md = ["## Learning curves", ""]
    for problem, tau in sorted({(p, t) for p, _, t in curve_cells(records)}):
        md += [
            figs.draw(
                f"{safe_name(problem)}_tau{tau}_learning_curve.png",
                lambda p, problem=problem, tau=tau: learning_curve_plot(records, problem, tau, p),
                f"{problem} learning curve tau={tau}",
            ),
            "",
        ]
    return md


def write_report(
    out: str | Path | Sequence[str | Path],
    path: str | Path | None = None,
    source: Source | None = None,
) -> Path:
    """Write the experiment report of ``out`` and return the Markdown file's path.

    Writes ``path`` (default ``OUT/report.md``), the same report as HTML next to it
    (``.html``) and its pictures in ``<stem>_files/`` beside it (``OUT/report_files/``).

    Contents: the tables of `table_sections` and, unless ``out`` is an archive (no figures
    can be drawn from one), per robot: convergence per budget, theta evolution, placement
    pictures (seed 0), sensor contributions and the task's section (e.g. the latent traversal
    of the learned run). ``source``: the runs of ``out`` when the caller read them already
    (`archive.load_sources`). Several folders (a learning curve's grids) report as one, by
    default into the first one, with the learning curve's figures.
    """
    folders = [out] if isinstance(out, (str, Path)) else list(out)
    md_path = Path(path) if path is not None else Path(folders[0]) / "report.md"
    md_path.parent.mkdir(parents=True, exist_ok=True)
    source = source if source is not None else load_sources(folders)
    records = source.records
    md = _summary(source)
    if not records:
        md += ["_No finished runs: nothing to report yet._", ""]
    else:
        md += table_sections(records)
        if source.archive:
            md += ["_An archive holds no models or arrays: tables only, no figures._", ""]
        else:
            folder = md_path.parent / f"{md_path.stem}_files"
            folder.mkdir(parents=True, exist_ok=True)
            figs = Figures(folder, folder.name)
            if curve_cells(records):
                md += _curve_figures(records, figs)
            main = main_runs(records)
            for robot in sorted({r.robot for r in main}):
                try:
                    md += _robot_section(robot, main, figs)
                except Exception as e:  # a broken robot must not hide the others
                    warnings.warn(
                        f"report section {robot} failed: {e}", RuntimeWarning, stacklevel=2
                    )
                    md += [f"## {robot}", "", f"_Could not draw this robot: {e}_", ""]

    text = _text(md + _skipped_section(source.skipped))
    md_path.write_text(text, encoding="utf-8")
    md_path.with_suffix(".html").write_text(markdown_to_html(text), encoding="utf-8")
    return md_path
