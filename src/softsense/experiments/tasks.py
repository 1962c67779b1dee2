"""The learning tasks an experiment run can train: each loads its split data, builds its model
and says how to score it. `train.train_run` is the same loop for all of them.

- ``proprioception`` (motion stores): frames, `ProprioceptionVAE`, error = MSE of the
  normalised body state (see `layout`).
- ``grasp-shape`` (grasp stores): sequences of T frames, `TactileLSTM` with 4 outputs,
  cross-entropy; error = classification error rate (fraction of test grasps misclassified).
- ``grasp-stiffness``: the same with one output, log10 E standardised with training-split
  statistics; error = MSE of the standardised log10 E (1.0 = predicting the mean).

Every candidate is a point ``[strain (d), strain rate (d), rest position (d)]``: readings
normalised per channel with training-split statistics, rest positions centred and scaled to
unit RMS radius.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..data.torch_datasets import FrameDataset, Normalizer, SequenceDataset
from ..models import ProprioceptionVAE, TactileLSTM, proprioception_loss
from .config import RunConfig
from .layout import write_json

TASKS = ("proprioception", "grasp-shape", "grasp-stiffness")
TRAVERSAL_VALUES = np.linspace(-1.0, 1.0, 5)  # the paper's Fig. 4 range of latent activations


@dataclass
class TaskData:
    """Split tensors of a task.

    ``points[s]``: (F, N, 3 d) frames (proprioception) or (S, T, N, 3 d) sequences (grasps);
    ``targets[s]``: (F, N, 2 d) normalised body state, (S,) int64 classes or (S,) float32
    standardised log10 E; ``readings_train``: (frames, N, 2 d) normalised training readings
    (what the non-learned placement strategies look at); ``rest`` (N, d) metres;
    ``rest_scaled`` (N, d) the network's rest-position input; ``info``: task specifics
    (normalisers, label statistics)."""

    points: dict[str, torch.Tensor]
    targets: dict[str, torch.Tensor]
    readings_train: np.ndarray
    rest: np.ndarray
    rest_scaled: np.ndarray
    dim: int
    reading_norm: Normalizer
    info: dict = field(default_factory=dict)

    @property
    def num_candidates(self) -> int:
        return self.points["train"].shape[-2]


def _scaled_rest(rest: np.ndarray) -> np.ndarray:
    centred = rest - rest.mean(axis=0)
    return (centred / np.sqrt((centred**2).sum(axis=1).mean())).astype(np.float32)


def _with_rest(readings: torch.Tensor, rest_scaled: np.ndarray) -> torch.Tensor:
    r = torch.from_numpy(rest_scaled)
    return torch.cat([readings, r.expand(*readings.shape[:-1], r.shape[-1])], dim=-1)


def _load_splits(dataset_cls, cfg: RunConfig) -> dict:
    """train/val/test datasets of ``cfg.data``, split by trajectory with ``cfg.split_seed``."""
    train = dataset_cls(cfg.data, "train", seed=cfg.split_seed)
    return {"train": train} | {
        name: dataset_cls(cfg.data, name, splits=train.splits) for name in ("val", "test")
    }


def _every_kth_frame(sequences: torch.Tensor, stride: int) -> torch.Tensor:
    """(S, T, ...) -> (S, ceil(T / stride), ...): every ``stride``-th frame, counted back from
    the last one (the grasp's final state is always kept); no copy for stride 1."""
    if stride == 1:
        return sequences
    frames = sequences.shape[1]
    return sequences[:, torch.arange((frames - 1) % stride, frames, stride)]


def per_sensor_scaled(sequences: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``RunConfig.reading_scale = "sensor"``: every split's (S, T, N, c) readings with each
    candidate's channels standardised by that candidate's mean and std over the *training*
    split's grasps and frames (``sequences["train"]``); a candidate whose channel never
    changes keeps std 1e-6 rather than dividing by zero."""
    train = sequences["train"]
    mean = train.mean(dim=(0, 1), keepdim=True)
    std = train.std(dim=(0, 1), keepdim=True).clamp_min(1e-6)
    return {k: (v - mean) / std for k, v in sequences.items()}


def _batched(fn, x: torch.Tensor, batch: int) -> torch.Tensor:
    return torch.cat([fn(x[i : i + batch]) for i in range(0, len(x), batch)])


class ProprioceptionTask:
    name = "proprioception"

    def load(self, cfg: RunConfig) -> TaskData:
        splits = _load_splits(FrameDataset, cfg)
        train = splits["train"]
        rest = train.rest_positions.astype(np.float32)
        scaled = _scaled_rest(rest)
        d = rest.shape[1]
        return TaskData(
            {k: _with_rest(ds.readings, scaled) for k, ds in splits.items()},
            {k: ds.targets for k, ds in splits.items()},
            train.readings.numpy(),
            rest,
            scaled,
            d,
            train.reading_norm,
            {
                "target_norm": train.target_norm,
                "position_std": np.asarray(train.target_norm.std[:d], np.float64),
            },
        )

    def build(self, cfg: RunConfig, data: TaskData, init_logit: float) -> nn.Module:
        return ProprioceptionVAE(
            data.num_candidates,
            data.targets["train"].shape[1],
            data.dim,
            latent=cfg.latent,
            estimator=cfg.estimator,
            init_logit=init_logit,
        )

    def loss(self, cfg: RunConfig):
        def loss(model, batch):
            return proprioception_loss(model, batch[0], batch[1], cfg.w_r)[0]

        return loss

    def error(self, model, points, targets, mask=None) -> float:
        """Mean squared error of the normalised body state, eval mode."""
        model.eval()
        with torch.no_grad():
            recon = _batched(lambda x: model(x, mask)[0], points, 256)
        return float(((recon - targets) ** 2).mean())

    def score(self, model, points, targets, mask=None) -> float:
        """What greedy rounding minimises: the error itself (a smooth MSE)."""
        return self.error(model, points, targets, mask)

    def finish(self, model, data: TaskData, folder: Path) -> dict:
        """Task metrics of the final network, and its task files."""
        model.eval()
        d = data.dim
        with torch.no_grad():
            recon = model(data.points["test"])[0]
        err = (recon - data.targets["test"])[..., :d].numpy() * data.info["position_std"]
        np.savez(folder / "latent_traversal.npz", **latent_traversal(model, data))
        norm = data.info["target_norm"]
        np.savez(
            folder / "normalization.npz",
            reading_mean=data.reading_norm.mean,
            reading_std=data.reading_norm.std,
            target_mean=norm.mean,
            target_std=norm.std,
            rest_scaled=data.rest_scaled,
        )
        write_json(
            folder / "model.json",
            {
                "task": self.name,
                "num_candidates": data.num_candidates,
                "num_targets": int(model.num_targets),
                "dim": d,
                "latent": int(model.latent),
            },
        )
        return {"test_position_rmse_mm": float(np.sqrt((err**2).mean()) * 1000.0)}


def latent_traversal(model, data: TaskData) -> dict[str, np.ndarray]:
    """Decode one-hot latents scaled by `TRAVERSAL_VALUES`: ``positions`` (latent, steps, N_t, d)
    in metres -- the decoded positions relative to the centre of mass, placed at the rest
    pose's centre (the mean of the candidates' rest positions, which are a uniform sample of
    equal-mass particles) so they overlay ``rest`` (N_t, d) --, ``velocities`` relative to the
    centre of mass's velocity in m/s, and ``values``."""
    model.eval()
    d = data.dim
    eye = torch.eye(model.latent)
    z = (eye[:, None, :] * torch.from_numpy(TRAVERSAL_VALUES).float()[None, :, None]).reshape(
        -1, model.latent
    )
    with torch.no_grad():
        out = model.decode(z).numpy()
    norm = data.info["target_norm"]
    state = norm.inverse(out).reshape(model.latent, len(TRAVERSAL_VALUES), -1, 2 * d)
    return {
        "positions": (state[..., :d] + data.rest.mean(axis=0)).astype(np.float32),
        "velocities": state[..., d:].astype(np.float32),
        "values": TRAVERSAL_VALUES,
        "rest": data.rest,
    }


class TactileTask:
    """Shape classification or stiffness regression from grasp sequences."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.classify = name == "grasp-shape"

    def load(self, cfg: RunConfig) -> TaskData:
        splits = _load_splits(SequenceDataset, cfg)
        train = splits["train"]
        rest = train.rest_positions.astype(np.float32)
        scaled = _scaled_rest(rest)
        info: dict = {}
        targets = {k: ds.labels for k, ds in splits.items()}
        if not self.classify:  # standardise log10 E with training statistics
            mean, std = float(train.labels.mean()), float(train.labels.std().clamp_min(1e-6))
            targets = {k: (v - mean) / std for k, v in targets.items()}
            info = {"label_mean": mean, "label_std": std}
        frames = {k: _every_kth_frame(ds.readings, cfg.frame_stride) for k, ds in splits.items()}
        readings = frames["train"].numpy()  # per-channel scaled: what placement strategies see
        if cfg.reading_scale == "sensor":
            frames = per_sensor_scaled(frames)
        return TaskData(
            {k: _with_rest(r, scaled) for k, r in frames.items()},
            targets,
            readings.reshape(-1, *readings.shape[2:]),
            rest,
            scaled,
            rest.shape[1],
            train.reading_norm,
            info,
        )

    def build(self, cfg: RunConfig, data: TaskData, init_logit: float) -> nn.Module:
        return TactileLSTM(
            data.num_candidates,
            data.dim,
            outputs=4 if self.classify else 1,
            estimator=cfg.estimator,
            init_logit=init_logit,
        )

    def loss(self, cfg: RunConfig):
        def loss(model, batch):
            out = model(batch[0])
            if self.classify:
                return F.cross_entropy(out, batch[1])
            return torch.mean((out - batch[1]) ** 2)

        return loss

    def _predict(self, model, points, mask=None) -> torch.Tensor:
        model.eval()
        with torch.no_grad():
            return _batched(lambda x: model(x, mask), points, 16)

    def error(self, model, points, targets, mask=None) -> float:
        """Classification error rate, or MSE of the standardised log10 E."""
        out = self._predict(model, points, mask)
        if self.classify:
            return float((out.argmax(dim=-1) != targets).float().mean())
        return float(((out - targets) ** 2).mean())

    def score(self, model, points, targets, mask=None) -> float:
        """What greedy rounding minimises: the task loss (cross-entropy or MSE) in eval mode --
        an error *rate* on a few dozen grasps ties between most candidates."""
        out = self._predict(model, points, mask)
        if self.classify:
            return float(F.cross_entropy(out, targets))
        return float(((out - targets) ** 2).mean())

    def finish(self, model, data: TaskData, folder: Path) -> dict:
        write_json(
            folder / "model.json",
            {
                "task": self.name,
                "num_candidates": data.num_candidates,
                "dim": data.dim,
                "outputs": int(model.outputs),
            },
        )
        out = self._predict(model, data.points["test"])
        truth = data.targets["test"]
        if self.classify:
            pred = out.argmax(dim=-1)
            confusion = np.zeros((4, 4), np.int64)
            np.add.at(confusion, (truth.numpy(), pred.numpy()), 1)
            np.savez(folder / "predictions.npz", truth=truth.numpy(), predicted=pred.numpy())
            return {"confusion": confusion.tolist()}
        mean, std = data.info["label_mean"], data.info["label_std"]
        np.savez(
            folder / "predictions.npz",
            truth_log10_E=truth.numpy() * std + mean,
            predicted_log10_E=out.numpy() * std + mean,
        )
        rmse = float(torch.sqrt(((out - truth) ** 2).mean()) * std)
        return {"test_log10_E_rmse": rmse}


def make_task(name: str):
    if name == "proprioception":
        return ProprioceptionTask()
    if name in ("grasp-shape", "grasp-stiffness"):
        return TactileTask(name)
    raise ValueError(f"unknown task {name!r}; choose one of {', '.join(TASKS)}")
