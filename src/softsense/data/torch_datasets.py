"""PyTorch datasets over stores, with splits by trajectory and training-split normalisation.

- `split_by_trajectory`: train/val/test item indices; one item is one trajectory (a rollout or
  a grasp), so no frames of one trajectory ever land in two splits. ``group`` (e.g. the motion
  store's ``restart``) keeps whole groups together for an even stricter split.
- `Normalizer`: per-channel mean/std computed from the training split only.
- `FrameDataset` (motion): one sample per frame -- sensor readings (N, 2d) and the targets
  (N, 2d): positions relative to the centre of mass and velocities relative to its velocity.
- `SequenceDataset` (grasp): one sample per simulation -- readings (T, N, 2d) and the label.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from .store import DatasetError, open_dataset

SPLITS = ("train", "val", "test")
#: Dataset kinds whose items are grasps (`softsense.data.grasp`): a sequence of T frames and a
#: label each, read by `SequenceDataset`; ``grasp-shape`` labels are classes (int64).
GRASP_KINDS = ("grasp-shape", "grasp-stiffness")


def split_by_trajectory(
    n_items: int,
    fractions: tuple[float, float, float] = (0.7, 0.15, 0.15),
    seed: int = 0,
    group: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Seeded split of item indices into train/val/test (sorted arrays).

    With ``group`` (n_items,), whole groups are assigned to one split each.
    """
    if len(fractions) != 3 or any(f < 0 for f in fractions) or not np.isclose(sum(fractions), 1):
        raise ValueError(
            f"fractions must be three non-negative numbers summing to 1, got {fractions}"
        )
    keys = np.arange(n_items) if group is None else np.asarray(group)
    units = np.unique(keys)
    if len(units) < 3:
        raise ValueError(f"need at least 3 trajectories (or groups) to split, got {len(units)}")
    perm = np.random.default_rng(seed).permutation(units)
    n_val = max(1, int(round(fractions[1] * len(units))))
    n_test = max(1, int(round(fractions[2] * len(units))))
    n_train = len(units) - n_val - n_test
    if n_train < 1:
        raise ValueError(f"{len(units)} trajectories are too few for a train split")
    parts = {
        "train": perm[:n_train],
        "val": perm[n_train : n_train + n_val],
        "test": perm[n_train + n_val :],
    }
    return {k: np.sort(np.nonzero(np.isin(keys, v))[0]) for k, v in parts.items()}


@dataclass
class Normalizer:
    """``(x - mean) / std`` per channel (last axis); std floors at 1e-12 for dead channels."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, values: np.ndarray) -> Normalizer:
        flat = values.reshape(-1, values.shape[-1]).astype(np.float64)
        return cls(flat.mean(axis=0), np.maximum(flat.std(axis=0), 1e-12))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mean) / self.std).astype(np.float32)

    def inverse(self, x: np.ndarray) -> np.ndarray:
        return x * self.std + self.mean


def _split_items(store, split: str, splits: dict[str, np.ndarray] | None, seed: int):
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    done = store.done_mask()
    if not done.all():
        raise DatasetError(
            f"{store.path}: {int((~done).sum())} items are not generated yet; "
            "finish the generate command first"
        )
    splits = splits or split_by_trajectory(store.items, seed=seed)
    return splits, splits[split]


class FrameDataset(Dataset):
    """Frames of a motion store: ``(readings (N, 2d), targets (N, 2d))`` float32 tensors,
    both normalised with statistics of the training split only.

    Targets are ``[x - com, v - com_v]`` of the N target particles (m, m/s), in that order.
    """

    def __init__(
        self, path: str, split: str = "train", splits: dict | None = None, seed: int = 0
    ) -> None:
        store = open_dataset(path)
        if store.kind != "motion":
            raise DatasetError(f"{path} is a {store.kind} dataset; FrameDataset needs motion")
        self.splits, items = _split_items(store, split, splits, seed)
        # Read once, each item checked against its checksum (training never uses a corrupt
        # item: `generate` repairs it).
        fields = store.load_verified()
        readings = fields["readings"]
        targets = np.concatenate(
            [
                fields["target_x"] - fields["com"][:, :, None, :],
                fields["target_v"] - fields["com_v"][:, :, None, :],
            ],
            axis=-1,
        )
        train = self.splits["train"]
        self.reading_norm = Normalizer.fit(readings[train])
        self.target_norm = Normalizer.fit(targets[train])
        T = readings.shape[1]
        self.items = items
        self.readings = torch.from_numpy(
            self.reading_norm(readings[items]).reshape(-1, *readings.shape[2:])
        )
        self.targets = torch.from_numpy(
            self.target_norm(targets[items]).reshape(-1, *targets.shape[2:])
        )
        self.item_of_frame = np.repeat(items, T)
        self.rest_positions = np.asarray(store.meta["candidate_rest_positions"], np.float32)

    def __len__(self) -> int:
        return len(self.readings)

    def __getitem__(self, i: int):
        return self.readings[i], self.targets[i]


class SequenceDataset(Dataset):
    """Simulations of a grasp store: ``(readings (T, N, 2d) float32, label)``; readings are
    normalised with training-split statistics; labels are int64 classes (grasp-shape) or
    float32 log10 E (grasp-stiffness)."""

    def __init__(
        self, path: str, split: str = "train", splits: dict | None = None, seed: int = 0
    ) -> None:
        store = open_dataset(path)
        if store.kind not in GRASP_KINDS:
            raise DatasetError(f"{path} is a {store.kind} dataset; SequenceDataset needs grasp")
        self.splits, items = _split_items(store, split, splits, seed)
        fields = store.load_verified()  # read once, every item checked (see FrameDataset)
        readings = fields["readings"]
        self.reading_norm = Normalizer.fit(readings[self.splits["train"]])
        labels = fields["label"][items]
        self.items = items
        self.readings = torch.from_numpy(self.reading_norm(readings[items]))
        self.labels = (
            torch.from_numpy(labels.astype(np.int64))
            if store.kind == "grasp-shape"
            else torch.from_numpy(labels.astype(np.float32))
        )
        self.rest_positions = np.asarray(store.meta["candidate_rest_positions"], np.float32)

    def __len__(self) -> int:
        return len(self.labels)

    def __getitem__(self, i: int):
        return self.readings[i], self.labels[i]
