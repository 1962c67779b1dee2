"""Reference predictors (mean, 1-NN, ridge) and the proprioception error breakdown (issue 17):
planted problems with known answers, then every reference in a finished run's metrics."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from softsense.data import generate
from softsense.experiments import RunConfig
from softsense.experiments.references import (
    ALPHAS,
    REFERENCES,
    ReferenceProblem,
    evaluate,
    fit_mean,
    fit_nn1,
    fit_ridge,
    rotated_onto,
    state_breakdown,
)
from softsense.experiments.train import train_run

from .run_helpers import tiny_run

SPLITS = ("train", "val", "test")
BREAKDOWN = (
    "position_rmse_mm",
    "velocity_rmse_mm_s",
    "position_error",
    "velocity_error",
    "body_position_rmse_mm",
)


def _rotation(dim: int, angle: float, axis: np.ndarray | None = None) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    if dim == 2:
        return np.array([[c, -s], [s, c]])
    k = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * cross + (1 - c) * cross @ cross  # Rodrigues


def _bodies(dim: int, frames: int = 4, n: int = 30, seed: int = 0) -> np.ndarray:
    """(frames, n, dim) asymmetric point clouds centred on their mean (m)."""
    x = np.random.default_rng(seed).normal(size=(frames, n, dim)) * np.arange(1, dim + 1) * 0.05
    return x - x.mean(axis=1, keepdims=True)


@pytest.mark.parametrize("dim", [2, 3])
def test_a_rigidly_rotated_prediction_has_no_body_frame_error(dim):
    truth = _bodies(dim)
    rng = np.random.default_rng(1)
    rotations = [_rotation(dim, a, rng.normal(size=3)) for a in (0.3, -1.0, 2.0, 0.7)]
    predicted = np.stack([x @ r.T for x, r in zip(truth, rotations)])
    np.testing.assert_allclose(rotated_onto(predicted, truth), truth, atol=1e-12)
    # as normalised [x, v] states: the velocities exact, the normaliser non-trivial
    mean = np.r_[np.full(dim, 0.01), np.zeros(dim)]
    std = np.r_[np.full(dim, 0.2), np.full(dim, 0.5)]
    vel = np.random.default_rng(2).normal(size=truth.shape)
    to_state = lambda x: np.concatenate([(x - mean[:dim]) / std[:dim], vel], axis=-1)  # noqa: E731
    out = state_breakdown(to_state(predicted), to_state(truth), mean, std, dim)
    assert out["body_position_rmse_mm"] < 1e-9
    assert out["position_rmse_mm"] > 10.0  # the world frame sees the rotation
    assert out["velocity_rmse_mm_s"] == 0.0 and out["velocity_error"] == 0.0


@pytest.mark.parametrize("dim", [2, 3])
def test_a_mirror_image_is_not_removed(dim):
    truth = _bodies(dim)
    mirrored = truth * np.r_[-1.0, np.ones(dim - 1)]  # x -> -x: determinant -1
    body = rotated_onto(mirrored, truth)
    world_rms = np.sqrt(np.mean((mirrored - truth) ** 2))
    body_rms = np.sqrt(np.mean((body - truth) ** 2))
    assert body_rms > 0.2 * world_rms and body_rms > 1e-3
    # every result is a proper rotation of the prediction: lengths and handedness kept
    np.testing.assert_allclose(np.linalg.norm(body, axis=-1), np.linalg.norm(mirrored, axis=-1))
    # a rotation never does worse than none (the identity is one)
    assert body_rms <= world_rms + 1e-12


def test_the_breakdown_splits_positions_from_velocities_in_mm():
    dim, rng = 2, np.random.default_rng(3)
    truth = rng.normal(size=(5, 7, 2 * dim))
    predicted = truth.copy()
    predicted[..., 0] += 0.5  # normalised position error in x only
    predicted[..., dim + 1] -= 2.0  # and velocity error in v_y
    std = np.array([0.01, 0.02, 0.3, 0.4])  # m, m, m/s, m/s
    out = state_breakdown(predicted, truth, np.zeros(2 * dim), std, dim)
    assert out["position_error"] == pytest.approx(0.25 / 2)
    assert out["velocity_error"] == pytest.approx(4.0 / 2)
    # the task's error is the mean of the two (equally many channels)
    assert np.mean((predicted - truth) ** 2) == pytest.approx(
        (out["position_error"] + out["velocity_error"]) / 2
    )
    assert out["position_rmse_mm"] == pytest.approx(np.sqrt(0.5**2 * 0.01**2 / 2) * 1000)
    assert out["velocity_rmse_mm_s"] == pytest.approx(np.sqrt(2.0**2 * 0.4**2 / 2) * 1000)


# ----------------------------------------------------------------------------- predictors


def _lookup_problem(seed: int = 0) -> tuple[ReferenceProblem, np.ndarray]:
    """A planted lookup: 40 training frames of 10 sensors x 2 channels, targets a nonlinear
    function of sensors 2 and 7 only; validation and test frames are training frames with a
    tiny perturbation of every reading."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(40, 10, 2)).astype(np.float32)

    def f(x):
        return np.stack([np.sin(3 * x[:, 2, 0]) * x[:, 7, 1], x[:, 2, 1] ** 3], axis=1)

    pick = {"val": rng.choice(40, 12), "test": rng.choice(40, 15)}
    features = {"train": x} | {
        k: x[p] + 1e-4 * rng.normal(size=x[p].shape) for k, p in pick.items()
    }
    features = {k: v.astype(np.float32) for k, v in features.items()}
    targets = {"train": f(x)} | {k: f(x)[p] for k, p in pick.items()}
    return ReferenceProblem(features, targets), x


def test_nn1_scores_zero_on_its_training_split_and_recovers_a_planted_lookup():
    problem, _ = _lookup_problem()
    for indices in (None, [2, 7], [7, 2, 4]):
        ref = fit_nn1(problem, indices)
        assert ref.error(problem, "train") == 0.0
        assert ref.error(problem, "test") == 0.0  # each test frame finds its training twin
    assert fit_mean(problem).error(problem, "test") > 0.05  # what no sensors get
    # the lookup fails on sensors that do not tell the twins apart
    constant = replace(problem, features={k: v * 0 for k, v in problem.features.items()})
    assert fit_nn1(constant, [0, 1]).error(constant, "test") > 0.05


def test_the_mean_predictor_is_the_training_mean_or_majority():
    problem, _ = _lookup_problem()
    ref = fit_mean(problem)
    np.testing.assert_allclose(
        ref.predict(problem.features["test"]),
        np.broadcast_to(problem.targets["train"].mean(axis=0), problem.targets["test"].shape),
        rtol=1e-12,
    )
    assert ref.sensors == 0
    labels = np.array([2, 0, 2, 1, 2, 0])
    targets = {"train": labels, "val": labels[:2], "test": np.array([2, 1, 1])}
    classes = ReferenceProblem(
        {s: np.zeros((len(y), 3, 2), np.float32) for s, y in targets.items()},
        targets,
        classify=True,
    )
    majority = fit_mean(classes)
    assert majority.predict(classes.features["test"]).tolist() == [2, 2, 2]
    assert majority.error(classes, "test") == pytest.approx(2 / 3)  # the error rate


def _linear_problem(seed: int = 0, noise: float = 0.0) -> tuple[ReferenceProblem, list[int]]:
    """Targets (samples, 6) = readings of sensors [1, 4, 5] (2 channels each) @ W + b, plus
    ``noise``; 12 sensors, 200 / 60 / 60 samples."""
    rng = np.random.default_rng(seed)
    w, b = rng.normal(size=(6, 6)), rng.normal(size=6)
    chosen = [1, 4, 5]
    features, targets = {}, {}
    for split, n in zip(SPLITS, (200, 60, 60)):
        x = rng.normal(size=(n, 12, 2)).astype(np.float32)
        features[split] = x
        targets[split] = x[:, chosen].reshape(n, -1) @ w + b + noise * rng.normal(size=(n, 6))
    return ReferenceProblem(features, targets), chosen


def test_ridge_recovers_a_planted_linear_map():
    problem, chosen = _linear_problem()
    ref = fit_ridge(problem, chosen)
    assert ref.error(problem, "test") < 1e-4 and ref.alpha == min(ALPHAS)
    assert fit_ridge(problem, [0, 2, 3]).error(problem, "test") > 1.0  # the wrong sensors


def test_ridge_chooses_alpha_on_validation_and_never_reads_the_test_split():
    problem, chosen = _linear_problem(seed=1, noise=3.0)
    problem.features["train"] = problem.features["train"][:12]  # few noisy samples: shrink
    problem.targets["train"] = problem.targets["train"][:12]
    ref = fit_ridge(problem, chosen)
    val = {a: fit_ridge(problem, chosen, alphas=(a,)).error(problem, "val") for a in ALPHAS}
    assert ref.alpha == min(val, key=val.get) and ref.alpha > min(ALPHAS)
    # a corrupted test split changes neither the choice nor the validation error
    broken = replace(
        problem,
        features=problem.features | {"test": np.full_like(problem.features["test"], np.nan)},
        targets=problem.targets | {"test": np.full_like(problem.targets["test"], 1e9)},
    )
    again = fit_ridge(broken, chosen)
    assert again.alpha == ref.alpha
    assert again.error(broken, "val") == ref.error(problem, "val")


def test_ridge_classifier_separates_planted_linear_classes():
    rng = np.random.default_rng(4)
    features, targets = {}, {}
    for split, n in zip(SPLITS, (150, 50, 50)):
        y = rng.integers(0, 4, n)
        x = rng.normal(size=(n, 8, 3))
        x[:, 3] += 4.0 * np.eye(4)[y, :3]  # class k < 3 lifts channel k of sensor 3,
        x[:, 6, 0] += 4.0 * (y == 3)  # class 3 channel 0 of sensor 6
        features[split], targets[split] = x.astype(np.float32), y
    problem = ReferenceProblem(features, targets, classify=True)
    out = evaluate(problem, [3, 6])
    assert out["ridge_tau"]["test_error"] < 0.05  # one-vs-all separable classes
    assert fit_ridge(problem, [0, 1]).error(problem, "test") > 0.4  # sensors without the class
    assert out["mean"]["test_error"] > 0.4
    assert list(out) == list(REFERENCES)
    assert {k: v["sensors"] for k, v in out.items()} == {
        "mean": 0, "nn1_tau": 2, "nn1_all": 8, "ridge_tau": 2, "ridge_all": 8
    }  # fmt: skip
    # ridge on every candidate is ridge on the full placement, the same chosen alpha
    every = fit_ridge(problem, list(range(8)))
    assert out["ridge_all"]["alpha"] == every.alpha
    assert out["ridge_all"]["test_error"] == every.error(problem, "test")


def test_nn1_on_every_candidate_is_nn1_tau_of_the_full_placement():
    problem, _ = _lookup_problem(seed=5)
    full = evaluate(problem, list(range(problem.num_candidates)))
    assert full["nn1_tau"]["test_error"] == full["nn1_all"]["test_error"]
    assert full["nn1_tau"]["val_error"] == full["nn1_all"]["val_error"]


# ----------------------------------------------------------------------------- runs


def test_every_run_scores_the_references_and_its_own_breakdown(motion_store, tmp_path):
    runs = {m: train_run(tiny_run(motion_store, m), tmp_path / m) for m in ("random", "qr")}
    for method, metrics in runs.items():
        refs = metrics["references"]
        assert list(refs) == list(REFERENCES)
        for name, entry in refs.items():
            for key in ("test_error", "val_error", *BREAKDOWN):
                assert np.isfinite(entry[key]) and entry[key] >= 0, (method, name, key)
            # the body frame never does worse than the world frame (no rotation is one)
            assert entry["body_position_rmse_mm"] <= entry["position_rmse_mm"] + 1e-9
            # the headline error is the mean of the position and velocity errors
            assert entry["test_error"] == pytest.approx(
                (entry["position_error"] + entry["velocity_error"]) / 2, rel=1e-6
            )
        assert refs["nn1_tau"]["sensors"] == refs["ridge_tau"]["sensors"] == 3
        assert refs["nn1_all"]["sensors"] == 32 and refs["mean"]["sensors"] == 0
        # the network's own breakdown, beside its headline
        for key in BREAKDOWN:
            assert np.isfinite(metrics[f"test_{key}"]), key
        assert metrics["test_body_position_rmse_mm"] <= metrics["test_position_rmse_mm"] + 1e-9
    # what does not read the placement is the same for every method of one data, seed, split
    for name in ("mean", "nn1_all"):
        assert runs["random"]["references"][name] == runs["qr"]["references"][name], name


def test_the_network_breakdown_matches_its_headline_error(motion_store, tmp_path):
    metrics = train_run(tiny_run(motion_store, "random"), tmp_path / "run")
    assert metrics["model_epoch"] == metrics["best_epoch"]
    assert metrics["test_error_at_best_val"] == pytest.approx(
        (metrics["test_position_error"] + metrics["test_velocity_error"]) / 2, rel=1e-5
    )


@pytest.mark.parametrize("kind", ["grasp-shape", "grasp-stiffness"])
def test_tactile_runs_score_the_references_with_their_own_error(kind, tmp_path):
    store = str(tmp_path / f"{kind}.zarr")
    generate(kind, store, profile="smoke", workers=1, progress=False)
    cfg = RunConfig(
        robot="gripper2d", method="random", budget=5, seed=0, data=store, task=kind, epochs=1,
        warmup_epochs=1, max_sparsify_epochs=1, split_seed=0,
    )  # fmt: skip
    refs = train_run(cfg, tmp_path / "run")["references"]
    assert list(refs) == list(REFERENCES)
    for name, entry in refs.items():
        assert np.isfinite(entry["test_error"]) and np.isfinite(entry["val_error"]), name
        assert "position_rmse_mm" not in entry  # the breakdown is proprioception's
        if kind == "grasp-shape":  # error rates
            assert 0.0 <= entry["test_error"] <= 1.0 and 0.0 <= entry["val_error"] <= 1.0
    assert refs["ridge_tau"]["alpha"] in ALPHAS and refs["nn1_all"]["sensors"] == 64
