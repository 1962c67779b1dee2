"""Train one proprioception run (`RunConfig`) and write its folder (see `layout`).

The data: frames of a motion store (`FrameDataset`), each candidate a point
``[strain (d), strain rate (d), rest position (d)]`` -- readings normalised with training-split
statistics, rest positions centred and scaled to unit RMS radius. The model:
`ProprioceptionVAE`. The placement: Algorithm 1 (``learned``, via `CoLearner`) or a fixed
strategy (`softsense.placement.baselines`) whose placement then trains the same network for
``epochs`` epochs. Every epoch is checkpointed; an interrupted run resumes at the next epoch
and ends with the numbers of an uninterrupted one.

Errors (see `layout`) are computed in eval mode (deterministic mask, latent mean). For the
learned method, the scores -- best validation epoch, minimum test error -- only count epochs
after the placement is fixed: before that the network reads more than tau sensors.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ..data.torch_datasets import FrameDataset
from ..models import ProprioceptionVAE, proprioception_loss
from ..placement import CoLearner, CoLearningConfig, Placement
from ..placement.baselines import ManualPlacement, PlacementData, make_strategy
from .config import RunConfig
from .layout import write_json

TRAVERSAL_VALUES = np.linspace(-1.0, 1.0, 5)  # the paper's Fig. 4 range of latent activations


@dataclass
class FrameSplits:
    """Points and targets of each split: ``points[s]`` (F, N, 3 d), ``targets[s]`` (F, N, 2 d)
    float32 tensors; ``rest`` (N, d) metres; ``position_std`` (d,) metres, the normalisation
    scale of the position targets (to report errors in mm)."""

    points: dict[str, torch.Tensor]
    targets: dict[str, torch.Tensor]
    readings_train: np.ndarray
    rest: np.ndarray
    dim: int
    position_std: np.ndarray
    target_norm: object
    reading_norm: object = None
    rest_scaled: np.ndarray | None = None


def load_frames(path: str, split_seed: int = 0) -> FrameSplits:
    """Load a motion store into train/val/test points and targets (split by trajectory)."""
    train = FrameDataset(path, "train", seed=split_seed)
    splits = {"train": train}
    for name in ("val", "test"):
        splits[name] = FrameDataset(path, name, splits=train.splits)
    rest = train.rest_positions.astype(np.float32)
    d = rest.shape[1]
    centred = rest - rest.mean(axis=0)
    scaled = centred / np.sqrt((centred**2).sum(axis=1).mean())
    rest_t = torch.from_numpy(scaled.astype(np.float32))
    points, targets = {}, {}
    for name, ds in splits.items():
        n = len(ds.readings)
        points[name] = torch.cat([ds.readings, rest_t.expand(n, *rest_t.shape)], dim=-1)
        targets[name] = ds.targets
    return FrameSplits(
        points,
        targets,
        train.readings.numpy(),
        rest,
        d,
        np.asarray(train.target_norm.std[:d], np.float64),
        train.target_norm,
        train.reading_norm,
        scaled.astype(np.float32),
    )


def fixed_placement(cfg: RunConfig, data: FrameSplits) -> Placement:
    """The placement of a non-learned method, from the training split only."""
    n = data.points["train"].shape[1]
    pdata = PlacementData(readings=data.readings_train, rest_positions=data.rest, robot=cfg.robot)
    if cfg.method == "manual":
        return ManualPlacement(cfg.manual).fit(pdata, cfg.budget, cfg.seed)
    if cfg.method == "full":
        return make_strategy("full").fit(pdata, n, cfg.seed)
    return make_strategy(cfg.method).fit(pdata, cfg.budget, cfg.seed)


def _errors(model, points, targets, mask=None, batch=256) -> float:
    """Mean squared error (normalised units) in eval mode."""
    model.eval()
    total = 0.0
    with torch.no_grad():
        for i in range(0, len(points), batch):
            recon, _, _ = model(points[i : i + batch], mask)
            total += float(((recon - targets[i : i + batch]) ** 2).sum())
    return total / max(targets.numel(), 1)


def _position_rmse_mm(model, data: FrameSplits, split: str) -> float:
    model.eval()
    d = data.dim
    with torch.no_grad():
        recon, _, _ = model(data.points[split])
    err = (recon - data.targets[split])[..., :d].numpy() * data.position_std
    return float(np.sqrt((err**2).mean()) * 1000.0)


def build_model(cfg: RunConfig, data: FrameSplits) -> ProprioceptionVAE:
    n = data.points["train"].shape[1]
    torch.manual_seed(cfg.seed)
    return ProprioceptionVAE(
        n,
        data.targets["train"].shape[1],
        data.dim,
        latent=cfg.latent,
        estimator=cfg.estimator,
        init_logit=float(np.log(cfg.init_theta / (1.0 - cfg.init_theta))),
    )


def train_run(
    cfg: RunConfig, folder: str | Path, progress: bool = False, stop_after: int | None = None
) -> dict | None:
    """Train (or resume) the run into ``folder``; returns its metrics, or None when
    ``stop_after`` epochs were trained in this call and the run is not finished (tests use it
    to interrupt a run)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / "config.json", asdict(cfg))
    torch.set_num_threads(1)  # one run per core; runs in parallel are the faster way to scale
    data = load_frames(cfg.data, cfg.split_seed)
    model = build_model(cfg, data)
    n = data.points["train"].shape[1]
    learned = cfg.method == "learned"
    budget = n if cfg.method == "full" else cfg.budget
    if budget > n:
        raise ValueError(f"budget {budget} exceeds the {n} candidates of {cfg.data}")
    colearn = CoLearningConfig(
        budget=budget,
        w_s=cfg.w_s,
        w_s_growth=cfg.w_s_growth,
        lr=cfg.lr,
        logit_lr=cfg.logit_lr,
        warmup_epochs=cfg.warmup_epochs if learned else 0,
        max_sparsify_epochs=cfg.max_sparsify_epochs,
        finetune_epochs=cfg.epochs,
        seed=cfg.seed,
    )
    mask = None
    if not learned:
        placement = fixed_placement(cfg, data)
        mask = torch.from_numpy(placement.mask(n))
    learner = CoLearner(model, _task_loss(cfg.w_r), colearn, fixed_mask=mask)
    curves = {k: [] for k in ("train_loss", "train_error", "val_error", "test_error", "phase")}
    ckpt = folder / "checkpoint.pt"
    start = time.perf_counter()
    elapsed = 0.0
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=False)
        learner.load_state_dict(state["learner"])
        curves, elapsed = state["curves"], state["elapsed"]
    x_train, y_train = data.points["train"], data.targets["train"]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(desc=f"{cfg.robot} {cfg.method} tau={cfg.budget} seed={cfg.seed}", unit="ep")
    trained = 0
    while not learner.done:
        perm = torch.randperm(len(x_train))
        batches = [
            (x_train[perm[i : i + cfg.batch_size]], y_train[perm[i : i + cfg.batch_size]])
            for i in range(0, len(x_train), cfg.batch_size)
        ]
        phase = learner.phase
        loss = learner.epoch(batches)
        rng = torch.get_rng_state()  # evaluation draws no random numbers, but keep it exact
        curves["train_loss"].append(loss)
        curves["phase"].append({"warmup": 0, "sparsify": 1}.get(phase, 2))
        for split in ("train", "val", "test"):
            curves[f"{split}_error"].append(_errors(model, data.points[split], data.targets[split]))
        torch.set_rng_state(rng)
        state = {
            "learner": learner.state_dict(),
            "curves": curves,
            "elapsed": elapsed + time.perf_counter() - start,
        }
        torch.save(state, ckpt.with_suffix(".tmp"))
        ckpt.with_suffix(".tmp").replace(ckpt)
        trained += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(phase=phase, val=f"{curves['val_error'][-1]:.4f}")
        if stop_after is not None and trained >= stop_after and not learner.done:
            if bar is not None:
                bar.close()
            return None
    if bar is not None:
        bar.close()
    wall = elapsed + time.perf_counter() - start
    return _finish(cfg, folder, model, learner, data, curves, wall)


def _task_loss(w_r: float):
    def loss(model, batch):
        return proprioception_loss(model, batch[0], batch[1], w_r)[0]

    return loss


def _finish(cfg, folder, model, learner, data, curves, wall) -> dict:
    placement = learner.placement(cfg.robot, cfg.method)
    placement.rest_positions = data.rest[placement.indices].round(6).tolist()
    if cfg.method != "learned":
        placement.settings = {"training": "fixed placement", "seed": cfg.seed}
    placement.save(folder / "placement.json")
    phase = np.asarray(curves["phase"])
    scored = np.nonzero(phase == 2)[0]  # epochs with the final placement
    val = np.asarray(curves["val_error"])[scored]
    test = np.asarray(curves["test_error"])[scored]
    best = int(scored[np.argmin(val)])
    metrics = {
        "min_test_error": float(test.min()),
        "test_error_at_best_val": float(curves["test_error"][best]),
        "best_val_error": float(curves["val_error"][best]),
        "best_epoch": best,
        "train_error": float(curves["train_error"][best]),
        "final_test_error": float(curves["test_error"][-1]),
        "epochs": len(phase),
        "wall_s": float(wall),
    }
    # The last epoch's network is the one saved; the report's pictures use it.
    metrics["test_position_rmse_mm"] = _position_rmse_mm(model, data, "test")
    metrics["contributions"] = contributions(model, data, placement.indices)
    if cfg.method == "learned":
        metrics["converged"] = bool(learner.converged)
        metrics["phase1_epochs"] = int(learner.phase1_epochs)
        metrics["padded"] = int(learner.padded)
        np.save(folder / "theta.npy", np.stack(learner.thetas).astype(np.float32))
    write_json(folder / "curves.json", curves)
    write_json(folder / "metrics.json", metrics)
    np.savez(folder / "latent_traversal.npz", **latent_traversal(model, data))
    np.savez(
        folder / "normalization.npz",
        reading_mean=data.reading_norm.mean,
        reading_std=data.reading_norm.std,
        target_mean=data.target_norm.mean,
        target_std=data.target_norm.std,
        rest_scaled=data.rest_scaled,
    )
    write_json(
        folder / "model.json",
        {
            "num_candidates": int(model.select.logits.numel()),
            "num_targets": int(model.num_targets),
            "dim": int(model.dim),
            "latent": int(model.latent),
            "estimator": cfg.estimator,
        },
    )
    torch.save(model.state_dict(), folder / "model.pt")
    (folder / "checkpoint.pt").unlink(missing_ok=True)
    (folder / "done").write_text("")
    return metrics


def contributions(model, data: FrameSplits, indices: list[int]) -> list[float]:
    """Fig. 4: test error with each selected sensor in turn switched off (``indices`` order)."""
    n = data.points["test"].shape[1]
    out = []
    for k in indices:
        mask = torch.zeros(n)
        mask[[i for i in indices if i != k]] = 1.0
        out.append(_errors(model, data.points["test"], data.targets["test"], mask))
    return out


def latent_traversal(model, data: FrameSplits) -> dict[str, np.ndarray]:
    """Decode one-hot latents scaled by `TRAVERSAL_VALUES`: ``positions`` (latent, steps, N_t, d)
    in metres -- the decoded positions relative to the centre of mass, placed at the rest
    pose's centre (the mean of the candidates' rest positions, which are a uniform sample of
    equal-mass particles) so they overlay ``rest`` (N_t, d) --, ``velocities`` relative to the
    centre of mass's velocity in m/s, and ``values``."""
    model.eval()
    d = data.dim
    eye = torch.eye(model.latent)
    z = (eye[:, None, :] * torch.from_numpy(TRAVERSAL_VALUES).float()[None, :, None]).reshape(
        -1, model.latent
    )
    with torch.no_grad():
        out = model.decode(z).numpy()
    state = data.target_norm.inverse(out).reshape(model.latent, len(TRAVERSAL_VALUES), -1, 2 * d)
    return {
        "positions": (state[..., :d] + data.rest.mean(axis=0)).astype(np.float32),
        "velocities": state[..., d:].astype(np.float32),
        "values": TRAVERSAL_VALUES,
        "rest": data.rest,
    }
