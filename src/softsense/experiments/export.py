"""Deployment: the observer of a finished run as it runs on the robot, and its ONNX export.

A trained proprioception model reads **only the tau placed sensors**. `DeployedObserver`
(`softsense.models.observer`; `load_observer` builds it from a run folder through the one
loader, `softsense.experiments.run_model.load_run_model`) wraps the run's `ProprioceptionVAE`
with everything that turns raw sensor readings into a body state in SI units, so nothing
outside the exported graph has to know the training statistics:

    raw readings (B, tau, 2 d)                           strain (1), strain rate (1/s)
      -> (x - reading_mean) / reading_std                 per channel, training-split stats
      -> append the sensors' scaled rest positions        (B, tau, 3 d) PSFE points
      -> ProprioceptionVAE.deploy / observe               latent mean, decoder
      -> y * target_std + target_mean                     (B, N_t, 2 d): m, then m/s

The sensors come in the placement's order (ascending candidate index, ``placement.json``
``indices``). The state output holds, per target particle, its position relative to the centre
of mass (m) and then its velocity relative to the centre of mass's velocity (m/s).

`export_onnx` writes ``observer.onnx`` (dynamic batch axis, normalisation baked in), a copy of
``placement.json`` and ``observer.json`` describing the inputs and outputs. It needs the
``export`` extra: ``pip install 'softsense[export]'`` (onnx, onnxruntime, onnxscript).
"""

from __future__ import annotations

import logging
import shutil
import warnings
from pathlib import Path

import numpy as np
import torch

from ..models.observer import OUTPUTS, DeployedObserver
from ..placement import Placement
from .layout import read_json, write_json
from .run_model import REQUIRED_FILES, RunFolderError, check_run, load_run_model
from .validation import check_output_folder

__all__ = [
    "EXPORTERS",
    "FORMATS",
    "OUTPUTS",
    "REQUIRED_FILES",
    "DeployedObserver",
    "RunFolderError",
    "check_run",
    "describe",
    "export",
    "export_onnx",
    "load_observer",
]

#: Export formats `export` understands.
FORMATS = ("onnx",)
#: ONNX exporters `export_onnx` can use; ``auto`` tries ``dynamo`` and falls back to ``legacy``.
EXPORTERS = ("auto", "dynamo", "legacy")

_AXES = "xyz"


def reading_channel_names(dim: int) -> list[str]:
    """The ``2 d`` channels of one sensor: ``strain_xx, strain_yy, [strain_zz,] rate_xx, ...``
    (the storage order of `softsense.sensing.channel_names`)."""
    axes = _AXES[:dim]
    return [f"strain_{a}{a}" for a in axes] + [f"rate_{a}{a}" for a in axes]


def state_channel_names(dim: int) -> list[str]:
    """The ``2 d`` channels of one target particle's state: ``x, y, [z,] vx, vy, [vz]``."""
    axes = _AXES[:dim]
    return list(axes) + [f"v{a}" for a in axes]


def load_observer(run_dir: str | Path, outputs: tuple[str, ...] = ("state",)) -> DeployedObserver:
    """The `DeployedObserver` of a finished run folder (``model.pt``, ``model.json``,
    ``placement.json``, ``normalization.npz``; see `layout`), in eval mode on the CPU: the
    network of `softsense.experiments.run_model.load_run_model` (placement checked and
    applied) with its normalisation.

    Raises `RunFolderError` (a ``ValueError``) naming the problem: the folder is missing, the
    run is not finished (no ``done`` file), a file is missing, or the files disagree.
    """
    return load_run_model(run_dir).observer(outputs)


def _require(names: tuple[str, ...]) -> None:
    """ImportError naming the missing packages of the ``export`` extra."""
    missing = []
    for name in names:
        try:
            __import__(name)
        except ImportError:
            missing.append(name)
    if missing:
        raise ImportError(
            f"ONNX export needs {', '.join(missing)}: pip install 'softsense[export]'"
        )


def _torch_export(observer: DeployedObserver, example: torch.Tensor, path: Path, how: str) -> None:
    """``torch.onnx.export`` with ``how`` = ``dynamo`` or ``legacy``; batch axis dynamic."""
    names = list(observer.outputs)
    # "torchvision is not installed. Skipping torchvision::nms" etc.: not ours to act on.
    registration = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = registration.level
    registration.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            # Deprecation chatter of torch internals, and the legacy exporter's notice.
            warnings.simplefilter("ignore")
            # The two exporters take the same model, input and names; they differ in how
            # the batch axis is declared (and the legacy one needs an opset).
            if how == "dynamo":
                options = {
                    "dynamic_shapes": ({0: torch.export.Dim("batch", min=1)},),
                    "external_data": False,  # one self-contained file
                    "verbose": False,
                }
            else:
                options = {
                    "dynamic_axes": {n: {0: "batch"} for n in ["readings", *names]},
                    "opset_version": 17,
                }
            torch.onnx.export(
                observer,
                (example,),
                str(path),
                input_names=["readings"],
                output_names=names,
                dynamo=how == "dynamo",
                **options,
            )
    finally:
        registration.setLevel(level)


def _verify(observer: DeployedObserver, path: Path, example: torch.Tensor) -> float:
    """Max |ONNX Runtime - PyTorch| over every output on ``example``."""
    import onnxruntime as ort

    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(None, {"readings": example.numpy()})
    with torch.no_grad():
        want = observer(example)
    want = [want] if isinstance(want, torch.Tensor) else list(want)
    return max(float(np.abs(g - w.numpy()).max()) for g, w in zip(got, want))


def export_onnx(
    run_dir: str | Path,
    out_dir: str | Path,
    outputs: tuple[str, ...] = OUTPUTS,
    exporter: str = "auto",
    verify: bool = True,
) -> dict:
    """Export the deployed observer of a finished run to ONNX.

    Writes ``out_dir/observer.onnx`` (input ``readings`` (batch, tau, 2 d) float32; outputs
    ``state`` (batch, N_t, 2 d) [m, m/s] and ``latent`` (batch, latent); dynamic batch axis;
    normalisation included), ``out_dir/placement.json`` (a copy of the run's) and
    ``out_dir/observer.json`` (the description this function returns).

    Args:
        run_dir: a finished run folder (see `layout`).
        out_dir: where to write (created).
        outputs: the graph's outputs, a subset of `OUTPUTS`.
        exporter: ``dynamo`` (``torch.onnx.export(..., dynamo=True)``, needs onnxscript),
            ``legacy`` (the TorchScript exporter, deprecated in torch >= 2.9) or ``auto``:
            dynamo, falling back to legacy with a warning if it fails.
        verify: run the exported graph in ONNX Runtime on a batch of synthetic readings and
            raise ``RuntimeError`` if it differs from PyTorch by more than 1e-4 times the
            outputs' largest magnitude (at least 1); the difference goes into ``observer.json``.
    """
    if exporter not in EXPORTERS:
        raise ValueError(f"exporter must be one of {EXPORTERS}, got {exporter!r}")
    run = check_run(run_dir)
    out = check_output_folder(out_dir, "export folder (--out)")
    observer = load_observer(run, outputs)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(
            f"export folder (--out) {out} cannot be created: {e.strerror or e}"
        ) from None
    onnx_path = out / "observer.onnx"
    tau, d = observer.budget, observer.dim
    # Readings spread like the training data; batch 3 so the tracer keeps the batch symbolic.
    g = torch.Generator().manual_seed(0)
    example = observer.reading_mean + observer.reading_std * torch.randn(3, tau, 2 * d, generator=g)
    _require(
        ("onnx",)
        + (("onnxscript",) if exporter != "legacy" else ())
        + (("onnxruntime",) if verify else ())
    )
    used = "legacy" if exporter == "legacy" else "dynamo"
    try:
        _torch_export(observer, example, onnx_path, used)
    except Exception as e:
        if exporter != "auto":
            raise
        warnings.warn(
            f"dynamo ONNX export failed ({type(e).__name__}: {e}); using the legacy exporter",
            stacklevel=2,
        )
        used = "legacy"
        _torch_export(observer, example, onnx_path, used)
    max_diff = None
    if verify:
        max_diff = _verify(observer, onnx_path, example)
        with torch.no_grad():
            scale = max(float(torch.as_tensor(o).abs().max()) for o in _as_list(observer(example)))
        if not max_diff <= 1e-4 * max(scale, 1.0):
            raise RuntimeError(
                f"ONNX Runtime and PyTorch disagree by {max_diff:.3g} on {onnx_path} "
                f"(outputs of scale {scale:.3g})"
            )
    shutil.copyfile(run / "placement.json", out / "placement.json")
    description = describe(run, observer)
    description["exporter"] = used
    description["files"] = {"model": onnx_path.name, "placement": "placement.json"}
    description["verification"] = {
        "max_abs_difference_onnxruntime_vs_torch": max_diff,
        "batch": int(example.shape[0]),
    }
    write_json(out / "observer.json", description)
    return description


def _as_list(x) -> list[torch.Tensor]:
    return [x] if isinstance(x, torch.Tensor) else list(x)


def describe(run_dir: str | Path, observer: DeployedObserver) -> dict:
    """The JSON description of an observer's inputs and outputs (``observer.json``)."""
    run = Path(run_dir)
    placement = Placement.load(run / "placement.json")
    config = read_json(run / "config.json") if (run / "config.json").exists() else {}
    d, tau = observer.dim, observer.budget
    io_outputs = []
    if "state" in observer.outputs:
        io_outputs.append(
            {
                "name": "state",
                "shape": ["batch", observer.num_targets, 2 * d],
                "dtype": "float32",
                "channels": state_channel_names(d),
                "units": ["m"] * d + ["m/s"] * d,
                "description": "per target particle: position relative to the centre of mass "
                "(m), then velocity relative to the centre of mass's velocity (m/s)",
            }
        )
    if "latent" in observer.outputs:
        io_outputs.append(
            {
                "name": "latent",
                "shape": ["batch", observer.latent],
                "dtype": "float32",
                "units": "dimensionless",
                "description": "mean of the VAE's latent Gaussian (the control observer's state)",
            }
        )
    return {
        "format": "onnx",
        "robot": placement.robot or config.get("robot", ""),
        "method": config.get("method", placement.strategy),
        "budget": tau,
        "seed": config.get("seed"),
        "dim": d,
        "inputs": [
            {
                "name": "readings",
                "shape": ["batch", tau, 2 * d],
                "dtype": "float32",
                "channels": reading_channel_names(d),
                "units": ["1"] * d + ["1/s"] * d,
                "description": "raw readings of the placed sensors, one row per sensor in the "
                "order of sensor_indices: diagonal Green strain, then its time derivative. "
                "Normalisation happens inside the graph.",
                "sensor_indices": list(observer.indices),
                "sensor_rest_positions_m": placement.rest_positions,
            }
        ],
        "outputs": io_outputs,
    }


def export(run_dir: str | Path, format: str = "onnx", out_dir: str | Path | None = None) -> dict:
    """Export a finished run in ``format`` (one of `FORMATS`) to ``out_dir`` (default:
    ``run_dir/export``); returns the written description."""
    if format not in FORMATS:
        raise ValueError(f"unsupported export format {format!r}; supported: {', '.join(FORMATS)}")
    out = Path(out_dir) if out_dir is not None else Path(run_dir) / "export"
    return export_onnx(run_dir, out)
