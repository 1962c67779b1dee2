"""PyTorch datasets over stores, with splits by restart or trajectory and training-split
normalisation.

- `split_by_trajectory`: train/val/test item indices; one item is one trajectory (a rollout or
  a grasp), so no frames of one trajectory ever land in two splits. ``group`` (e.g. the motion
  store's ``restart``) keeps whole groups together for an even stricter split.
- `split_store`: the split a training run uses (`StoreSplit`). A motion store is split by
  restart when it has at least `MIN_RESTARTS` restarts (``unit="auto"``): the iterations of
  one restart are one optimiser step apart, so a test rollout split by trajectory sits next
  to a training rollout of its own restart. A grasp store is split by item (every grasp is its
  own simulation). ``train_restarts`` keeps the first k training restarts in drawn order (a
  learning curve's nested training sets).
- `Normalizer` (`softsense.sensing.normalize`, imported here for the old path): per-channel
  mean/std computed from the training split only.
- `FrameDataset` (motion): one sample per frame -- sensor readings (N, 2d) and the targets
  (N, 2d): positions relative to the centre of mass and velocities relative to its velocity.
- `SequenceDataset` (grasp): one sample per simulation -- readings (T, N, 2d) and the label.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from ..sensing.normalize import Normalizer
from .store import DatasetError, open_dataset

SPLITS = ("train", "val", "test")
#: What `split_store` splits a store by (``RunConfig.split_unit``): ``auto`` -- by restart when a
#: motion store has at least `MIN_RESTARTS` of them, else by trajectory; ``restart``; or
#: ``trajectory`` (one item, a rollout or a grasp).
SPLIT_UNITS = ("auto", "restart", "trajectory")
#: The fewest restarts a motion store is split by restart with (``auto``; ``restart`` refuses
#: fewer): 70/15/15 of 6 restarts is 4 training, 1 validation and 1 test restart.
MIN_RESTARTS = 6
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
    keys = np.arange(n_items) if group is None else np.asarray(group)
    parts = draw_units(np.unique(keys), fractions, seed)
    return {k: items_of(keys, v) for k, v in parts.items()}


def draw_units(
    units: np.ndarray, fractions: tuple[float, float, float] = (0.7, 0.15, 0.15), seed: int = 0
) -> dict[str, np.ndarray]:
    """Seeded train/val/test split of ``units`` (trajectories or restarts), each split in the
    order the permutation drew it (so the first k training units are a nested family in k)."""
    if len(fractions) != 3 or any(f < 0 for f in fractions) or not np.isclose(sum(fractions), 1):
        raise ValueError(
            f"fractions must be three non-negative numbers summing to 1, got {fractions}"
        )
    if len(units) < 3:
        raise ValueError(f"need at least 3 trajectories (or groups) to split, got {len(units)}")
    perm = np.random.default_rng(seed).permutation(units)
    n_val = max(1, int(round(fractions[1] * len(units))))
    n_test = max(1, int(round(fractions[2] * len(units))))
    n_train = len(units) - n_val - n_test
    if n_train < 1:
        raise ValueError(f"{len(units)} trajectories are too few for a train split")
    return {
        "train": perm[:n_train],
        "val": perm[n_train : n_train + n_val],
        "test": perm[n_train + n_val :],
    }


def items_of(keys: np.ndarray, units: np.ndarray) -> np.ndarray:
    """Sorted indices of the items whose key (item index or restart, (n_items,)) is in
    ``units``."""
    return np.sort(np.nonzero(np.isin(keys, units))[0])


@dataclass(frozen=True)
class StoreSplit:
    """The split of a store a training run uses (`split_store`).

    Attributes:
        unit: ``"restart"`` (disjoint restarts of a motion store), ``"trajectory"`` (disjoint
            rollouts of a motion store with too few restarts: neighbouring optimiser
            iterations of one restart can sit in two splits) or ``"item"`` (a grasp store).
        units: per split, the restart ids (unit ``restart``) or item indices in drawn order;
            ``train`` holds only the training units used (``train_restarts``).
        items: per split, the sorted item indices (what the datasets read).
        available: how many training units the split drew (before ``train_restarts``).
    """

    unit: str
    units: dict[str, np.ndarray]
    items: dict[str, np.ndarray]
    available: int

    def record(self) -> dict:
        """The split as ``metrics.json`` records it: ``split_unit``, ``split_val`` and
        ``split_test`` (sorted restart ids or item indices) and ``split_train_size`` (how many
        training units were used)."""
        return {
            "split_unit": self.unit,
            "split_val": sorted(int(u) for u in self.units["val"]),
            "split_test": sorted(int(u) for u in self.units["test"]),
            "split_train_size": len(self.units["train"]),
        }


def split_store(
    path: str,
    seed: int = 0,
    unit: str = "auto",
    train_restarts: int = 0,
    fractions: tuple[float, float, float] = (0.7, 0.15, 0.15),
) -> StoreSplit:
    """The train/val/test split of the store at ``path`` (see the module docstring).

    Args:
        seed: seeds the permutation of the units.
        unit: one of `SPLIT_UNITS`; ``restart`` and ``train_restarts`` refuse (one-line
            ValueError) a store with fewer than `MIN_RESTARTS` restarts or a grasp store.
        train_restarts: train on the first k training restarts only (0: all of them).
    """
    if unit not in SPLIT_UNITS:
        raise ValueError(f"split_unit must be one of {', '.join(SPLIT_UNITS)}, got {unit!r}")
    store = open_dataset(path)
    _check_done(store)
    if "restart" in store.fields:
        restart = store.load("restart").astype(np.int64)
        count = int(np.unique(restart).size)
        by_restart = unit == "restart" or (unit == "auto" and count >= MIN_RESTARTS)
        if by_restart and count < MIN_RESTARTS:
            raise DatasetError(
                f"{path} has {count} restarts; splitting by restart needs at least "
                f"{MIN_RESTARTS} (generate a profile with more restarts, or use split_unit "
                "'auto' or 'trajectory')"
            )
        if train_restarts and not by_restart:
            raise DatasetError(
                f"train_restarts needs a split by restart, but {path} is split by trajectory "
                f"({count} restarts, fewer than {MIN_RESTARTS}, or split_unit 'trajectory')"
            )
        name, keys = ("restart", restart) if by_restart else ("trajectory", None)
    else:
        if unit == "restart" or train_restarts:
            what = "split_unit 'restart'" if unit == "restart" else "train_restarts"
            raise DatasetError(
                f"{path} is a {store.kind} store without restarts; {what} applies to motion "
                "stores only (a grasp is split by item)"
            )
        name, keys = "item", None
    keys = np.arange(store.items) if keys is None else keys
    units = draw_units(np.unique(keys), fractions, seed)
    available = len(units["train"])
    if train_restarts:
        if train_restarts > available:
            raise DatasetError(
                f"train_restarts {train_restarts} exceeds the {available} training restarts of "
                f"{path} (its {int(np.unique(keys).size)} restarts split 70/15/15)"
            )
        units["train"] = units["train"][:train_restarts]
    return StoreSplit(name, units, {k: items_of(keys, v) for k, v in units.items()}, available)


def _check_done(store) -> None:
    done = store.done_mask()
    if not done.all():
        raise DatasetError(
            f"{store.path}: {int((~done).sum())} items are not generated yet; "
            "finish the generate command first"
        )


def _split_items(store, split: str, splits: dict[str, np.ndarray] | None, seed: int):
    """(splits, items of ``split``): ``splits`` as given, or `split_store`'s default split
    (``auto``) drawn with ``seed``."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    _check_done(store)
    splits = splits or split_store(store.path, seed).items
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
