"""``ridge_greedy``: greedy forward selection scored by a ridge reader of the training targets.

A planted problem whose informative sensors are known, the closed form against scikit-learn,
the strategy's budget and target errors, the training targets a run hands it (aligned with the
readings, training split only) and a run of the method."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.linear_model import Ridge

from softsense.experiments import RunConfig
from softsense.experiments.layout import read_json
from softsense.experiments.tasks import make_task
from softsense.experiments.train import placement_data
from softsense.placement import Placement, PlacementData, RidgeGreedyPlacement, make_strategy
from softsense.placement.methods import METHOD_ORDER, METHODS, FixedPlacement, make_method

N, C, FRAMES = 30, 4, 300


def _planted(noise: float = 0.05) -> PlacementData:
    """30 candidates in 2D reading unit-variance noise; 3 targets are a linear function of
    candidates 3 (weights 2.0) and 17 (weights 1.0) plus small noise, so candidate 3 explains
    most of the targets on its own and {3, 17} all of them."""
    rng = np.random.default_rng(0)
    readings = rng.normal(size=(FRAMES, N, C))
    w3, w17 = 2.0 * rng.normal(size=(C, 3)), rng.normal(size=(C, 3))
    targets = readings[:, 3] @ w3 + readings[:, 17] @ w17 + 5.0  # an offset: the intercept
    targets += noise * rng.normal(size=targets.shape)
    pos = np.stack([np.arange(N) * 0.01, np.zeros(N)], axis=1)
    return PlacementData(readings.astype(np.float32), pos, "planted", targets=targets)


def _ridge_mse(data: PlacementData, indices: list[int], alpha: float) -> float:
    x = data.readings[:, indices].reshape(data.num_frames, -1).astype(np.float64)
    fit = Ridge(alpha=alpha).fit(x, data.targets)  # fit_intercept=True: centres X and Y
    return float(((fit.predict(x) - data.targets) ** 2).mean())


def test_planted_problem_budget_2_picks_the_two_informative_candidates():
    data = _planted()
    strategy = make_strategy("ridge_greedy")
    assert isinstance(strategy, RidgeGreedyPlacement)
    assert strategy.fit(data, 2).indices == [3, 17]
    assert strategy.order_.tolist() == [3, 17]  # the larger effect first
    assert strategy.fit(data, 1).indices == [3]
    # every addition lowers the training error; {3, 17} leaves only the planted noise
    strategy.fit(data, 4)
    errors = strategy.errors_
    assert strategy.mean_error_ > errors[0] > errors[1] > errors[2] > errors[3] > 0
    assert errors[1] < 0.05**2 * 1.1


@pytest.mark.parametrize("alpha", [1.0, 50.0])
def test_the_training_error_is_that_of_sklearn_ridge_on_the_chosen_columns(alpha):
    data = _planted(noise=1.0)  # noisy: the fits are not exact, the error is not ~0
    strategy = RidgeGreedyPlacement(alpha=alpha)
    strategy.fit(data, 5)
    for k in range(1, 6):
        chosen = sorted(strategy.order_[:k].tolist())
        assert strategy.errors_[k - 1] == pytest.approx(
            _ridge_mse(data, chosen, alpha), rel=1e-6
        ), k
    # greedy: the first sensor is the best single one by sklearn's fit too
    single = [_ridge_mse(data, [j], alpha) for j in range(N)]
    assert strategy.order_[0] == int(np.argmin(single))


def test_exact_budget_sorted_distinct_indices_determinism_and_one_line_errors():
    data = _planted(noise=1.0)
    for budget in (1, 3, 7, N):
        p = RidgeGreedyPlacement().fit(data, budget, seed=budget)
        assert len(p.indices) == budget == p.budget
        assert p.indices == sorted(set(p.indices))
        assert p.strategy == "ridge_greedy" and p.settings == {"alpha": 1.0}
        np.testing.assert_allclose(p.rest_positions, data.rest_positions[p.indices])
    # the seed is unused: the same placement for every seed
    assert RidgeGreedyPlacement().fit(data, 4, 0) == RidgeGreedyPlacement().fit(data, 4, 9)
    # ties go to the lowest index: two identical copies of the best candidate
    twin = data.readings.copy()
    twin[:, 25] = twin[:, 3]
    twins = PlacementData(twin, data.rest_positions, targets=data.targets)
    assert RidgeGreedyPlacement().fit(twins, 1).indices == [3]
    with pytest.raises(ValueError, match=rf"budget must be in \[1, N={N}\]") as err:
        RidgeGreedyPlacement().fit(data, N + 1)
    assert "\n" not in str(err.value)
    no_targets = PlacementData(data.readings, data.rest_positions, "planted")
    with pytest.raises(ValueError, match=r"ridge_greedy needs the training targets") as err:
        RidgeGreedyPlacement().fit(no_targets, 2)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="alpha must be"):
        RidgeGreedyPlacement(alpha=0.0)


def test_placement_data_checks_its_targets():
    r, pos = np.zeros((10, 5, 4)), np.zeros((5, 2))
    assert PlacementData(r, pos, targets=np.zeros((10, 3, 2))).targets.shape == (10, 6)
    assert PlacementData(r, pos, targets=np.zeros(10)).targets.shape == (10, 1)
    with pytest.raises(ValueError, match=r"one row per frame of the readings \(10\)"):
        PlacementData(r, pos, targets=np.zeros((9, 3)))
    bad = np.zeros((10, 3))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="targets must be finite"):
        PlacementData(r, pos, targets=bad)


def test_it_is_a_method_of_the_registry_after_farthest_point():
    assert "ridge_greedy" in METHODS
    assert METHOD_ORDER.index("ridge_greedy") == METHOD_ORDER.index("farthest_point") + 1
    method = make_method("ridge_greedy")
    assert isinstance(method, FixedPlacement) and method.name == "ridge_greedy"
    assert isinstance(method.strategy, RidgeGreedyPlacement)
    from softsense.experiments.targets import STRONG_BASELINES

    assert "ridge_greedy" in STRONG_BASELINES


def _cfg(data: str, **kw) -> RunConfig:
    base = dict(epochs=2, warmup_epochs=1, max_sparsify_epochs=1, batch_size=4, logit_lr=0.05)
    base.update(kw)
    return RunConfig(robot="biped2d", method="ridge_greedy", budget=3, seed=0, data=data, **base)


def test_a_run_hands_the_strategy_the_training_targets_aligned_with_the_readings(motion_store):
    cfg = _cfg(motion_store)
    task = make_task(cfg.task)
    data = task.load(cfg)
    pdata = placement_data(cfg, data)
    train = data.targets["train"]
    assert pdata.targets.shape == (len(train), train[0].numel()) == (pdata.num_frames, 32 * 4)
    # row i of the targets is the body state of the frame of readings row i
    np.testing.assert_array_equal(pdata.targets, train.reshape(len(train), -1).numpy())
    np.testing.assert_array_equal(pdata.readings, data.points["train"][..., :4].numpy())
    # never a frame of another split: the training frames only, and a test split is refused
    assert pdata.num_frames == len(data.points["train"]) != len(data.targets["val"]) + len(train)
    with pytest.raises(ValueError, match="test split is locked"):
        placement_data(cfg, task.load_test(cfg, data))


def test_a_grasp_run_gives_every_frame_its_grasps_one_hot_class(tmp_path_factory):
    from softsense.data import generate

    path = str(tmp_path_factory.mktemp("grasp") / "grasp-shape-smoke.zarr")
    generate("grasp-shape", path, "smoke", workers=1, progress=False)
    cfg = RunConfig(robot="gripper2d", task="grasp-shape", method="ridge_greedy", budget=3,
                    seed=0, data=path, frame_stride=2)  # fmt: skip
    task = make_task(cfg.task)
    data = task.load(cfg)
    pdata = placement_data(cfg, data)
    grasps, frames = data.points["train"].shape[:2]
    assert pdata.num_frames == grasps * frames and pdata.targets.shape == (grasps * frames, 4)
    labels = data.targets["train"].numpy()
    for g in range(grasps):  # readings_train stacks each grasp's frames in turn
        rows = slice(g * frames, (g + 1) * frames)
        np.testing.assert_array_equal(pdata.targets[rows].argmax(axis=1), labels[g])
        np.testing.assert_array_equal(pdata.targets[rows].sum(axis=1), 1.0)
    assert len(RidgeGreedyPlacement().fit(pdata, 3).indices) == 3


def test_a_grid_of_ridge_greedy_runs_finishes_and_its_tables_name_it(
    motion_store, tmp_path, capsys
):
    from pathlib import Path

    from softsense.cli import main
    from softsense.experiments.layout import finished_runs

    out = tmp_path / "exp"
    args = [
        "experiment", "--robots", "biped2d", "--budgets", "3", "--methods", "ridge_greedy",
        "random", "--seeds", "1", "--profile", "smoke", "--out", str(out), "--data-dir",
        str(Path(motion_store).parent), "--epochs", "1", "--max-sparsify-epochs", "1",
        "--warmup-epochs", "0", "--workers", "1",
    ]  # fmt: skip
    assert main(args) == 0
    runs = {read_json(p / "config.json")["method"]: p for p in finished_runs(out)}
    assert "ridge_greedy" in runs
    placement = Placement.load(runs["ridge_greedy"] / "placement.json")
    assert placement.strategy == "ridge_greedy" and len(placement.indices) == 3
    # the placement the run kept is the strategy's on the run's training data
    cfg = RunConfig(**read_json(runs["ridge_greedy"] / "config.json"))
    expected = RidgeGreedyPlacement().fit(placement_data(cfg, make_task(cfg.task).load(cfg)), 3)
    assert placement.indices == expected.indices
    assert "ridge_greedy" in (out / "archive" / "runs.csv").read_text()
    # every method table of the report (and the printed one) has its column
    lines = (out / "report.md").read_text().splitlines()
    tables = [line for line in lines if line.startswith("| robot | tau | random |")]
    assert tables and all(line.endswith("| random | ridge_greedy |") for line in tables), tables
    assert "| robot | tau | random | ridge_greedy |" in capsys.readouterr().out
