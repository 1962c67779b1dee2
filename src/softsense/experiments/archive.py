"""A compact archive of an experiment's run metrics, from which every table is regenerated.

An experiment folder holds models, datasets and arrays; its archive holds only what the
tables need, small enough to commit under ``results/`` (a 480-run grid is a few hundred kB):

``runs.csv``
    one row per finished run, sorted by (problem, method in table order, tau, seed,
    train_restarts): its identity (``problem``, ``task``, ``robot``, ``method``, ``tau``,
    ``seed``), ``data`` (the dataset's file name), ``config.<field>`` for ``epochs``,
    ``split_seed``, ``train_restarts`` (a learning curve's runs differ in it only) and every
    other `RunConfig` field that differs between the archived runs
    (the fields all runs share are in ``grid.json``), then every scalar metric of its
    ``metrics.json`` (`stats.flat_metrics`: the nested ``references`` become
    ``ref_<predictor>_<key>``; lists such as ``contributions`` are left out), columns sorted.
``grid.json``
    the grid's settings (``OUT/grid.json`` without its paths), the `RunConfig` fields every
    run shares, the softsense version and git commit that wrote the archive, when the last
    archived run finished (its ``done`` file's time, UTC), the number of unfinished runs,
    the finished runs that could not be read (with the reason), the sum of the runs' wall
    times and the type of every column of ``runs.csv``.

Why CSV and not JSON lines: one line per run keeps a diff to the runs that changed without
repeating ~40 key names on every line (half the size), and opens in any spreadsheet. Types do
not survive CSV, so ``grid.json`` names each column's (int, float, bool or str); an empty cell
is a value the run did not record.
Floats are written with ``repr`` (they read back exactly), rows and columns are sorted and no
absolute path is written, so archiving the same runs again gives byte-identical files
(`write_archive`); `read_archive` gives back `RunRecord` objects that the tables read exactly as
those of the run folders (`stats.load_runs`), so ``softsense report`` prints the same tables
from either (`load_source`; several folders, e.g. a learning curve's grids: `load_sources`).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from .layout import code_commit as _git_commit  # the writer's commit, in grid.json
from .layout import finished_runs, read_json, run_folders
from .stats import (
    TRAIN_RESTARTS,
    RunRecord,
    flat_metrics,
    load_runs,
    method_sort_key,
    train_restarts_of,
)

__all__ = [
    "GRID_FILE",
    "IDENTITY",
    "RUNS_FILE",
    "Source",
    "archive_table",
    "is_archive",
    "load_source",
    "load_sources",
    "read_archive",
    "write_archive",
]

#: The archive's files.
RUNS_FILE, GRID_FILE = "runs.csv", "grid.json"
#: What ``grid.json``'s ``format`` says (raised when the layout changes).
FORMAT = "softsense-archive-1"
#: The identity columns of ``runs.csv``, first, in this order (then ``data``).
IDENTITY = ("problem", "task", "robot", "method", "tau", "seed")
#: `RunConfig` fields written on every row even when all runs share them (``train_restarts``:
#: the runs of a learning curve differ only in it).
ALWAYS = ("epochs", "split_seed", TRAIN_RESTARTS)
#: Prefix of the `RunConfig` columns.
CONFIG = "config."
#: ``OUT/grid.json`` keys left out of the archive: paths of the machine that ran the grid.
_PATH_KEYS = ("out", "data_dir", "manual_dir")
#: `RunConfig` keys that are identity columns (``budget`` is ``tau``) or paths (``data``,
#: ``manual``: written as their file names).
_IDENTITY_CONFIG = ("robot", "method", "budget", "seed", "task")

Scalar = bool | int | float | str


@dataclass
class Source:
    """The runs a report is made of, from an experiment folder or an archive.

    Attributes:
        records: the finished runs (`RunRecord`), sorted by folder.
        unfinished: number of run folders without a ``done`` file (not in any table).
        skipped: (run folder relative to the source, reason) of every finished run that could
            not be read.
        archive: whether the source is an archive (no figures can be drawn from it).
        meta: an archive's ``grid.json`` ({} for an experiment folder).
    """

    records: list[RunRecord]
    unfinished: int = 0
    skipped: list[tuple[str, str]] = field(default_factory=list)
    archive: bool = False
    meta: dict = field(default_factory=dict)


def is_archive(folder: str | Path) -> bool:
    """Whether ``folder`` is an archive (holds ``runs.csv``)."""
    return (Path(folder) / RUNS_FILE).is_file()


# ----------------------------------------------------------------------------- writing


def _name(path: str | Path | None) -> str | None:
    """A path's file name (what identifies a dataset or a manual placement, anywhere)."""
    return None if path is None else Path(str(path)).name


def _relative(path: Path, root: Path) -> str:
    try:
        return path.relative_to(root).as_posix()
    except ValueError:
        return path.name


def _row(record: RunRecord) -> tuple[dict[str, Scalar | None], dict[str, Scalar | None]]:
    """(identity and metric cells, config cells) of one run."""
    config = record.config if isinstance(record.config, dict) else {}
    task = config.get("task", record.metrics.get("task"))
    cells: dict[str, Scalar | None] = {
        "problem": record.robot,
        "task": task if isinstance(task, str) else None,
        "robot": config.get("robot") if isinstance(config.get("robot"), str) else None,
        "method": record.method,
        "tau": record.tau,
        "seed": record.seed,
        "data": _name(config.get("data")),
    }
    for key, value in flat_metrics(record.metrics).items():
        if key not in cells:  # the metric ``task`` repeats the identity's
            cells[key] = value
    settings: dict[str, Scalar | None] = {}
    for key, value in config.items():
        if key in _IDENTITY_CONFIG or key == "data":
            continue
        if key == "manual":
            value = _name(value)
        if value is None or isinstance(value, (bool, int, float, str)):
            settings[key] = value
    return cells, settings


def _kind(values: list[Scalar | None]) -> str:
    """The column type of ``values`` (None ignored): bool, int, float (ints and floats) or str."""
    present = [v for v in values if v is not None]
    if not present:
        return "str"
    if all(isinstance(v, bool) for v in present):
        return "bool"
    if any(isinstance(v, (str, bool)) for v in present):
        return "str"
    if all(isinstance(v, int) for v in present):
        return "int"
    return "float"


def _cell(value: Scalar | None, kind: str) -> str:
    if value is None:
        return ""
    if kind == "bool":
        return "true" if value else "false"
    if kind == "float":
        return repr(float(value))  # exact round trip; nan / inf as "nan" / "inf"
    if kind == "int":
        return str(int(value))
    return str(value).replace("\r", " ").replace("\n", " ")


def _row_key(row: dict) -> tuple:
    k = row.get(CONFIG + TRAIN_RESTARTS)
    return (row["problem"], method_sort_key(str(row["method"])), row["tau"], row["seed"], k or 0)


def archive_table(records: list[RunRecord]) -> tuple[str, dict[str, str], dict[str, Scalar]]:
    """``runs.csv``'s text for ``records``, the type of each column and the `RunConfig`
    fields every record shares (with their value), as `write_archive` writes them."""
    pairs = [_row(r) for r in records]
    keys = sorted({k for _, s in pairs for k in s})
    shared: dict[str, Scalar] = {}
    varying = []
    for key in keys:
        values = [s.get(key, None) for _, s in pairs]
        have = [key in s for _, s in pairs]
        if key not in ALWAYS and all(have) and all(v == values[0] for v in values):
            if values[0] is not None:
                shared[key] = values[0]
        else:
            varying.append(key)
    rows = []
    for cells, settings in pairs:
        row = {k: cells[k] for k in (*IDENTITY, "data")}
        row.update({CONFIG + k: settings.get(k) for k in varying})
        row.update({k: v for k, v in cells.items() if k not in row})
        rows.append(row)
    metrics = sorted(
        {k for row in rows for k in row} - {*IDENTITY, "data"} - {CONFIG + k for k in varying}
    )
    columns = [*IDENTITY, "data", *(CONFIG + k for k in varying), *metrics]
    kinds = {c: _kind([row.get(c) for row in rows]) for c in columns}
    kinds.update({c: "str" for c in ("problem", "task", "robot", "method", "data")})
    kinds["tau"] = kinds["seed"] = "int"
    rows.sort(key=_row_key)
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c), kinds[c]) for c in columns])
    return text.getvalue(), kinds, shared


def _finished_at(folders: list[Path]) -> str | None:
    """When the last of ``folders`` was finished (its ``done`` file's time), UTC, or None."""
    times = []
    for folder in folders:
        try:
            times.append((folder / "done").stat().st_mtime)
        except OSError:
            continue
    if not times:
        return None
    return datetime.fromtimestamp(int(max(times)), timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _grid_settings(source: Path) -> dict | None:
    """``source/grid.json`` (what `runner.run_grid` saved) without its paths, or None."""
    try:
        grid = read_json(source / "grid.json")
    except (OSError, ValueError):
        return None
    if not isinstance(grid, dict):
        return None
    return {k: v for k, v in grid.items() if k not in _PATH_KEYS}


def _reason(path: Path, why: str, source: Path) -> str:
    """``why`` on one line, with the run folder's own path (an OSError names it) relative."""
    for form in (str(path.resolve()), str(path)):
        why = why.replace(form, _relative(path, source))
    return " ".join(why.split())


def write_archive(
    source: str | Path | Sequence[str | Path], dest: str | Path, loaded: Source | None = None
) -> Path:
    """Write the archive of the finished runs at or below ``source`` (an experiment folder,
    its ``runs/`` or any folder down to one run; or a list of such folders, e.g. the grids of
    a learning curve, one per ``--train-restarts``: `load_sources`) into the folder ``dest``;
    returns ``dest``.

    Writes ``dest/runs.csv`` and ``dest/grid.json`` (see the module docstring; from several
    folders, ``grid`` lists each one's settings in the order given) and nothing else; both
    are byte-identical when the same runs are archived again by the same softsense commit. A
    finished run whose files cannot be read is listed in ``grid.json`` (``skipped``) instead
    of failing the archive.

    ``loaded``: the runs of ``source`` when the caller read them already (`load_sources`).

    Raises:
        ValueError: a source is an archive, ``dest`` is a file or an experiment or run
            folder, two sources hold the same run, or ``dest`` cannot be written.
    """
    import softsense

    sources = [Path(source)] if isinstance(source, (str, Path)) else [Path(s) for s in source]
    dest = Path(dest)
    for folder in sources:
        if is_archive(folder):
            raise ValueError(f"{folder} is an archive already; archive the experiment folder")
    if dest.exists() and not dest.is_dir():
        raise ValueError(f"archive {dest} is a file; give a folder for runs.csv and grid.json")
    if dest.is_dir() and ((dest / "runs").is_dir() or run_folders(dest)):
        raise ValueError(
            f"archive {dest} holds run folders; give a new folder (e.g. results/<grid>) so "
            "runs and their archive stay apart"
        )
    loaded = loaded if loaded is not None else load_sources(sources)
    records = loaded.records
    text, kinds, shared = archive_table(records)
    meta = {
        "format": FORMAT,
        "softsense_version": softsense.__version__,
        "git_commit": _git_commit(),
        "finished": _finished_at([p for folder in sources for p in finished_runs(folder)]),
        "grid": (
            _grid_settings(sources[0])
            if len(sources) == 1
            else [_grid_settings(folder) for folder in sources]
        ),
        "shared_config": shared,
        "runs": len(records),
        "unfinished": loaded.unfinished,
        "skipped": [{"run": name, "reason": why} for name, why in loaded.skipped],
        "run_wall_s_total": math.fsum(r.metric("wall_s") or 0.0 for r in records),
        "columns": kinds,
    }
    try:
        dest.mkdir(parents=True, exist_ok=True)
        (dest / RUNS_FILE).write_text(text, encoding="utf-8")
        (dest / GRID_FILE).write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    except OSError as err:
        raise ValueError(f"archive {dest} cannot be written: {err.strerror or err}") from None
    return dest


# ----------------------------------------------------------------------------- reading


def _parse(text: str, kind: str) -> Scalar | None:
    if text == "":
        return None
    if kind == "bool":
        return text == "true"
    if kind == "int":
        return int(text)
    if kind == "float":
        return float(text)
    return text


def read_archive(folder: str | Path) -> Source:
    """The runs of the archive ``folder`` (written by `write_archive`) as a `Source`.

    Each row becomes a `RunRecord` whose ``metrics`` are the row's metric columns (flat),
    ``config`` the shared `RunConfig` fields, the row's ``config.*`` columns and its identity,
    and whose ``placement``, ``curves`` and arrays are empty (an archive has none).

    Raises:
        ValueError: ``runs.csv`` or ``grid.json`` is missing, unreadable or lacks the
            identity columns (one line naming the file).
    """
    folder = Path(folder)
    try:
        meta = read_json(folder / GRID_FILE)
        if not isinstance(meta, dict):
            raise ValueError("not a JSON object")
    except FileNotFoundError:
        raise ValueError(
            f"archive {folder} has runs.csv but no grid.json; write it again with "
            "softsense report OUT --archive " + str(folder)
        ) from None
    except (OSError, ValueError) as err:
        raise ValueError(f"archive {folder}: grid.json is unreadable ({err})") from None
    kinds = meta.get("columns") if isinstance(meta.get("columns"), dict) else {}
    try:
        with (folder / RUNS_FILE).open(newline="", encoding="utf-8") as f:
            table = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise ValueError(f"archive {folder}: runs.csv is unreadable ({err})") from None
    header, rows = (table[0], table[1:]) if table else ([], [])
    missing = [c for c in IDENTITY if c not in header]
    if missing:
        raise ValueError(
            f"archive {folder}: runs.csv lacks the column(s) {', '.join(missing)}; "
            "write it again with softsense report OUT --archive"
        )
    shared = meta.get("shared_config") if isinstance(meta.get("shared_config"), dict) else {}
    records = []
    for number, row in enumerate(rows, start=2):
        if len(row) != len(header):
            raise ValueError(
                f"archive {folder}: runs.csv line {number} has {len(row)} cells, the header "
                f"{len(header)}"
            )
        try:
            cells = {c: _parse(v, kinds.get(c, "str")) for c, v in zip(header, row)}
            tau, seed = int(cells["tau"]), int(cells["seed"])
        except (TypeError, ValueError) as err:
            raise ValueError(f"archive {folder}: runs.csv line {number}: {err}") from None
        problem, method = str(cells["problem"]), str(cells["method"])
        config = dict(shared)
        config.update({c[len(CONFIG) :]: v for c, v in cells.items() if c.startswith(CONFIG)})
        config.update({"robot": cells["robot"], "method": method, "budget": tau, "seed": seed})
        config.update({"task": cells["task"], "data": cells.get("data")})
        metrics = {
            c: v
            for c, v in cells.items()
            if v is not None and c not in (*IDENTITY, "data") and not c.startswith(CONFIG)
        }
        records.append(
            RunRecord(
                robot=problem,
                method=method,
                tau=tau,
                seed=seed,
                path=Path("runs") / problem / method / f"tau{tau}" / f"seed{seed}",
                config=config,
                placement={},
                metrics=metrics,
                curves={},
            )
        )
    # as `load_runs` sorts its folders; a learning curve's runs share a folder name
    records.sort(key=lambda r: (r.path.parts, train_restarts_of(r)))
    skipped = [
        (str(s.get("run", "?")), str(s.get("reason", "")))
        for s in meta.get("skipped", [])
        if isinstance(s, dict)
    ]
    unfinished = meta.get("unfinished", 0)
    return Source(
        records=records,
        unfinished=unfinished if isinstance(unfinished, int) else 0,
        skipped=skipped,
        archive=True,
        meta=meta,
    )


def load_source(folder: str | Path) -> Source:
    """The runs of ``folder``: an archive (`read_archive`) or an experiment folder down to one
    run folder (`stats.load_runs`; damaged runs are skipped with a warning and listed)."""
    folder = Path(folder)
    if is_archive(folder):
        return read_archive(folder)
    skipped: list[tuple[Path, str]] = []
    records = load_runs(folder, skipped=skipped) if folder.is_dir() else []
    unfinished = sum(1 for p in run_folders(folder) if not (p / "done").exists())
    return Source(
        records=records,
        unfinished=unfinished if folder.is_dir() else 0,
        skipped=[(_relative(p, folder), _reason(p, why, folder)) for p, why in skipped],
    )


def _run_key(r: RunRecord) -> tuple:
    """(problem, method in table order, tau, seed, train_restarts): a run of several sources."""
    return (r.robot, method_sort_key(r.method), r.tau, r.seed, train_restarts_of(r))


def load_sources(folders: str | Path | Sequence[str | Path]) -> Source:
    """The runs of one or several folders (each an archive or an experiment folder, as
    `load_source` reads it), concatenated into one `Source`: the grids of a learning curve
    (one ``softsense experiment --train-restarts K --out DIR_K`` each) report as one.

    One folder gives `load_source`'s answer unchanged. From several, the records are sorted
    by (problem, method, tau, seed, train_restarts), the unfinished runs summed, each skipped
    run named ``<folder name>/<run>``, and ``archive`` is true when any folder is an archive
    (no figures). Runs of one identity that differ in ``train_restarts`` are distinct.

    Raises:
        ValueError: no folder, or two folders hold the same run (identity and train_restarts).
    """
    folders = [folders] if isinstance(folders, (str, Path)) else list(folders)
    if not folders:
        raise ValueError("no folder given; pass an experiment folder or an archive")
    if len(folders) == 1:
        return load_source(folders[0])
    seen: dict[tuple, str] = {}
    merged = Source(records=[])
    for folder in folders:
        got = load_source(folder)
        for record in got.records:
            key = _run_key(record)
            if key in seen:
                raise ValueError(
                    f"run {record.robot}/{record.method}/tau{record.tau}/seed{record.seed} "
                    f"(train_restarts {key[-1]}) is in both {seen[key]} and {folder}; give "
                    "grids that differ in --train-restarts (a learning curve), or report each "
                    "on its own"
                )
            seen[key] = str(folder)
        merged.records += got.records
        merged.unfinished += got.unfinished
        merged.skipped += [(f"{Path(folder).name}/{name}", why) for name, why in got.skipped]
        merged.archive = merged.archive or got.archive
    merged.records.sort(key=_run_key)
    return merged
