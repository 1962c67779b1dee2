"""Train one run (`RunConfig`) of any task (`tasks`) and write its folder (see `layout`).

The placement: Algorithm 1 (``learned``, via `CoLearner`) or a fixed strategy
(`softsense.placement.baselines`, fitted on the training split only) whose placement then
trains the same network for `RunConfig.fixed_epochs` epochs (as many as a learned run may train
in all). Every epoch is checkpointed; an interrupted run resumes at the next epoch and ends
with the numbers of an uninterrupted one.

Errors are computed in eval mode (deterministic mask, latent mean) on every split after every
epoch. For the learned method, the scores -- best validation epoch, minimum test error -- only
count epochs after the placement is fixed: before that the network reads more than tau sensors.

The network a run keeps (``model.pt``, and everything computed from it: the task's pictures
and predictions, the sensor contributions, an export) is the one of the best-validation epoch,
the epoch whose test error is the headline ``test_error_at_best_val`` -- early stopping on the
validation split. The last epoch's network is kept only as ``final_test_error``: a fixed
placement trains as long as a learned run may, often long past its best epoch.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from ..placement import CoLearner, CoLearningConfig, Placement
from ..placement.baselines import ManualPlacement, PlacementData, make_strategy
from .config import RunConfig
from .layout import write_json
from .tasks import TaskData, latent_traversal, make_task

__all__ = ["fixed_placement", "latent_traversal", "load_task_data", "train_run"]


def load_task_data(cfg: RunConfig) -> TaskData:
    """The run's data, split by trajectory with ``cfg.split_seed``."""
    return make_task(cfg.task).load(cfg)


def fixed_placement(cfg: RunConfig, data: TaskData) -> Placement:
    """The placement of a non-learned method, from the training split only."""
    n = data.num_candidates
    pdata = PlacementData(readings=data.readings_train, rest_positions=data.rest, robot=cfg.robot)
    if cfg.method == "manual":
        return ManualPlacement(cfg.manual).fit(pdata, cfg.budget, cfg.seed)
    if cfg.method == "full":
        return make_strategy("full").fit(pdata, n, cfg.seed)
    return make_strategy(cfg.method).fit(pdata, cfg.budget, cfg.seed)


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
    task = make_task(cfg.task)
    data = task.load(cfg)
    if cfg.noise > 0:
        _noisy_eval_splits(data, cfg)
    n = data.num_candidates
    torch.manual_seed(cfg.seed)
    model = task.build(cfg, data, float(np.log(cfg.init_theta / (1.0 - cfg.init_theta))))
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
        finetune_epochs=cfg.epochs if learned else cfg.fixed_epochs,
        seed=cfg.seed,
        rounding=cfg.rounding,
        greedy_pool=cfg.greedy_pool,
    )
    mask = None
    if not learned:
        mask = torch.from_numpy(fixed_placement(cfg, data).mask(n))
    score = _training_score(task, model, data) if learned else None
    learner = CoLearner(model, task.loss(cfg), colearn, fixed_mask=mask, score=score)
    curves = {k: [] for k in ("train_loss", "train_error", "val_error", "test_error", "phase")}
    ckpt = folder / "checkpoint.pt"
    start = time.perf_counter()
    elapsed = 0.0
    best: dict | None = None  # {"epoch", "val", "model"} of the best-validation scored epoch
    if ckpt.exists():
        state = torch.load(ckpt, weights_only=False)
        learner.load_state_dict(state["learner"])
        curves, elapsed, best = state["curves"], state["elapsed"], state.get("best")
    x_train, y_train = data.points["train"], data.targets["train"]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(desc=f"{cfg.problem} {cfg.method} tau={cfg.budget} seed={cfg.seed}", unit="ep")
    trained = 0
    while not learner.done:
        perm = torch.randperm(len(x_train))
        batches = [
            (
                _noisy(x_train[perm[i : i + cfg.batch_size]], cfg),
                y_train[perm[i : i + cfg.batch_size]],
            )
            for i in range(0, len(x_train), cfg.batch_size)
        ]
        phase = learner.phase
        loss = learner.epoch(batches)
        rng = torch.get_rng_state()  # evaluation draws no random numbers, but keep it exact
        curves["train_loss"].append(loss)
        curves["phase"].append({"warmup": 0, "sparsify": 1}.get(phase, 2))
        for split in ("train", "val", "test"):
            curves[f"{split}_error"].append(
                task.error(model, data.points[split], data.targets[split])
            )
        torch.set_rng_state(rng)
        best = _better(best, curves, model)
        state = {
            "learner": learner.state_dict(),
            "curves": curves,
            "elapsed": elapsed + time.perf_counter() - start,
            "best": best,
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
    return _finish(cfg, folder, task, model, learner, data, curves, wall, best)


def _better(best: dict | None, curves: dict, model: torch.nn.Module) -> dict | None:
    """``best`` updated with the epoch just logged in ``curves``: kept if it is scored (trained
    with the final placement, phase 2) and its validation error is strictly lower -- the first
    minimum, as `numpy.argmin` picks it in `_finish`. The state dict is copied, not referenced,
    since training goes on updating the model in place."""
    epoch = len(curves["phase"]) - 1
    val = curves["val_error"][epoch]
    if curves["phase"][epoch] != 2 or (best is not None and val >= best["val"]):
        return best
    weights = {k: v.detach().clone() for k, v in model.state_dict().items()}
    return {"epoch": epoch, "val": val, "model": weights}


def _training_score(task, model, data: TaskData):
    """``score(mask)`` for greedy rounding: the task's score (`tasks`: the error, or the loss
    for tactile tasks) with ``mask`` on an evenly spaced subset of the training split (512
    frames or 64 grasps) -- training data only, like every other placement strategy, so the
    test split stays unseen."""
    x, y = data.points["train"], data.targets["train"]
    limit = 512 if x.dim() == 3 else 64
    idx = torch.linspace(0, len(x) - 1, min(limit, len(x))).round().long()
    x, y = x[idx], y[idx]
    return lambda mask: task.score(model, x, y, mask)


def _noisy(points: torch.Tensor, cfg: RunConfig, generator=None) -> torch.Tensor:
    """Points with Gaussian read noise on the readings (the first 2 d features; readings are
    normalised by their channel std, so sigma = ``cfg.noise``); the rest positions stay exact."""
    if cfg.noise <= 0:
        return points
    channels = 2 * (points.shape[-1] // 3)
    noisy = points.clone()
    noisy[..., :channels] += cfg.noise * torch.randn(
        (*points.shape[:-1], channels), generator=generator
    )
    return noisy


def _noisy_eval_splits(data: TaskData, cfg: RunConfig) -> None:
    """Draw the validation and test noise once (seeded by the run's seed)."""
    gen = torch.Generator().manual_seed(10_000 + cfg.seed)
    for split in ("val", "test"):
        data.points[split] = _noisy(data.points[split], cfg, gen)


def _finish(cfg, folder, task, model, learner, data, curves, wall, kept) -> dict:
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
        "task": cfg.task,
        "min_test_error": float(test.min()),
        "test_error_at_best_val": float(curves["test_error"][best]),
        "best_val_error": float(curves["val_error"][best]),
        "best_epoch": best,
        "train_error": float(curves["train_error"][best]),
        "final_test_error": float(curves["test_error"][-1]),
        "epochs": len(phase),
        "wall_s": float(wall),
    }
    # From here on the run is its best-validation network (see the module docstring). A run
    # resumed from a checkpoint older than this rule may lack it: then the last one stays.
    if kept is not None and kept["epoch"] == best:
        model.load_state_dict(kept["model"])
        metrics["model_epoch"] = best
    else:
        metrics["model_epoch"] = len(phase) - 1
    metrics.update(task.finish(model, data, folder))
    metrics["contributions"] = contributions(task, model, data, placement.indices)
    if cfg.method == "learned":
        metrics["converged"] = bool(learner.converged)
        metrics["phase1_epochs"] = int(learner.phase1_epochs)
        metrics["padded"] = int(learner.padded)
        np.save(folder / "theta.npy", np.stack(learner.thetas).astype(np.float32))
    write_json(folder / "curves.json", curves)
    write_json(folder / "metrics.json", metrics)
    torch.save(model.state_dict(), folder / "model.pt")
    (folder / "checkpoint.pt").unlink(missing_ok=True)
    (folder / "done").write_text("")
    return metrics


def contributions(task, model, data: TaskData, indices: list[int]) -> list[float]:
    """Fig. 4: test error with each selected sensor in turn switched off (``indices`` order)."""
    n = data.num_candidates
    out = []
    for k in indices:
        mask = torch.zeros(n)
        mask[[i for i in indices if i != k]] = 1.0
        out.append(task.error(model, data.points["test"], data.targets["test"], mask))
    return out
