"""The baseline placement strategies of issue 5 (random, full, QR, variance, farthest point,
manual): exact budgets, determinism, and planted problems whose right answer is known."""

from __future__ import annotations

import json
from itertools import combinations

import numpy as np
import pytest
import scipy.linalg

from softsense.placement import (
    STRATEGIES,
    FarthestPointPlacement,
    FullPlacement,
    ManualPlacement,
    Placement,
    PlacementData,
    PlacementStrategy,
    QRPlacement,
    RandomPlacement,
    VariancePlacement,
    make_strategy,
)


def _random_data(n: int = 7, d: int = 2, frames: int = 40, seed: int = 0) -> PlacementData:
    rng = np.random.default_rng(seed)
    return PlacementData(
        readings=rng.normal(size=(frames, n, 2 * d)).astype(np.float32),
        rest_positions=rng.uniform(size=(n, d)),
        robot="toy",
        targets=rng.normal(size=(frames, 3)),  # read by the supervised ridge_greedy only
    )


INFORMATIVE = [2, 7, 10]


def _planted_low_rank(frames: int = 400, noisy_rate_candidate: int | None = None) -> PlacementData:
    """12 candidates in 2D whose strain is driven by 3 latent signals: candidates 2, 7, 10 read
    3 * s_k; 1, 4, 8, 11 read weaker, noise-free copies (0.5 * s_k); the rest read zero. The
    strain-rate channels are zero, or large noise on one candidate if asked."""
    rng = np.random.default_rng(1)
    s = rng.normal(size=(3, frames))
    r = np.zeros((frames, 12, 4))
    for k, c in enumerate(INFORMATIVE):
        r[:, c, 0] = 3.0 * s[k]
    for c, k in zip([1, 4, 8, 11], [0, 1, 2, 0]):
        r[:, c, 0] = 0.5 * s[k]
        r[:, c, 1] = -0.25 * s[k]
    if noisy_rate_candidate is not None:
        r[:, noisy_rate_candidate, 2:] = 10.0 * rng.normal(size=(frames, 2))
    pos = np.stack([np.arange(12) * 0.01, np.zeros(12)], axis=1)
    return PlacementData(r.astype(np.float32), pos, robot="planted")


def _candidate_order(pivots: np.ndarray, k: int) -> list[int]:
    """Candidates in order of the first appearance of one of their k columns (a plain loop, to
    check the vectorised version in the strategy)."""
    order: list[int] = []
    for p in pivots:
        if int(p) // k not in order:
            order.append(int(p) // k)
    return order


def _min_pairwise(points: np.ndarray) -> float:
    return min(np.linalg.norm(a - b) for a, b in combinations(points, 2))


# -- every strategy -------------------------------------------------------------------------


def _strategy(name: str, data: PlacementData, budget: int, tmp_path) -> PlacementStrategy:
    if name != "manual":
        return make_strategy(name)
    path = tmp_path / f"manual_{budget}.json"
    # A person writes the last `budget` candidates.
    n = data.num_candidates
    path.write_text(
        json.dumps(
            {"budget": budget, "indices": list(range(n - budget, n))[::-1], "strategy": "manual"}
        )
    )
    return make_strategy("manual", path=path)


@pytest.mark.parametrize("name", sorted(STRATEGIES))
def test_every_strategy_returns_exactly_budget_sorted_unique_indices(name, tmp_path):
    data = _random_data(n=7)
    budgets = [7] if name == "full" else range(1, 8)
    for budget in budgets:
        strategy = _strategy(name, data, budget, tmp_path)
        assert isinstance(strategy, PlacementStrategy)
        p = strategy.fit(data, budget, seed=3)
        assert isinstance(p, Placement)
        assert len(p.indices) == budget == p.budget
        assert p.indices == sorted(set(p.indices))
        assert 0 <= p.indices[0] and p.indices[-1] < 7
        assert p.strategy == name and p.robot == "toy"
        np.testing.assert_allclose(p.rest_positions, data.rest_positions[p.indices])
        assert strategy.placement_ is p


@pytest.mark.parametrize("name", sorted(STRATEGIES))
@pytest.mark.parametrize("budget", [0, 8, -1])
def test_every_strategy_rejects_a_budget_outside_1_to_n(name, budget, tmp_path):
    data = _random_data(n=7)
    strategy = _strategy(name, data, 3, tmp_path)
    with pytest.raises(ValueError, match=r"budget must be in \[1, N=7\]"):
        strategy.fit(data, budget)


def test_unknown_strategy_name_lists_the_valid_ones():
    with pytest.raises(ValueError, match="unknown placement strategy 'qr2'") as e:
        make_strategy("qr2")
    for name in ("random", "full", "qr", "variance", "farthest_point", "manual"):
        assert name in str(e.value)
    assert make_strategy("qr", channels="all").channels == "all"


def test_placement_data_checks_shapes():
    with pytest.raises(ValueError, match=r"readings must be \(frames, N=5, C=4\)"):
        PlacementData(np.zeros((10, 5, 6)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="rest_positions must be"):
        PlacementData(np.zeros((10, 5, 4)), np.zeros(5))


# -- random, full -------------------------------------------------------------------------


def test_random_is_deterministic_per_seed_differs_between_seeds_and_ignores_readings():
    data = _random_data(n=50)
    other_readings = PlacementData(data.readings * 0 + 7.0, data.rest_positions, "toy")
    a = RandomPlacement().fit(data, 10, seed=0)
    assert RandomPlacement().fit(data, 10, seed=0).indices == a.indices
    assert RandomPlacement().fit(other_readings, 10, seed=0).indices == a.indices
    assert RandomPlacement().fit(data, 10, seed=1).indices != a.indices
    assert a.settings == {"seed": 0}


def test_full_returns_every_candidate_and_only_for_budget_n():
    data = _random_data(n=9)
    assert FullPlacement().fit(data, None).indices == list(range(9))
    assert FullPlacement().fit(data, 9).indices == list(range(9))
    with pytest.raises(ValueError, match="uses all N=9 candidates"):
        FullPlacement().fit(data, 4)


# -- variance -------------------------------------------------------------------------------


def test_variance_recovers_planted_high_variance_candidates():
    rng = np.random.default_rng(0)
    r = 0.1 * rng.normal(size=(300, 20, 4))
    planted = [3, 8, 15]
    r[:, planted, :2] *= 20.0  # only the strain channels of the planted ones vary a lot
    r[:, 5] += 50.0  # a large constant offset is not variance
    data = PlacementData(r, rng.uniform(size=(20, 2)))
    s = VariancePlacement()
    assert s.fit(data, 3).indices == planted
    assert set(s.ranking_[:3]) == set(planted) and s.scores_.shape == (20,)


def test_variance_breaks_ties_by_index():
    data = PlacementData(np.ones((10, 6, 4)), np.zeros((6, 2)))
    assert VariancePlacement().fit(data, 4).indices == [0, 1, 2, 3]


# -- QR -------------------------------------------------------------------------------------


def test_qr_picks_the_informative_candidates_of_a_planted_low_rank_dataset():
    data = _planted_low_rank()
    s = QRPlacement()
    assert s.fit(data, 3).indices == INFORMATIVE
    assert sorted(s.ranking_[:3]) == INFORMATIVE
    assert sorted(s.ranking_) == list(range(12))  # a full ranking of the candidates
    # Random placements of 3 usually miss at least one of them: QR beats random here.
    hits = [
        set(RandomPlacement().fit(data, 3, seed=i).indices) == set(INFORMATIVE) for i in range(20)
    ]
    assert sum(hits) < 5


@pytest.mark.parametrize("planted", [True, False], ids=["planted", "full_rank"])
def test_qr_ranking_agrees_with_scipy_column_pivoting(planted):
    data = _planted_low_rank() if planted else _random_data(n=15, d=3, frames=200, seed=4)
    for channels, k in (("strain", data.dim), ("all", 2 * data.dim)):
        s = QRPlacement(channels=channels)
        s.fit(data, 5)
        x = s.feature_matrix(data)
        assert x.shape == (data.num_frames, data.num_candidates * k)
        _, _, pivots = scipy.linalg.qr(x, pivoting=True)
        np.testing.assert_array_equal(s.pivots_, pivots)
        assert list(s.ranking_) == _candidate_order(pivots, k)
        assert s.placement_.indices == sorted(_candidate_order(pivots, k)[:5])


def test_qr_feature_matrix_is_centred_strain_channels_candidate_major():
    data = _random_data(n=4, d=2, frames=30)
    x = QRPlacement().feature_matrix(data)
    r = data.readings.astype(np.float64)
    np.testing.assert_allclose(x[:, 2 * 3 + 1], r[:, 3, 1] - r[:, 3, 1].mean())
    np.testing.assert_allclose(x.mean(axis=0), 0.0, atol=1e-12)
    x_all = QRPlacement(channels="all").feature_matrix(data)
    np.testing.assert_allclose(x_all[:, 4 * 2 + 3], r[:, 2, 3] - r[:, 2, 3].mean())


def test_qr_uses_only_strain_by_default_so_noisy_strain_rate_does_not_win():
    data = _planted_low_rank(noisy_rate_candidate=5)
    assert QRPlacement().fit(data, 3).indices == INFORMATIVE
    # With every channel, the loud strain-rate noise of candidate 5 takes the first pivot.
    s_all = QRPlacement(channels="all")
    s_all.fit(data, 3)
    assert s_all.ranking_[0] == 5


def test_qr_subsamples_frames_deterministically():
    data = _random_data(n=5, frames=101)
    s = QRPlacement(max_frames=20)
    a = s.fit(data, 3)
    assert s.frames_used_ == 20 and a.settings["frames_used"] == 20
    assert s.feature_matrix(data).shape == (20, 10)
    assert QRPlacement(max_frames=20).fit(data, 3).indices == a.indices


# -- farthest point ------------------------------------------------------------------------


def test_farthest_point_spreads_more_than_random_and_is_deterministic():
    rng = np.random.default_rng(0)
    pos = rng.uniform(size=(60, 2))
    data = PlacementData(np.zeros((2, 60, 4)), pos, robot="toy")
    s = FarthestPointPlacement()
    p = s.fit(data, 6)
    assert FarthestPointPlacement().fit(data, 6, seed=5).indices == p.indices
    centre = int(np.argmin(np.linalg.norm(pos - pos.mean(axis=0), axis=1)))
    assert s.order_[0] == centre
    fps = _min_pairwise(pos[p.indices])
    rand = np.mean(
        [_min_pairwise(pos[RandomPlacement().fit(data, 6, seed=i).indices]) for i in range(20)]
    )
    assert fps > rand


def test_farthest_point_takes_the_two_ends_of_a_line_after_the_centre():
    pos = np.stack([np.linspace(0.0, 1.0, 11), np.zeros(11)], axis=1)  # centre is index 5
    s = FarthestPointPlacement()
    assert s.fit(PlacementData(np.zeros((1, 11, 4)), pos), 3).indices == [0, 5, 10]
    assert list(s.order_) == [5, 0, 10]  # tie between the ends -> lower index first


# -- manual ---------------------------------------------------------------------------------


def test_manual_round_trips_a_hand_written_json(tmp_path):
    data = _random_data(n=10)
    path = tmp_path / "mine.json"
    path.write_text('{"budget": 3, "indices": [8, 1, 4], "strategy": "manual"}')
    s = ManualPlacement(path)
    p = s.fit(data, 3)
    assert p.indices == [1, 4, 8] and p.strategy == "manual" and p.robot == "toy"
    np.testing.assert_allclose(p.rest_positions, data.rest_positions[[1, 4, 8]])
    assert p.settings["path"] == str(path)
    # Saved and loaded again (now with robot and rest positions), it still passes the checks.
    again = ManualPlacement(p.save(tmp_path / "again.json")).fit(data, 3)
    assert again.indices == p.indices and again.rest_positions == p.rest_positions


def test_manual_rejects_wrong_budget_out_of_range_and_other_robot(tmp_path):
    data = _random_data(n=10)
    path = tmp_path / "mine.json"
    path.write_text('{"budget": 3, "indices": [1, 4, 8], "strategy": "manual"}')
    with pytest.raises(ValueError, match=r"mine\.json: the placement has budget 3, but 4"):
        ManualPlacement(path).fit(data, 4)
    path.write_text('{"budget": 2, "indices": [1, 10], "strategy": "manual"}')
    with pytest.raises(ValueError, match=r"mine\.json: placement index 10 is out of range"):
        ManualPlacement(path).fit(data, 2)
    path.write_text('{"budget": 2, "indices": [1, 3], "strategy": "manual", "robot": "arm2d"}')
    with pytest.raises(ValueError, match=r"mine\.json: the placement is for robot 'arm2d'"):
        ManualPlacement(path).fit(data, 2)
    path.write_text(
        '{"budget": 1, "indices": [3], "strategy": "manual", "rest_positions": [[9.0, 9.0]]}'
    )
    with pytest.raises(ValueError, match=r"mine\.json: the rest positions in the file"):
        ManualPlacement(path).fit(data, 1)


def test_shipped_human_placements_of_the_gripper_are_valid():
    """examples/placements: the hand-written placements for the tactile tasks' manual baseline
    must match the grasp datasets' candidates (same robot, same rest positions)."""
    from pathlib import Path

    from softsense.data.grasp import GRIPPER_PARAMS, PROFILES
    from softsense.robots import make_robot
    from softsense.sensing import choose_candidates

    robot = make_robot("gripper2d", **GRIPPER_PARAMS)  # the grasp datasets' gripper
    n = PROFILES["quick"].candidates
    cand = choose_candidates(robot.num_particles, n, seed=0, exclude=robot.clamped_indices)
    data = PlacementData(
        readings=np.zeros((1, n, 4), np.float32), rest_positions=robot.x[cand], robot="gripper2d"
    )
    folder = Path(__file__).resolve().parents[1] / "examples" / "placements"
    files = sorted(folder.glob("grasp-*-tau*.json"))
    assert len(files) == 4
    for path in files:
        tau = int(path.stem.rsplit("tau", 1)[1])
        placement = ManualPlacement(path).fit(data, tau)
        assert len(placement.indices) == tau
        x = robot.x[cand][placement.indices]
        # Every sensor sits on an object-facing finger face (left finger x > 0.04, right < 0.2).
        assert np.all((x[:, 0] > 0.04) & (x[:, 0] < 0.06) | (x[:, 0] > 0.18) & (x[:, 0] < 0.2))
