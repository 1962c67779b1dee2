"""The run records of an experiment: every finished run folder read into a `RunRecord`.

`load_runs` reads every finished run at or below a folder (see `layout` for the format) and
`load_run` one run folder; a finished run whose files cannot be read is skipped with a
warning and listed, so one damaged folder does not hide a whole grid. A record's metrics are
read through `flat_metrics`, so the nested ``references`` of ``metrics.json`` are scalar
metrics too (``ref_nn1_tau_test_error``); a record read from an archive
(`softsense.experiments.archive`) holds them flat already. `stats` reduces records to the
rows of the tables (and re-exports the names here).
"""

from __future__ import annotations

import re
import warnings
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .layout import finished_runs, read_json

__all__ = ["RunRecord", "flat_metrics", "load_run", "load_runs"]

#: How `flat_metrics` prefixes the entries of a nested metrics dict (others: its own key).
_PREFIXES = {"references": "ref"}

_RUN_PATH = re.compile(r"tau(?P<tau>-?\d+)$"), re.compile(r"seed(?P<seed>-?\d+)$")


def _scalar(value: object) -> bool:
    return isinstance(value, (bool, int, float, str))


def flat_metrics(metrics: dict) -> dict[str, bool | int | float | str]:
    """The scalar entries of a ``metrics.json`` dict, nested dicts flattened with ``_``.

    Lists (``contributions``, ``confusion``, split indices) and None are left out. The
    ``references`` entry becomes ``ref_<predictor>_<key>``: ``{"references": {"nn1_tau":
    {"test_error": 0.4}}}`` gives ``{"ref_nn1_tau_test_error": 0.4}``; any other nested dict
    ``<key>_<sub>``. A flat dict is returned as it is (so an archive's rows read the same).
    """
    out: dict[str, bool | int | float | str] = {}

    def walk(prefix: str, d: dict) -> None:
        for key, value in d.items():
            name = f"{prefix}_{key}" if prefix else str(key)
            if isinstance(value, dict):
                walk(_PREFIXES.get(name, name) if not prefix else name, value)
            elif _scalar(value):
                out[name] = value

    walk("", metrics if isinstance(metrics, dict) else {})
    return out


@dataclass
class RunRecord:
    """One finished run, as read from ``OUT/runs/<robot>/<method>/tau<tau>/seed<seed>/`` (or
    from a row of an archive's ``runs.csv``: then ``placement`` and ``curves`` are empty,
    ``metrics`` is already flat and ``path`` is the run's folder relative to the experiment).

    Attributes:
        robot, method, tau, seed: identity of the run, taken from the folder path (the layout
            is authoritative, so a config that lacks or misnames these fields still loads).
        path: the run folder.
        config: ``config.json`` as a dict (the `RunConfig` fields).
        placement: ``placement.json`` as a dict (``indices``, ``budget``, ``strategy``,
            ``rest_positions`` (tau, d) m or None, ...).
        metrics: ``metrics.json`` as a dict (see `layout.METRIC_KEYS`).
        curves: ``curves.json`` as a dict of per-epoch lists (``val_error`` ...).
        theta: (epochs, N) float32 selection probabilities, or None (non-learned methods).
        traversal_path: ``latent_traversal.npz`` when the run wrote one, else None (loaded
            lazily because it can be large).
    """

    robot: str
    method: str
    tau: int
    seed: int
    path: Path
    config: dict
    placement: dict
    metrics: dict
    curves: dict[str, list]
    theta: np.ndarray | None = None
    traversal_path: Path | None = None

    def metric(self, name: str) -> float | None:
        """The scalar metric ``name`` (a key of `flat_metrics`, e.g. ``test_error_at_best_val``
        or ``ref_nn1_tau_test_error``) as a float, or None when the run did not record it."""
        value = self.metrics.get(name)
        if value is None and "_" in name:
            value = flat_metrics(self.metrics).get(name)
        if value is None or isinstance(value, (list, dict, str)):
            return None
        return float(value)

    def text(self, name: str) -> str | None:
        """The string metric ``name`` (e.g. ``split_unit``), or None."""
        value = self.metrics.get(name)
        return value if isinstance(value, str) else None

    @property
    def rest_positions(self) -> np.ndarray | None:
        """(tau, d) rest positions (m, robot frame) of the chosen sensors, or None."""
        rest = self.placement.get("rest_positions")
        if rest is None:
            return None
        arr = np.asarray(rest, np.float64)
        return arr if arr.ndim == 2 and len(arr) else None


def _curves_as_columns(curves: object) -> dict[str, list]:
    """``curves.json`` as ``{key: per-epoch list}``; also accepts a list of per-epoch dicts so a
    writer that logs row by row reads the same."""
    if isinstance(curves, dict):
        return {str(k): list(v) if isinstance(v, list) else [v] for k, v in curves.items()}
    if isinstance(curves, list):
        cols: dict[str, list] = defaultdict(list)
        for row in curves:
            if isinstance(row, dict):
                for k, v in row.items():
                    cols[str(k)].append(v)
        return dict(cols)
    return {}


def _identity(path: Path) -> tuple[str, str, int, int] | None:
    """(robot, method, tau, seed) from ``.../runs/<robot>/<method>/tau<t>/seed<s>``."""
    tau_m, seed_m = _RUN_PATH[0].match(path.parent.name), _RUN_PATH[1].match(path.name)
    if tau_m is None or seed_m is None:
        return None
    return (
        path.parent.parent.parent.name,
        path.parent.parent.name,
        int(tau_m["tau"]),
        int(seed_m["seed"]),
    )


def _part(path: Path, name: str, read):
    """``read(path / name)``, or ValueError naming the file and what is wrong with it (a
    missing file, bad JSON, a truncated array, a JSON file that is not an object ...)."""
    file = path / name
    try:
        value = read(file)
    except FileNotFoundError:
        raise ValueError(f"{name} is missing") from None
    except Exception as e:  # JSONDecodeError, a truncated .npy, malformed curves ...
        text = str(e).strip().splitlines()
        detail = f"{type(e).__name__}: {text[0]}" if text else type(e).__name__
        raise ValueError(f"{name} is unreadable ({detail})") from None
    if name.endswith(".json") and name != "curves.json" and not isinstance(value, dict):
        raise ValueError(f"{name} holds a {type(value).__name__}, not a JSON object")
    return value


def _theta(file: Path) -> np.ndarray:
    theta = np.load(file)  # allow_pickle stays False: a .npy of objects is refused
    return theta[None] if theta.ndim == 1 else theta  # a single epoch written flat


def load_run(path: str | Path) -> RunRecord:
    """Read one run folder (finished or not) into a `RunRecord`.

    Raises:
        ValueError: a required file is missing or unreadable (named in the message), or the
            folder does not follow ``tau<t>/seed<s>``.
    """
    path = Path(path)
    ident = _identity(path)
    if ident is None:
        raise ValueError(
            f"{path} is not a run folder (expected .../<robot>/<method>/tau<t>/seed<s>)"
        )
    robot, method, tau, seed = ident
    config = _part(path, "config.json", read_json)
    placement = _part(path, "placement.json", read_json)
    metrics = _part(path, "metrics.json", read_json)
    curves = {}
    if (path / "curves.json").exists():
        curves = _part(path, "curves.json", lambda f: _curves_as_columns(read_json(f)))
    theta = _part(path, "theta.npy", _theta) if (path / "theta.npy").exists() else None
    traversal = path / "latent_traversal.npz"
    return RunRecord(
        robot=robot,
        method=method,
        tau=tau,
        seed=seed,
        path=path,
        config=config,
        placement=placement,
        metrics=metrics,
        curves=curves,
        theta=theta,
        traversal_path=traversal if traversal.exists() else None,
    )


def load_runs(out: str | Path, skipped: list[tuple[Path, str]] | None = None) -> list[RunRecord]:
    """Every finished run (one with a ``done`` file) at or below ``out``, sorted by folder:
    ``out`` is an experiment folder, one run folder or any folder in between
    (`layout.run_folders`).

    Unfinished runs are ignored. A finished run whose files cannot be read is skipped with a
    `RuntimeWarning` naming it, so one damaged folder does not hide a whole grid; each is
    also appended to ``skipped`` as ``(folder, reason)`` when a list is given (the report
    lists them).
    """
    records = []
    for path in finished_runs(out):
        try:
            records.append(load_run(path))
        except (OSError, ValueError) as e:
            warnings.warn(f"skipping run {path}: {e}", RuntimeWarning, stacklevel=2)
            if skipped is not None:
                skipped.append((path, str(e)))
    return records
