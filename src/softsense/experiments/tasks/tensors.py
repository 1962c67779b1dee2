"""Tensor helpers the tasks share (imports torch: the task methods import it when they run).

Every candidate is a point ``[strain (d), strain rate (d), rest position (d)]``: readings
normalised per channel with training-split statistics, rest positions centred and scaled to
unit RMS radius (`scaled_rest`, `with_rest`: `softsense.sensing.normalize`, imported here for
the tasks' old import path).
"""

from __future__ import annotations

import torch

# The one copy lives in sensing (the learned strategy, a layer below, uses it too); the
# ``as`` names re-export them.
from ...sensing.normalize import scaled_rest as scaled_rest
from ...sensing.normalize import with_rest as with_rest


def split_seed(cfg) -> int:
    """The seed of a run's split: ``cfg.split_seed``, or the run's own seed when it is None
    (so every seed holds out other restarts; every method of one seed the same ones)."""
    return cfg.seed if cfg.split_seed is None else cfg.split_seed


def run_split(cfg):
    """The run's `softsense.data.torch_datasets.StoreSplit` of ``cfg.data``: by
    ``cfg.split_unit``, drawn with `split_seed`, the first ``cfg.train_restarts`` training
    restarts (0: all)."""
    from ...data.torch_datasets import split_store

    return split_store(cfg.data, split_seed(cfg), cfg.split_unit, cfg.train_restarts)


def load_splits(dataset_cls, cfg, split, names=("train", "val")) -> dict:
    """The datasets (``dataset_cls``: `FrameDataset` or `SequenceDataset`) of ``cfg.data``
    for the splits ``names`` of ``split`` (a `StoreSplit`); each is normalised with the
    statistics of ``split``'s training items. The test split is loaded on its own, by a
    task's ``load_test``, after training."""
    return {name: dataset_cls(cfg.data, name, splits=split.items) for name in names}


def every_kth_frame(sequences: torch.Tensor, stride: int) -> torch.Tensor:
    """(S, T, ...) -> (S, ceil(T / stride), ...): every ``stride``-th frame, counted back from
    the last one (the grasp's final state is always kept); no copy for stride 1."""
    if stride == 1:
        return sequences
    frames = sequences.shape[1]
    return sequences[:, torch.arange((frames - 1) % stride, frames, stride)]


def sensor_scale(train: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean, std), each (1, 1, N, c): every candidate's channel statistics over the training
    split's (S, T, N, c) grasps and frames; std floors at 1e-6 (a channel that never
    changes)."""
    mean = train.mean(dim=(0, 1), keepdim=True)
    return mean, train.std(dim=(0, 1), keepdim=True).clamp_min(1e-6)


def per_sensor_scaled(
    sequences: dict[str, torch.Tensor], scale: tuple[torch.Tensor, torch.Tensor] | None = None
) -> dict[str, torch.Tensor]:
    """``RunConfig.reading_scale = "sensor"``: every split's (S, T, N, c) readings with each
    candidate's channels standardised by that candidate's mean and std over the *training*
    split's grasps and frames (``scale``, or `sensor_scale` of ``sequences["train"]``); a
    candidate whose channel never changes keeps std 1e-6 rather than dividing by zero."""
    mean, std = scale if scale is not None else sensor_scale(sequences["train"])
    return {k: (v - mean) / std for k, v in sequences.items()}


def batched(fn, x: torch.Tensor, batch: int) -> torch.Tensor:
    """``fn`` over ``x`` in slices of ``batch`` along the first axis, concatenated."""
    return torch.cat([fn(x[i : i + batch]) for i in range(0, len(x), batch)])
