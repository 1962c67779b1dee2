"""PyTorch datasets: splits without leakage, training-split normalisation, shapes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from softsense.data import generate, open_dataset
from softsense.data.torch_datasets import FrameDataset, SequenceDataset, split_by_trajectory


def test_split_by_trajectory_has_no_leakage():
    s = split_by_trajectory(100, seed=1)
    all_items = np.concatenate(list(s.values()))
    assert sorted(all_items.tolist()) == list(range(100))  # a partition
    assert [len(s[k]) for k in ("train", "val", "test")] == [70, 15, 15]
    assert split_by_trajectory(100, seed=1)["val"].tolist() == s["val"].tolist()
    assert split_by_trajectory(100, seed=2)["val"].tolist() != s["val"].tolist()
    group = np.repeat(np.arange(10), 5)  # e.g. 10 restarts of 5 iterations
    g = split_by_trajectory(50, seed=0, group=group)
    for a in ("train", "val", "test"):
        for b in ("train", "val", "test"):
            if a < b:
                assert not set(group[g[a]]) & set(group[g[b]])
    with pytest.raises(ValueError, match="summing to 1"):
        split_by_trajectory(10, fractions=(0.5, 0.5, 0.5))


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    root = tmp_path_factory.mktemp("torchdata")
    motion = root / "motion"
    grasp = root / "grasp"
    generate("motion", str(motion), profile="smoke", robot="biped2d", workers=1, progress=False)
    generate("grasp-shape", str(grasp), profile="smoke", workers=1, progress=False)
    return motion, grasp


def test_frame_dataset(stores):
    motion, _ = stores
    train = FrameDataset(str(motion), "train")
    test = FrameDataset(str(motion), "test")
    store = open_dataset(motion)
    T, N = store.fields["readings"].shape[:2]
    assert len(train) == len(train.items) * T
    assert not set(train.item_of_frame) & set(test.item_of_frame)
    x, y = train[0]
    assert x.shape == (N, 4) and y.shape == (N, 4) and x.dtype == torch.float32
    # Normalised with training statistics: zero mean / unit std on train, not on test.
    assert torch.allclose(train.readings.reshape(-1, 4).mean(0), torch.zeros(4), atol=1e-4)
    np.testing.assert_allclose(test.reading_norm.mean, train.reading_norm.mean)
    raw = store.load("readings")
    np.testing.assert_allclose(
        train.reading_norm.mean, raw[train.items].reshape(-1, 4).mean(0), rtol=1e-6, atol=1e-9
    )
    batch = next(iter(DataLoader(train, batch_size=3, shuffle=True)))
    assert batch[0].shape == (3, N, 4)


def test_sequence_dataset(stores):
    _, grasp = stores
    splits = split_by_trajectory(8, fractions=(0.5, 0.25, 0.25), seed=0)
    train = SequenceDataset(str(grasp), "train", splits=splits)
    val = SequenceDataset(str(grasp), "val", splits=splits)
    assert len(train) == 4 and len(val) == 2
    x, label = train[0]
    assert x.ndim == 3 and label.dtype == torch.int64
    assert not set(train.items) & set(val.items)
    with pytest.raises(Exception, match="needs motion"):
        FrameDataset(str(grasp))


def test_training_refuses_an_item_that_fails_its_checksum(stores, tmp_path):
    """A flipped value in a done item is never trained on: the dataset names it and sends the
    user to `generate`, which repairs it (tests/test_store_hardening.py)."""
    import shutil

    import zarr

    from softsense.data import DatasetError

    motion, grasp = stores
    for src, cls in ((motion, FrameDataset), (grasp, SequenceDataset)):
        path = tmp_path / src.name
        shutil.copytree(src, path)
        g = zarr.open_group(str(path), mode="r+")
        g["readings"][1] = np.asarray(g["readings"][1]) + 1.0  # data no longer matching its sum
        with pytest.raises(DatasetError, match=r"1 items fail their checksum \(first: 1 "):
            cls(str(path), "train")


def test_training_names_an_unreadable_item(stores, tmp_path):
    """A truncated chunk (a kill inside a write, a damaged disk) is named as unreadable."""
    import shutil

    from softsense.data import DatasetError

    from .test_store_hardening import _chunk

    _, grasp = stores
    path = tmp_path / "grasp"
    shutil.copytree(grasp, path)
    chunk = _chunk(path, "label", 2)
    chunk.write_bytes(chunk.read_bytes()[:3])
    with pytest.raises(
        DatasetError, match=r"1 items fail their checksum \(first: 2 \(unreadable\)"
    ):
        SequenceDataset(str(path), "train")
