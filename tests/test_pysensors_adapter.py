"""`SoftsenseSSPOR`, the PySensors-compatible adapter (issue 18, item 3): checked against
PySensors' own ``SSPOR`` on the same matrices -- a planted low-rank snapshot matrix and the
readings of a short rollout -- and against the softsense strategies it wraps."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest
from pysensors.basis import SVD
from pysensors.reconstruction import SSPOR

from softsense.placement import Placement, PlacementData, make_strategy
from softsense.placement.pysensors_adapter import SoftsenseSSPOR
from softsense.sensing import choose_candidates, record_readings

from .conftest import block_scene

RANK = 4


def planted(samples: int = 80, features: int = 40, rank: int = RANK, seed: int = 0) -> np.ndarray:
    """(samples, features) float64 matrix of exact rank ``rank``, well separated singular values
    (10, 5, 2.5, ...) and nothing after them."""
    rng = np.random.default_rng(seed)
    u = np.linalg.qr(rng.normal(size=(samples, rank)))[0]
    v = np.linalg.qr(rng.normal(size=(features, rank)))[0]
    return (u * (10.0 / 2.0 ** np.arange(rank))) @ v.T


@pytest.fixture(scope="module")
def rollout() -> tuple[np.ndarray, np.ndarray]:
    """Real readings: the 2D block of conftest, 20 candidates, 120 actuated steps read every
    second step -> readings (60, 20, 4) and the candidates' rest positions (20, 2), m."""
    model, state0 = block_scene(2, res=12, dt=2e-4)
    cand = choose_candidates(model.num_particles, n=20, seed=1)
    t = np.arange(120)[:, None]
    act = 0.8 * np.concatenate([np.sin(0.3 * t), np.cos(0.2 * t)], axis=1)
    readings = record_readings(model, state0, act, cand, every=2)
    return readings, state0.x.numpy()[cand]


def _matrix(kind: str, rollout) -> np.ndarray:
    if kind == "planted":
        return planted()
    readings = rollout[0]
    return readings.reshape(len(readings), -1)  # (60, 80): every channel a feature


@pytest.fixture(params=["planted", "rollout"])
def matrix(request, rollout) -> np.ndarray:
    return _matrix(request.param, rollout)


def _sspor_predict(sspor: SSPOR, x: np.ndarray, **kw) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SSPOR warns when noise is None
        return sspor.predict(x, **kw)


# (matrix, modes r, sensors k): k below, at and above r; the planted matrix has rank 4, so
# its modes beyond the 4th are rounding noise that no two SVDs agree on (not compared).
QR_CASES = [
    ("planted", 4, 2),
    ("planted", 4, 4),
    ("planted", 3, 9),
    ("rollout", 4, 3),
    ("rollout", 8, 8),
    ("rollout", 8, 5),
    ("rollout", 12, 20),
]


@pytest.mark.parametrize("kind, modes, k", QR_CASES)
def test_qr_selects_and_predicts_what_sspor_does(kind, modes, k, rollout):
    """Same basis, same number of modes, same seed: the same sensors in the same order (beyond
    the r-th too: both shuffle those with default_rng(seed)) and the same reconstruction."""
    matrix = _matrix(kind, rollout)
    ours = SoftsenseSSPOR("qr", n_sensors=k, basis_modes=modes, seed=3).fit(matrix)
    ref = SSPOR(basis=SVD(n_basis_modes=modes), n_sensors=k).fit(matrix, seed=3)
    np.testing.assert_array_equal(ours.get_selected_sensors(), ref.get_selected_sensors())
    np.testing.assert_array_equal(ours.selected_sensors, ref.selected_sensors)
    np.testing.assert_array_equal(ours.all_sensors, ref.all_sensors)
    x = matrix[:, ref.get_selected_sensors()]
    pred = ours.predict(x)
    np.testing.assert_allclose(pred, ref.predict(x, method="unregularized"), rtol=0, atol=1e-8)
    np.testing.assert_allclose(
        ours.predict(x, method=None, noise=0.1),
        _sspor_predict(ref, x, noise=0.1),
        rtol=0,
        atol=1e-8,
    )
    assert ours.score(matrix) == pytest.approx(ref.score(matrix), abs=1e-10)
    np.testing.assert_allclose(
        ours.reconstruction_error(matrix), ref.reconstruction_error(matrix), rtol=0, atol=1e-10
    )
    np.testing.assert_allclose(ours.singular_values, ref.singular_values, rtol=1e-8)
    # 1e-8 is tight: one sensor swapped for the next in the ranking reconstructs differently.
    swapped = ours.get_all_sensors()[list(range(k - 1)) + [k]]
    other = ref.basis_matrix_ @ np.linalg.lstsq(ref.basis_matrix_[swapped], matrix[:, swapped].T)[0]
    if k < modes:  # with k >= r exact on the planted matrix, so only below the rank
        assert np.abs(other.T - pred).max() > 1e-4


def test_identity_basis_is_pysensors_default(matrix):
    """``basis_modes=None``: SSPOR() with its Identity basis (every sample a mode)."""
    ours = SoftsenseSSPOR("qr", n_sensors=6, seed=1).fit(matrix)
    ref = SSPOR(n_sensors=6).fit(matrix, seed=1)
    np.testing.assert_array_equal(ours.all_sensors, ref.all_sensors)
    np.testing.assert_array_equal(ours.basis_matrix_, ref.basis_matrix_)
    x = matrix[:5, ours.selected_sensors]
    np.testing.assert_allclose(ours.predict(x), ref.predict(x, method="unregularized"), atol=1e-8)


def test_set_number_of_sensors_is_sspors():
    x = planted()
    ours = SoftsenseSSPOR("qr", n_sensors=2, basis_modes=RANK).fit(x)
    ref = SSPOR(basis=SVD(n_basis_modes=RANK), n_sensors=2).fit(x, seed=0)
    ours.set_number_of_sensors(6)
    ref.set_number_of_sensors(6)
    np.testing.assert_array_equal(ours.selected_sensors, ref.selected_sensors)
    assert ours.placement_.indices == sorted(ref.selected_sensors.tolist())
    fresh = SoftsenseSSPOR("qr", n_sensors=6, basis_modes=RANK).fit(x)
    assert ours.placement_ == fresh.placement_


@pytest.mark.parametrize("modes", [RANK, None])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_sensors_reconstruct_a_planted_rank_r_matrix_exactly(modes, seed):
    """k >= r random features determine the r coordinates of a rank-r state: the least-squares
    reconstruction is exact (to rounding); below the rank it cannot be."""
    x = planted()
    for k in (RANK, RANK + 3):
        model = SoftsenseSSPOR("random", n_sensors=k, basis_modes=modes, seed=seed).fit(x)
        assert len(model.selected_sensors) == k
        pred = model.predict(x[:, model.selected_sensors])
        np.testing.assert_allclose(pred, x, rtol=0, atol=1e-10)
        assert model.score(x) > -1e-10
    low = SoftsenseSSPOR("random", n_sensors=RANK - 1, basis_modes=modes, seed=seed).fit(x)
    assert np.abs(low.predict(x[:, low.selected_sensors]) - x).max() > 1e-2


def test_channels_group_a_candidates_features(rollout):
    """channels=C: readings (frames, N, C) -> X = readings.reshape(frames, N * C); a candidate is
    chosen whole, in the order its first channel appears in the feature-level QR ranking."""
    readings, rest = rollout
    frames, n, c = readings.shape
    x = readings.reshape(frames, n * c)
    grouped = SoftsenseSSPOR("qr", n_sensors=3, basis_modes=8, channels=c).fit(x, rest)
    flat = SoftsenseSSPOR("qr", n_sensors=n * c, basis_modes=8).fit(x)
    order = list(dict.fromkeys((flat.get_selected_sensors() // c).tolist()))
    np.testing.assert_array_equal(grouped.selected_candidates, order[:3])
    expected = (np.asarray(order[:3])[:, None] * c + np.arange(c)).ravel()
    np.testing.assert_array_equal(grouped.get_selected_sensors(), expected)
    p = grouped.placement_
    assert p.indices == sorted(order[:3]) and p.strategy == "qr"
    np.testing.assert_allclose(p.rest_positions, rest[p.indices])
    assert grouped.predict(x[:, expected]).shape == (frames, n * c)


STRATEGY_SETTINGS = {
    "random": {},
    "variance": {},
    "farthest_point": {},
    "ridge_greedy": {"alpha": 0.5},
    "full": {},
    "manual": None,  # filled with a file in the test
    "learned": {
        "epochs": 3,
        "warmup_epochs": 1,
        "max_sparsify_epochs": 20,
        "batch_size": 16,
        "hidden": (16, 16),
    },
}


@pytest.mark.parametrize("name", sorted(STRATEGY_SETTINGS))
def test_every_strategy_is_the_softsense_strategy_on_the_same_data(name, rollout, tmp_path):
    """Any name goes through make_strategy: on softsense readings (channels = 2 d, their rest
    positions) the adapter's placement is the strategy's own on PlacementData(readings, rest,
    targets = the readings), and its predict reconstructs from exactly those candidates."""
    readings, rest = rollout
    frames, n, c = readings.shape
    budget = n if name == "full" else 4
    settings = STRATEGY_SETTINGS[name]
    if name == "manual":
        path = Placement([1, 5, 8, 13], 4, "manual").save(tmp_path / "mine.json")
        settings = {"path": path}
    x = readings.reshape(frames, n * c)
    model = SoftsenseSSPOR(name, n_sensors=budget, basis_modes=6, seed=2, channels=c, **settings)
    model.fit(x, rest, robot="block")
    data = PlacementData(readings, rest, "block", targets=readings.reshape(frames, -1))
    direct = make_strategy(name, **settings).fit(data, budget, seed=2)
    assert model.placement_.indices == direct.indices
    assert sorted(model.selected_candidates.tolist()) == direct.indices
    assert model.placement_.robot == "block" and model.placement_.strategy == name
    chosen = model.get_selected_sensors()
    assert sorted(set(chosen // c)) == direct.indices and len(chosen) == budget * c
    psi = model.basis_matrix_
    expected = psi @ np.linalg.lstsq(psi[chosen], x[:, chosen].T)[0]
    np.testing.assert_allclose(model.predict(x[:, chosen]), expected.T, atol=1e-10)


def test_selection_order_is_the_strategys_order():
    """get_selected_sensors lists sensors best first, like PySensors: ridge_greedy's order of
    addition, variance's ranking (not the sorted placement)."""
    x = planted(seed=4)
    greedy = SoftsenseSSPOR("ridge_greedy", n_sensors=5, basis_modes=RANK).fit(x)
    np.testing.assert_array_equal(greedy.selected_sensors, greedy.strategy_.order_)
    var = SoftsenseSSPOR("variance", n_sensors=5).fit(x)
    np.testing.assert_array_equal(var.selected_sensors, np.argsort(-x.var(axis=0))[:5])
    np.testing.assert_array_equal(var.all_sensors, var.strategy_.ranking_)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda x: SoftsenseSSPOR().fit(x.reshape(20, 4, 40)), r"\(n_samples, n_features\)"),
        (lambda x: SoftsenseSSPOR().fit(x[0]), r"\(n_samples, n_features\)"),
        (lambda x: SoftsenseSSPOR(channels=3).fit(x), "not a multiple of channels=3"),
        (lambda x: SoftsenseSSPOR(n_sensors=41).fit(x), "exceeds the 40 candidates"),
        (lambda x: SoftsenseSSPOR(basis_modes=81).fit(x), "basis_modes=81 exceeds"),
        (lambda x: SoftsenseSSPOR(n_sensors=0), "n_sensors must be a positive integer"),
        (lambda x: SoftsenseSSPOR(basis_modes=2.5), "basis_modes must be a positive integer"),
        (lambda x: SoftsenseSSPOR("nearest"), "unknown placement strategy 'nearest'"),
        (lambda x: SoftsenseSSPOR("qr", channels="all"), "channels must be a positive integer"),
        (lambda x: SoftsenseSSPOR("qr", max_frames=10), "takes no settings"),
        (lambda x: SoftsenseSSPOR().predict(x[:, :5]), "not fitted yet"),
        (lambda x: SoftsenseSSPOR().fit(x).predict(x[:, :4]), r"the 5 selected sensors"),
        (lambda x: SoftsenseSSPOR().fit(x).score(x[:, :39]), "has 39 features"),
        (lambda x: SoftsenseSSPOR().fit(x).reconstruction_error(x, [0, 2]), "sensor_range"),
        (lambda x: SoftsenseSSPOR().fit(x, np.zeros((39, 2))), r"rest_positions must be \(N=40"),
        (lambda x: SoftsenseSSPOR(channels=4).fit(x, np.zeros((10, 1))), "exceeds the 2 d = 2"),
        (lambda x: SoftsenseSSPOR().fit(np.where(x == x[3, 5], np.nan, x)), "finite"),
        (lambda x: SoftsenseSSPOR("random").fit(x).set_number_of_sensors(6), "refit"),
    ],
)
def test_bad_input_is_one_line(make, match):
    with pytest.raises(ValueError, match=match) as e:
        make(planted())
    assert "\n" not in str(e.value)


def test_the_adapter_imports_and_fits_without_torch():
    """Non-learned strategies need neither torch nor warp (nor PySensors itself)."""
    code = (
        "import sys, numpy as np\n"
        "from softsense.placement.pysensors_adapter import SoftsenseSSPOR\n"
        "x = np.random.default_rng(0).normal(size=(30, 12))\n"
        "for name in ('qr', 'random', 'variance', 'farthest_point', 'ridge_greedy'):\n"
        "    m = SoftsenseSSPOR(name, n_sensors=3, basis_modes=4).fit(x)\n"
        "    m.predict(x[:, m.selected_sensors]); m.score(x)\n"
        "print(*(k in sys.modules for k in ('torch', 'warp', 'pysensors')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False", "False"]
