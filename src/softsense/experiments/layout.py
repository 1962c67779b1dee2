"""On-disk layout of an experiment: one folder per run, written so a report can be made from the
folders alone (no model needs to be reloaded) and a finished run is never redone.

``OUT/runs/<robot>/<method>/tau<budget>/seed<seed>/`` holds

=========================  ==============================================================
``config.json``            the `RunConfig` of the run (everything needed to reproduce it)
``placement.json``         the `Placement` the method chose (indices into the candidates)
``curves.json``            per epoch: ``train_loss``, ``train_error``, ``val_error``
                           (floats) and ``phase`` (0 warm-up, 1 sparsify, 2 fine-tune /
                           fixed placement); no test error: the test split is read once,
                           after training (``experiments.train``)
``theta.npy``              (epochs, N) float32 selection probabilities (learned method only)
``latent_traversal.npz``   ``positions`` (latent_dim, steps, N_t, d) decoded target particle
                           positions in m (placed at the rest pose's centre) for one-hot
                           latents scaled by ``values`` (steps,); ``velocities`` likewise
                           (m/s, relative to the centre of mass); ``rest`` (N_t, d)
``metrics.json``           see `METRIC_KEYS`
``model.pt``, ``model.json``  the network of the best-validation epoch (state dict, its
                           fixed placement included: the selection layer's mask and flag)
                           and its constructor arguments; `load_run_model` rebuilds it
``normalization.npz``      ``reading_mean``/``reading_std`` (2 d,), ``target_mean``/
                           ``target_std`` (2 d,), ``rest_scaled`` (N, d): what turns raw
                           readings into the network's input and its output into m and m/s
``checkpoint.pt``          training state while the run is unfinished (deleted when done)
``done``                   written last: the run is complete
=========================  ==============================================================

Errors are mean squared errors of the *normalised* targets (positions relative to the centre
of mass and velocities relative to its velocity, each channel standardised with training-split
statistics), i.e. the L2 part of the training loss; ``*_rmse_mm`` give the position error in
millimetres for readability.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
from pathlib import Path

#: Keys of ``metrics.json``.
METRIC_KEYS = {
    "test_error_at_best_val": "headline: test error of the network of the epoch with the "
    "lowest validation error (the test split is read once, after training)",
    "best_val_error": "lowest validation error",
    "best_epoch": "epoch (0-based) of the lowest validation error",
    "train_error": "training error at the best-validation epoch",
    "final_test_error": "test error of the last epoch's network",
    "model_epoch": "epoch of the network in model.pt (the best-validation one) that the "
    "task's pictures, predictions and contributions use",
    "test_position_rmse_mm": "RMS position error (mm) on the test split at the best epoch",
    "test_velocity_rmse_mm_s": "RMS velocity error (mm/s) on the test split at the best epoch",
    "test_position_error": "test error (normalised MSE) of the position channels alone",
    "test_velocity_error": "test error (normalised MSE) of the velocity channels alone",
    "test_body_position_rmse_mm": "RMS position error (mm) after the best rigid rotation of "
    "each test frame (body frame: strain cannot see a rigid rotation)",
    "references": "predictors that are not networks, on the same splits and error: mean, "
    "nn1_tau, nn1_all, ridge_tau -> {test_error, val_error, sensors, ...} "
    "(see experiments.references)",
    "contributions": "(tau,) test error with sensor k of the placement switched off",
    "robustness": "Table IV: test error with the tau sensors' readings corrupted at evaluation "
    "time: noise_1, noise_5, noise_10 (Gaussian read noise of 1, 5, 10 % of each sensor's own "
    "training std, mean of 3 seeded draws), dropout_mean, dropout_worst (one sensor read as its "
    "training mean, over the tau sensors or a fixed 20 of them), bias_10 (+10 % of each "
    "sensor's std) (see experiments.robustness)",
    "split_unit": "what the splits keep apart: restart (motion, disjoint restarts), trajectory "
    "(a motion store with too few restarts: a test rollout can be one optimiser step from a "
    "training rollout of its restart) or item (grasps, each its own simulation)",
    "split_val": "the validation split's restarts (split_unit restart) or item indices, sorted",
    "split_test": "the test split's restarts (split_unit restart) or item indices, sorted",
    "split_train_size": "training restarts (or items) used (train_restarts, else all drawn)",
    "epochs": "number of epochs trained",
    "wall_s": "wall-clock seconds of the run",
    "code_commit": "git commit of the softsense source that finished the run (None outside a "
    "git checkout)",
}
# ``contributions`` (Fig. 4 of the paper): for each selected sensor k (in placement order), the
# test error of the trained model when sensor k alone is removed from the placement ("all but
# one sensor on"); higher = that sensor matters more.

FILES = (
    "config.json",
    "placement.json",
    "curves.json",
    "metrics.json",
)


def run_dir(out: str | Path, robot: str, method: str, budget: int, seed: int) -> Path:
    """The folder of one run."""
    return Path(out) / "runs" / robot / method / f"tau{budget}" / f"seed{seed}"


def is_done(path: str | Path) -> bool:
    return (Path(path) / "done").exists()


_TAU, _SEED = re.compile(r"tau-?\d+"), re.compile(r"seed-?\d+")


def is_run_folder(path: str | Path) -> bool:
    """Whether ``path`` is named like a run folder: ``.../<robot>/<method>/tau<t>/seed<s>``."""
    path = Path(os.path.abspath(path))
    return (
        _SEED.fullmatch(path.name) is not None
        and _TAU.fullmatch(path.parent.name) is not None
        and len(path.parents) >= 4
    )


def run_folders(root: str | Path) -> list[Path]:
    """Every run folder (finished or not) at or below ``root``, sorted: ``root`` may be an
    experiment folder (``OUT``, holding ``runs/``), one run folder, or any folder in between
    (``OUT/runs``, ``OUT/runs/<robot>``, ...). Zarr stores are not searched."""
    root = Path(root)
    if (root / "runs").is_dir():
        return sorted(p for p in (root / "runs").glob("*/*/tau*/seed*") if p.is_dir())
    if is_run_folder(root):
        return [root] if root.is_dir() else []
    found = []
    for folder, subdirs, files in os.walk(root):
        here = Path(folder)
        if "zarr.json" in files or ".zgroup" in files:
            subdirs.clear()  # a data store: nothing of ours inside
            continue
        if here != root and is_run_folder(here):
            found.append(here)
            subdirs.clear()  # a run folder holds no runs
    return sorted(found)


def finished_runs(out: str | Path) -> list[Path]:
    """Every finished run folder (one with a ``done`` file) at or below ``out`` (see
    `run_folders`), sorted."""
    return [p for p in run_folders(out) if is_done(p)]


def write_json(path: Path, data: object) -> None:
    """Write JSON atomically (temporary file, then rename), so a kill never leaves half a file."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    tmp.replace(path)


def load_problem(err: BaseException) -> str:
    """What is wrong with a file that ``torch.load(..., weights_only=True)`` (or `numpy.load`)
    raised ``err`` for, as the end of one sentence about the file: ``"is refused: ..."`` when
    its pickle asks for a global (code or an object beyond tensors and containers: nothing of
    it ran), else ``"is unreadable (...)"`` with the first sentence of the error."""
    text = str(err)
    asked = re.search(r"Unsupported global: GLOBAL (\S+)", text)
    if asked:
        return (
            f"is refused: its pickle asks for {asked[1]} (only tensors, numbers, strings, "
            "lists and dicts are loaded; nothing of it ran)"
        )
    inner = re.search(r"WeightsUnpickler error:\s*(.+)", text)
    detail = inner[1] if inner else next((ln for ln in text.splitlines() if ln.strip()), "")
    detail = detail.strip().split(". ")[0].rstrip(".")
    return f"is unreadable ({type(err).__name__}{': ' + detail if detail else ''})"


def read_json(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def code_commit() -> str | None:
    """The git commit of the softsense source that runs this, or None (not a git checkout, or
    no git): what a run records in ``metrics.json`` as ``code_commit`` and an archive in
    ``grid.json``, so a table can say which code trained its runs."""
    try:
        done = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = done.stdout.strip()
    return commit if done.returncode == 0 and len(commit) == 40 else None
