"""Tensor helpers the tasks share (imports torch: the task methods import it when they run).

Every candidate is a point ``[strain (d), strain rate (d), rest position (d)]``: readings
normalised per channel with training-split statistics, rest positions centred and scaled to
unit RMS radius.
"""

from __future__ import annotations

import numpy as np
import torch


def scaled_rest(rest: np.ndarray) -> np.ndarray:
    """(N, d) rest positions centred and scaled to unit RMS radius (the network's input)."""
    centred = rest - rest.mean(axis=0)
    return (centred / np.sqrt((centred**2).sum(axis=1).mean())).astype(np.float32)


def with_rest(readings: torch.Tensor, rest_scaled: np.ndarray) -> torch.Tensor:
    """(..., N, 2 d) readings -> (..., N, 3 d) points with each candidate's scaled rest position."""
    r = torch.from_numpy(rest_scaled)
    return torch.cat([readings, r.expand(*readings.shape[:-1], r.shape[-1])], dim=-1)


def load_splits(dataset_cls, cfg) -> dict:
    """train/val/test datasets of ``cfg.data``, split by trajectory with ``cfg.split_seed``."""
    train = dataset_cls(cfg.data, "train", seed=cfg.split_seed)
    return {"train": train} | {
        name: dataset_cls(cfg.data, name, splits=train.splits) for name in ("val", "test")
    }


def every_kth_frame(sequences: torch.Tensor, stride: int) -> torch.Tensor:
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


def batched(fn, x: torch.Tensor, batch: int) -> torch.Tensor:
    """``fn`` over ``x`` in slices of ``batch`` along the first axis, concatenated."""
    return torch.cat([fn(x[i : i + batch]) for i in range(0, len(x), batch)])
