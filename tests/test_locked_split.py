"""The test split is locked, and held-out motions are held-out restarts (issue 17, items 1-2).

- Every choice a run makes -- every method's placement, the best epoch, the validation curve --
  is the same whether the test split holds its true readings or garbage: nothing that trains
  or selects reads it. Placements are the same with a corrupted validation split too: they are
  fitted on the training split only.
- A motion store with enough restarts is split by restart (no restart in two splits), drawn
  from the run's seed (two seeds, two held-out sets), and ``train_restarts`` takes nested
  training sets in drawn order; a store with too few restarts is split by trajectory and says
  so in the run's metrics.
"""

from __future__ import annotations

import numpy as np
import pytest

from softsense.data import generate
from softsense.data.motion import PROFILES, MotionProfile
from softsense.data.store import DatasetStore, open_dataset
from softsense.data.torch_datasets import MIN_RESTARTS, FrameDataset, StoreSplit
from softsense.experiments import RunConfig
from softsense.experiments.layout import read_json
from softsense.experiments.tasks import make_task
from softsense.experiments.tasks.tensors import run_split
from softsense.experiments.train import train_run
from softsense.placement import Placement

#: Smoke-sized motions with enough restarts to split by restart: 4 / 1 / 1 restarts of 2 items.
SIX_RESTARTS = MotionProfile(
    "smoke6", restarts=MIN_RESTARTS, iterations=2, duration_s=0.02, frames=4, candidates=32
)
METHODS = ("learned", "random", "qr", "variance", "farthest_point", "ridge_greedy", "full")
#: The store fields a corrupted split's items get garbage in: the readings and the targets.
CORRUPTED = ("readings", "target_x", "target_v", "com", "com_v")


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    root = tmp_path_factory.mktemp("locked")
    paths = {
        "motion": str(root / "biped2d-motion-smoke6.zarr"),
        "smoke": str(root / "biped2d-motion-smoke.zarr"),
        "grasp": str(root / "grasp-shape-smoke.zarr"),
    }
    generate("motion", paths["motion"], SIX_RESTARTS, robot="biped2d", workers=1, progress=False)
    generate("motion", paths["smoke"], "smoke", robot="biped2d", workers=1, progress=False)
    generate("grasp-shape", paths["grasp"], "smoke", workers=1, progress=False)
    return paths


def _cfg(stores, store: str, method: str, **kw) -> RunConfig:
    base = dict(epochs=2, warmup_epochs=1, max_sparsify_epochs=2, batch_size=8, logit_lr=0.05)
    base.update(budget=3, seed=0)
    if store == "grasp":
        base.update(robot="gripper2d", task="grasp-shape")
    else:
        base.update(robot="biped2d")
    base.update(kw)
    return RunConfig(method=method, data=stores[store], **base)


def _corrupt(monkeypatch, cfg: RunConfig, split: str) -> None:
    """Every read of the store gives the items of ``split`` garbage readings and targets
    (large noise; grasp classes shifted), wherever the code reads them from."""
    items = run_split(cfg).items[split]
    original = DatasetStore.load_verified

    def load_verified(self):
        fields = dict(original(self))
        rng = np.random.default_rng(7)
        for name in CORRUPTED:
            if name in fields:
                a = fields[name].copy()
                a[items] += (1e3 * rng.standard_normal(a[items].shape)).astype(a.dtype)
                fields[name] = a
        if "label" in fields:
            label = fields["label"].copy()
            label[items] = (label[items] + 1) % 4
            fields["label"] = label
        return fields

    monkeypatch.setattr(DatasetStore, "load_verified", load_verified)


def _run(cfg: RunConfig, folder) -> dict:
    metrics = train_run(cfg, folder)
    out = {
        "metrics": metrics,
        "curves": read_json(folder / "curves.json"),
        "placement": Placement.load(folder / "placement.json").indices,
    }
    if (folder / "theta.npy").exists():
        out["theta"] = np.load(folder / "theta.npy")
    return out


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("store", ["motion", "grasp"])
def test_no_choice_of_a_run_reads_the_test_split(stores, tmp_path, monkeypatch, store, method):
    cfg = _cfg(stores, store, method)
    clean = _run(cfg, tmp_path / "clean")
    assert clean["metrics"]["split_unit"] == ("restart" if store == "motion" else "item")
    with monkeypatch.context() as patch:
        _corrupt(patch, cfg, "test")
        bad_test = _run(cfg, tmp_path / "bad-test")
    with monkeypatch.context() as patch:
        _corrupt(patch, cfg, "val")
        bad_val = _run(cfg, tmp_path / "bad-val")
    # the garbage reached the scores (else this test would prove nothing) ...
    if store == "motion":
        for key in ("test_error_at_best_val", "final_test_error"):
            assert bad_test["metrics"][key] != clean["metrics"][key], key
        assert bad_val["curves"]["val_error"] != clean["curves"]["val_error"]
    else:  # an error rate of one or two grasps may not move: the truth does
        assert bad_test["metrics"]["confusion"] != clean["metrics"]["confusion"]
    # ... and no choice read the test split: placement, training, best epoch, curves
    assert bad_test["placement"] == clean["placement"]
    assert bad_test["curves"] == clean["curves"]
    for key in ("best_epoch", "best_val_error", "train_error", "model_epoch", "split_test"):
        assert bad_test["metrics"][key] == clean["metrics"][key], key
    # placements use the training split only: a corrupted validation split changes none
    assert bad_val["placement"] == clean["placement"]
    assert bad_val["curves"]["train_loss"] == clean["curves"]["train_loss"]
    if "theta" in clean:  # the learned method's selection probabilities, every epoch
        np.testing.assert_array_equal(bad_test["theta"], clean["theta"])
        np.testing.assert_array_equal(bad_val["theta"], clean["theta"])


@pytest.mark.parametrize("store", ["motion", "grasp"])
@pytest.mark.parametrize("split", ["val", "test"])
def test_the_corruption_reaches_exactly_its_split(stores, monkeypatch, store, split):
    cfg = _cfg(stores, store, "random")
    task = make_task(cfg.task)
    clean = task.load_test(cfg, task.load(cfg))
    _corrupt(monkeypatch, cfg, split)
    bad = task.load_test(cfg, task.load(cfg))
    for name in ("train", "val", "test"):
        same = bool((bad.points[name] == clean.points[name]).all())
        same = same and bool((bad.targets[name] == clean.targets[name]).all())
        assert same == (name != split), name


def test_training_data_holds_no_test_split_until_the_run_has_trained(stores):
    from softsense.experiments.train import _training_score, placement_data

    cfg = _cfg(stores, "motion", "random")
    task = make_task(cfg.task)
    data = task.load(cfg)
    assert set(data.points) == set(data.targets) == {"train", "val"}
    scored = task.load_test(cfg, data)
    assert set(scored.points) == {"train", "val", "test"} and "test" not in data.points
    assert len(scored.points["test"]) == len(data.split.items["test"]) * 4  # 4 frames each
    for helper in (placement_data, lambda cfg, data: _training_score(task, None, data)):
        with pytest.raises(ValueError, match="test split is locked"):
            helper(cfg, scored)


def test_a_store_with_enough_restarts_is_split_by_restart(stores):
    cfg = _cfg(stores, "motion", "random")
    split = run_split(cfg)
    restart = open_dataset(stores["motion"]).load("restart")
    assert split.unit == "restart"
    held = {k: set(restart[v].tolist()) for k, v in split.items.items()}
    assert held["train"] | held["val"] | held["test"] == set(range(MIN_RESTARTS))
    for a, b in (("train", "val"), ("train", "test"), ("val", "test")):
        assert not held[a] & held[b], (a, b)  # no restart in two splits
    assert [len(held[k]) for k in ("train", "val", "test")] == [4, 1, 1]
    everything = np.concatenate(list(split.items.values()))
    assert sorted(everything.tolist()) == list(range(MIN_RESTARTS * 2))  # every item, once
    assert split.record() == {
        "split_unit": "restart",
        "split_val": sorted(held["val"]),
        "split_test": sorted(held["test"]),
        "split_train_size": 4,
    }


def test_a_store_with_too_few_restarts_is_split_by_trajectory_or_refused(stores):
    assert PROFILES["smoke"].restarts < MIN_RESTARTS
    assert run_split(_cfg(stores, "smoke", "random")).unit == "trajectory"
    with pytest.raises(ValueError, match=r"has 2 restarts; splitting by restart needs at least 6"):
        run_split(_cfg(stores, "smoke", "random", split_unit="restart"))
    with pytest.raises(ValueError) as err:
        run_split(_cfg(stores, "smoke", "random", split_unit="restart"))
    assert stores["smoke"] in str(err.value) and "\n" not in str(err.value)
    # an explicit split by trajectory of a store with enough restarts stays by trajectory
    by_trajectory = run_split(_cfg(stores, "motion", "random", split_unit="trajectory"))
    assert by_trajectory.unit == "trajectory" and len(by_trajectory.units["train"]) == 8
    with pytest.raises(ValueError, match="split_unit must be one of auto, restart, trajectory"):
        _cfg(stores, "motion", "random", split_unit="rollout")


def test_the_split_is_drawn_from_the_seed_and_shared_by_the_methods_of_a_seed(stores):
    def held_out(**kw) -> tuple:
        split = run_split(_cfg(stores, "motion", kw.pop("method", "random"), **kw))
        return tuple(split.units["val"]), tuple(split.units["test"])

    assert held_out(seed=0) != held_out(seed=1)  # split_seed None: the run's seed
    assert held_out(seed=1) == held_out(seed=1, method="learned") == held_out(seed=1, method="qr")
    assert held_out(seed=0, split_seed=3) == held_out(seed=1, split_seed=3)  # explicit: fixed
    assert _cfg(stores, "motion", "random").split_seed is None


def test_train_restarts_takes_nested_training_sets_and_keeps_the_held_out_ones(stores):
    splits: dict[int, StoreSplit] = {
        k: run_split(_cfg(stores, "motion", "random", train_restarts=k)) for k in range(1, 5)
    }
    whole = run_split(_cfg(stores, "motion", "random"))
    restart = open_dataset(stores["motion"]).load("restart")
    for k, split in splits.items():
        assert split.units["train"].tolist() == whole.units["train"][:k].tolist()  # nested
        assert set(restart[split.items["train"]].tolist()) == set(split.units["train"].tolist())
        for name in ("val", "test"):
            assert split.items[name].tolist() == whole.items[name].tolist()
        assert split.record()["split_train_size"] == k
    # the normalisers see only the k training restarts
    raw = open_dataset(stores["motion"]).load("readings")
    train = FrameDataset(stores["motion"], "train", splits=splits[2].items)
    np.testing.assert_allclose(
        train.reading_norm.mean, raw[splits[2].items["train"]].reshape(-1, 4).mean(0), rtol=1e-6
    )
    assert len(train) == 2 * 2 * 4  # 2 restarts x 2 iterations x 4 frames
    with pytest.raises(ValueError, match="train_restarts 5 exceeds the 4 training restarts"):
        run_split(_cfg(stores, "motion", "random", train_restarts=5))
    with pytest.raises(ValueError, match="train_restarts needs a split by restart"):
        run_split(_cfg(stores, "smoke", "random", train_restarts=1))
    with pytest.raises(ValueError, match="train_restarts needs a split by restart"):
        _cfg(stores, "motion", "random", split_unit="trajectory", train_restarts=1)
    with pytest.raises(ValueError, match="a grasp store is split by item"):
        _cfg(stores, "grasp", "random", train_restarts=1)


def test_a_learning_curve_run_trains_on_its_k_restarts_only(stores, tmp_path):
    short = dict(warmup_epochs=0, max_sparsify_epochs=0, epochs=1)
    metrics = train_run(_cfg(stores, "motion", "random", train_restarts=2, **short), tmp_path / "k")
    whole = train_run(_cfg(stores, "motion", "random", **short), tmp_path / "all")
    assert metrics["split_train_size"] == 2 and whole["split_train_size"] == 4
    assert metrics["split_test"] == whole["split_test"]  # the same held-out restarts
    assert metrics["train_error"] != whole["train_error"]


def test_the_split_units_are_the_ones_the_data_layer_splits_by():
    from softsense.data.torch_datasets import SPLIT_UNITS
    from softsense.experiments.config import SPLIT_UNITS as CONFIG_UNITS

    assert CONFIG_UNITS == SPLIT_UNITS
