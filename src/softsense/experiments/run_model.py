"""The network of a finished run, as the run left it: `load_run_model` is the one loader.

A run folder (see `layout`) keeps its best-validation network in ``model.pt`` (a state dict)
with its constructor arguments in ``model.json``, the placement in ``placement.json`` and the
statistics that turn raw readings into the network's input, and its output into SI units, in
``normalization.npz``. Rebuilding the network by hand from those files is easy to get subtly
wrong (a network that selects ``round(theta)`` instead of its placement answered 1.12 instead
of 0.351 on elephant2d), so every consumer -- the ONNX export, closed-loop control, tests --
loads a run through `load_run_model`, which checks that the files agree and returns a
`RunModel`::

    run = load_run_model("out/runs/elephant2d/learned/tau5/seed0")
    run.placement.indices                    # the tau sensors, ascending candidate index
    state = run.predict(readings)            # (frames, tau or N, 2 d) raw -> (frames, N_t, 2 d)

Only runs of an exportable task (proprioception: `LearningTask.exportable`) can be loaded so
far: the other tasks do not save their readings' normalisation.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..data.torch_datasets import Normalizer
from ..models import DeployedObserver, ProprioceptionVAE, drawing_from, seeded
from ..placement import Placement
from ..text import one_line
from .layout import is_done, load_problem, read_json
from .tasks import DEFAULT_TASK, TASKS

__all__ = ["REQUIRED_FILES", "RunFolderError", "RunModel", "check_run", "load_run_model"]

#: Files of a finished run its network is loaded from (see `layout`).
REQUIRED_FILES = ("model.pt", "model.json", "placement.json", "normalization.npz")
#: Arrays of ``normalization.npz`` the loader needs.
NORMALIZATION_KEYS = ("reading_mean", "reading_std", "target_mean", "target_std", "rest_scaled")
#: Frames per forward pass of `RunModel.predict` (bounds its memory, not its result).
PREDICT_BATCH = 4096


class RunFolderError(ValueError):
    """A run folder whose network cannot be loaded: missing, unfinished, lacking a file, with
    a file that cannot be read (truncated, not what it should be, a pickle asking for code),
    or with files that disagree."""


def read_file(file: Path, read):
    """``read(file)``, or `RunFolderError` naming ``file`` when it cannot be read."""
    try:
        return read(file)
    except RunFolderError:
        raise
    except Exception as e:  # truncated zip, bad JSON, refused pickle, ...
        why = load_problem(e)
        raise RunFolderError(
            f"{file} {why}; the run folder is damaged: train the run again (delete the folder "
            "and rerun softsense experiment)"
        ) from None


def _json_object(file: Path) -> dict:
    value = read_json(file)
    if not isinstance(value, dict):
        raise RunFolderError(f"{file} holds a {type(value).__name__}, not a JSON object")
    return value


def _npz_arrays(file: Path) -> dict[str, np.ndarray]:
    with np.load(file) as norm:  # allow_pickle stays False
        return {k: norm[k] for k in norm.files}


def _state_dict(file: Path) -> dict:
    # weights_only: a state dict is tensors (the selection's fixed flag too), nothing runs
    return torch.load(file, map_location="cpu", weights_only=True)


def check_run(run_dir: str | Path, files: tuple[str, ...] = REQUIRED_FILES) -> Path:
    """``run_dir`` as a Path, or `RunFolderError` saying why it is not a finished run with
    ``files``."""
    run = Path(run_dir)
    if not run.is_dir():
        raise RunFolderError(f"run folder {run} does not exist")
    if not is_done(run):
        raise RunFolderError(
            f"run not finished: {run} has no 'done' file (it is still training, was "
            "interrupted -- rerun it to resume --, or is not a run folder)"
        )
    missing = [f for f in files if not (run / f).exists()]
    if missing:
        raise RunFolderError(f"run folder {run} lacks {', '.join(missing)}")
    return run


@dataclass
class RunModel:
    """The network of a finished proprioception run with its placement and normalisation.

    Attributes:
        folder: the run folder.
        task: the run's task (``model.json``'s ``task``).
        network: the `ProprioceptionVAE` of ``model.pt`` in eval mode on the CPU, its selection
            layer fixed to ``placement`` (fed all N candidates it reads only those).
        placement: ``placement.json``; ``placement.indices`` (tau,) ascending.
        reading_norm: (2 d,) per-channel training-split statistics of the raw readings
            (strain, 1; strain rate, 1/s): ``reading_norm(x)`` is the network's input.
        target_norm: (2 d,) statistics of the targets: ``target_norm.inverse(y)`` turns the
            network's output into m (positions relative to the centre of mass) and m/s
            (velocities relative to its velocity).
        rest_scaled: (N, d) float32 candidates' rest positions as the network saw them
            (centred, unit RMS radius).
    """

    folder: Path
    task: str
    network: ProprioceptionVAE
    placement: Placement
    reading_norm: Normalizer
    target_norm: Normalizer
    rest_scaled: np.ndarray

    @property
    def indices(self) -> list[int]:
        """(tau,) the placed sensors' candidate indices, ascending."""
        return list(self.placement.indices)

    @property
    def num_candidates(self) -> int:
        """N, the candidates the network was trained on."""
        return int(self.rest_scaled.shape[0])

    def predict(self, readings) -> np.ndarray:
        """Raw readings -> body state in SI units, as the run scored its test split.

        Args:
            readings: (frames, N, 2 d) raw readings of *every* candidate (the masked network
                reads the placed ones), or (frames, tau, 2 d) of the placed sensors only, in
                ``placement.indices`` order (the deployed network); per sensor the diagonal
                Green strain (d, dimensionless) then its rate (d, 1/s). NumPy or CPU tensor.

        Returns:
            (frames, N_t, 2 d) float64: per target particle its position relative to the
            centre of mass (m), then its velocity relative to the centre of mass's (m/s).
        """
        x = np.asarray(readings)
        n, tau, c = self.num_candidates, len(self.indices), 2 * self.network.dim
        if x.ndim != 3 or x.shape[2] != c or x.shape[1] not in (n, tau):
            raise ValueError(
                f"readings must be (frames, {n}, {c}) for every candidate or (frames, {tau}, "
                f"{c}) for the placed sensors, got {x.shape}"
            )
        every = x.shape[1] == n  # tau == N (a full placement) reads the same either way
        rest = torch.from_numpy(self.rest_scaled if every else self.rest_scaled[self.indices])
        out = []
        self.network.eval()
        with torch.no_grad():
            for i in range(0, len(x), PREDICT_BATCH):
                part = torch.from_numpy(self.reading_norm(x[i : i + PREDICT_BATCH]))
                points = torch.cat([part, rest.expand(len(part), -1, -1)], dim=-1)
                if every:
                    out.append(self.network(points)[0])  # the masked network, as in training
                else:
                    out.append(self.network.deploy(points))  # the tau sensors' rows alone
        y = torch.cat(out).numpy() if out else np.zeros((0, self.network.num_targets, c))
        return self.target_norm.inverse(y.astype(np.float64))

    def observer(self, outputs: tuple[str, ...] = ("state",)) -> DeployedObserver:
        """The `DeployedObserver` of the run: raw readings of the tau sensors (B, tau, 2 d) ->
        ``outputs`` (state in m and m/s and/or the latent mean), normalisation inside."""
        return DeployedObserver(
            self.network,
            self.indices,
            self.reading_norm.mean,
            self.reading_norm.std,
            self.target_norm.mean,
            self.target_norm.std,
            self.rest_scaled[self.indices],
            outputs,
        )


def _network(run: Path, spec: dict) -> ProprioceptionVAE:
    """The network of ``model.json`` (``spec``) with the weights of ``model.pt``."""
    # model.json holds the constructor arguments plus metadata (``task``); an argument that
    # shaped the network and is not a parameter here would fail `load_state_dict` below.
    params = inspect.signature(ProprioceptionVAE).parameters
    try:
        # The initial weights are overwritten below; built from a private generator so that
        # loading a run neither reads nor advances the caller's global random stream.
        with drawing_from(seeded(0)):
            network = ProprioceptionVAE(**{k: v for k, v in spec.items() if k in params})
    except TypeError as e:
        raise RunFolderError(f"{run / 'model.json'}: bad constructor arguments ({e})") from None
    state = read_file(run / "model.pt", _state_dict)
    if not isinstance(state, dict):
        raise RunFolderError(f"{run / 'model.pt'} holds a {type(state).__name__}, not a state dict")
    try:
        # Restores the selection's fixed flag too (old files: inferred from fixed_mask).
        network.load_state_dict(state)
    except RuntimeError as e:
        raise RunFolderError(
            f"{run / 'model.pt'} does not match model.json: {one_line(e)}"
        ) from None
    return network.eval()


def load_run_model(run_folder: str | Path) -> RunModel:
    """The `RunModel` of a finished run folder: its network in eval mode on the CPU with the
    placement of ``placement.json`` applied, and the normalisation of ``normalization.npz``.

    Raises `RunFolderError` (a ``ValueError``, one line) naming the problem: the folder is
    missing, the run is not finished (no ``done`` file), a file is missing or unreadable, the
    run's task cannot be loaded, or the files disagree -- ``model.pt``'s fixed selection is
    not ``placement.json``'s indices, or the normalisation does not fit the network.
    """
    run = check_run(run_folder)
    spec = read_file(run / "model.json", _json_object)
    task = spec.get("task", DEFAULT_TASK)  # runs written before tasks existed lack it
    if not isinstance(task, str) or task not in TASKS or not TASKS[task].exportable:
        loadable = ", ".join(name for name, t in TASKS.items() if t.exportable)
        raise RunFolderError(
            f"{run} is a {task!r} run; only {loadable} runs can be loaded and exported so far"
        )
    network = _network(run, spec)
    placement = read_file(run / "placement.json", Placement.load)
    n = network.select.logits.numel()
    try:
        placement.validate(n)
    except ValueError as e:
        raise RunFolderError(f"{run / 'placement.json'}: {e}") from None
    chosen = network.select.selected().tolist() if network.select.fixed else None
    if chosen != placement.indices:
        held = f"selects {chosen}" if chosen is not None else "holds no fixed placement"
        raise RunFolderError(
            f"{run / 'placement.json'} indices {placement.indices} disagree with "
            f"{run / 'model.pt'}, whose network {held}"
        )
    stats = read_file(run / "normalization.npz", _npz_arrays)
    lacking = [k for k in NORMALIZATION_KEYS if k not in stats]
    if lacking:
        raise RunFolderError(f"{run / 'normalization.npz'} lacks {', '.join(lacking)}")
    if stats["rest_scaled"].shape[0] != n:
        raise RunFolderError(
            f"{run / 'normalization.npz'}: rest_scaled has {stats['rest_scaled'].shape[0]} "
            f"rows for {n} candidates"
        )
    return RunModel(
        run,
        task,
        network,
        placement,
        Normalizer(stats["reading_mean"], stats["reading_std"]),
        Normalizer(stats["target_mean"], stats["target_std"]),
        np.asarray(stats["rest_scaled"], np.float32),
    )
