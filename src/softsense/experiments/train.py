"""Train one run (`RunConfig`) of any task (`tasks`) and write its folder (see `layout`).

The placement: the run's method (`softsense.placement.methods`, one path for all of them):
Algorithm 1 (``learned``, via `CoLearner`) or a fixed strategy (`softsense.placement.baselines`,
fitted on the training split only) whose placement then trains the same network for
`RunConfig.fixed_epochs` epochs (as many as a learned run may train in all). Every epoch is
checkpointed; an interrupted run resumes at the next epoch and ends with the numbers of an
uninterrupted one.

The checkpoint (``checkpoint.pt``) holds only tensors, state dicts, numbers, strings and lists
or dicts of those, and is read with ``torch.load(..., weights_only=True)``: a run folder
cannot make softsense run code (a pickle asking for anything else is refused, never
executed). A checkpoint that cannot be read -- truncated, not a checkpoint, asking for code,
or of another network -- raises `CheckpointError` naming it; with
``bad_checkpoint="retrain"`` (what an experiment grid uses) it is instead kept aside as
``checkpoint.pt.corrupt-<n>``, one warning line goes to stderr, and the run trains from
scratch.

Randomness: the network is initialised from a generator seeded with ``RunConfig.seed``
(`softsense.models.drawing_from`), and every draw of training -- the minibatch order, the read
noise, the selection layer's and the VAE's samples -- comes from the run's `CoLearner`'s
generator (seeded with the same seed, saved in the checkpoint); the validation noise from its
own generator (``10_000 + seed``), the test noise from another (``20_000 + seed``). torch's
global generator is neither read nor changed, so a run's numbers do not depend on what ran
before it in the process.

The test split is locked: `LearningTask.load` hands training only the training and
validation splits (`TaskData`), so nothing that trains or chooses -- the normalisers, every
placement strategy (`placement_data`), greedy rounding (`_training_score`), the best epoch --
can read the test split. Errors are computed in eval mode (deterministic mask, latent mean)
on the training and validation splits after every epoch; they draw no random numbers. For
the learned method, the best validation epoch only counts epochs after the placement is
fixed: before that the network reads more than tau sensors.

The test split is read once, when training is over (`LearningTask.load_test`), and scores two
networks: the one of the best-validation epoch (early stopping on the validation split), whose
test error is the headline ``test_error_at_best_val``, and the last epoch's
(``final_test_error``: a fixed placement trains as long as a learned run may, often long past
its best epoch). The run keeps the best-validation network (``model.pt``, and everything
computed from it: the task's pictures and predictions, the sensor contributions, an export).
"""

from __future__ import annotations

import functools
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from ..models import drawing_from, seeded
from ..placement.baselines import PlacementData
from ..placement.learned import CoLearningConfig
from ..placement.methods import FixedPlacement, PlacementMethod, make_method
from ..placement.placement import Placement
from ..text import one_line
from .config import RunConfig
from .layout import code_commit, load_problem, write_json
from .progress import Progress
from .tasks import TaskData, latent_traversal, make_task

__all__ = [
    "BAD_CHECKPOINT",
    "CheckpointError",
    "fixed_placement",
    "latent_traversal",
    "load_task_data",
    "placement_data",
    "set_aside",
    "train_run",
]

#: What `train_run` does with a checkpoint it cannot read: raise, or keep it aside and retrain.
BAD_CHECKPOINT = ("raise", "retrain")
#: The per-epoch lists of ``curves.json`` (`layout`); no test error: the test split is locked.
CURVES = ("train_loss", "train_error", "val_error", "phase")


class CheckpointError(ValueError):
    """A run's ``checkpoint.pt`` that cannot be resumed from: unreadable (truncated, not a
    checkpoint), refused (its pickle asks for more than tensors and containers) or of another
    run (it does not fit the network)."""


def load_task_data(cfg: RunConfig) -> TaskData:
    """The run's training and validation data (`LearningTask.load`: split by restart or
    trajectory, drawn with ``cfg.split_seed`` or else the run's seed); no test split."""
    return make_task(cfg.task).load(cfg)


def placement_data(cfg: RunConfig, data: TaskData) -> PlacementData:
    """What a fixed strategy may look at: the training split's readings, its targets (one row
    per reading frame, `LearningTask.placement_targets`, for the supervised strategies) and
    the candidates."""
    _check_locked(data)
    return PlacementData(
        readings=data.readings_train,
        rest_positions=data.rest,
        robot=cfg.robot,
        targets=make_task(cfg.task).placement_targets(data),
    )


def fixed_placement(cfg: RunConfig, data: TaskData) -> Placement:
    """The placement of a non-learned method, from the training split only."""
    method = make_method(cfg.method, cfg.manual)
    if not isinstance(method, FixedPlacement):
        raise ValueError(f"method {cfg.method!r} places its sensors while it trains")
    budget = method.budget(cfg.budget, data.num_candidates)
    return method.strategy.fit(placement_data(cfg, data), budget, cfg.seed)


def train_run(
    cfg: RunConfig,
    folder: str | Path,
    progress: bool = False,
    stop_after: int | None = None,
    bad_checkpoint: str = "raise",
) -> dict | None:
    """Train (or resume) the run into ``folder``; returns its metrics, or None when
    ``stop_after`` epochs were trained in this call and the run is not finished (tests use it
    to interrupt a run).

    Args:
        progress: show one progress bar on stderr (the phase -- loading data, placing
            sensors, training, scoring --, then one step per epoch); quiet when stderr is not
            a terminal.
        bad_checkpoint: ``"raise"``: an unreadable ``checkpoint.pt`` raises `CheckpointError`;
            ``"retrain"``: it is renamed ``checkpoint.pt.corrupt-<n>``, a warning line names
            it on stderr, and the run trains from scratch (the numbers of a fresh run).
    """
    if bad_checkpoint not in BAD_CHECKPOINT:
        raise ValueError(f"bad_checkpoint must be one of {BAD_CHECKPOINT}, got {bad_checkpoint!r}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_json(folder / "config.json", asdict(cfg))
    torch.set_num_threads(1)  # one run per core; runs in parallel are the faster way to scale
    bar = Progress(cfg, progress)
    try:
        return _train(cfg, folder, bar, stop_after, bad_checkpoint)
    finally:
        bar.close()


def _check_locked(data: TaskData) -> None:
    """Refuse data that holds the test split where only training and validation may be seen."""
    if "test" in data.points or "test" in data.targets:
        raise ValueError(
            "the test split is locked until training ends; pass the data of "
            "LearningTask.load (training and validation splits only)"
        )


def _train(cfg: RunConfig, folder: Path, bar, stop_after, bad_checkpoint) -> dict | None:
    bar.phase("loading data")
    task = make_task(cfg.task)
    data = task.load(cfg)  # training and validation only (`_build` refuses a test split)
    if cfg.noise > 0:
        _noisy_eval_split(data, "val", cfg)
    ckpt = folder / "checkpoint.pt"
    state = None
    if ckpt.exists():
        bar.phase("reading checkpoint")
        state = _read_checkpoint(ckpt, bad_checkpoint)
    method = make_method(cfg.method, cfg.manual)
    bar.phase(method.preparing)
    model, learner = _build(cfg, method, task, data, bar)
    curves = {k: [] for k in CURVES}
    start = time.perf_counter()
    elapsed = 0.0
    best: dict | None = None  # {"epoch", "val", "model"} of the best-validation scored epoch
    if state is not None:
        try:
            learner.load_state_dict(_learner_state_from_checkpoint(state["learner"]))
            curves, elapsed, best = state["curves"], float(state["elapsed"]), state["best"]
            if set(curves) != set(CURVES):  # e.g. one with test errors, before the lock
                raise KeyError(f"curves {sorted(curves)}, not {sorted(CURVES)}")
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as err:
            problem = f"does not fit this run ({type(err).__name__}: {one_line(err, limit=300)})"
            _bad_checkpoint(ckpt, problem, bad_checkpoint)
            # from scratch: the half-loaded one is gone
            model, learner = _build(cfg, method, task, data, bar)
            curves = {k: [] for k in curves}
            elapsed, best = 0.0, None
    bar.training(len(curves["phase"]))
    x_train, y_train = data.points["train"], data.targets["train"]
    trained = 0
    while not learner.done:
        gen = learner.generator  # the run's one stream: order, noise, then the epoch's samples
        perm = torch.randperm(len(x_train), generator=gen)
        batches = [
            (
                _noisy(x_train[perm[i : i + cfg.batch_size]], training_noise(cfg), gen),
                y_train[perm[i : i + cfg.batch_size]],
            )
            for i in range(0, len(x_train), cfg.batch_size)
        ]
        phase = learner.phase
        loss = learner.epoch(bar.batches(batches, phase))
        curves["train_loss"].append(loss)
        curves["phase"].append({"warmup": 0, "sparsify": 1}.get(phase, 2))
        for split in ("train", "val"):  # never the test split (read once, in `_finish`)
            curves[f"{split}_error"].append(
                task.error(model, data.points[split], data.targets[split])
            )
        best = _better(best, curves, model)
        state = {
            "learner": _learner_state_for_checkpoint(learner.state_dict()),
            "curves": curves,
            "elapsed": elapsed + time.perf_counter() - start,
            "best": best,
        }
        torch.save(state, ckpt.with_suffix(".tmp"))
        ckpt.with_suffix(".tmp").replace(ckpt)
        trained += 1
        bar.epoch(phase, curves["val_error"][-1])
        if stop_after is not None and trained >= stop_after and not learner.done:
            return None
    bar.phase("scoring")
    wall = elapsed + time.perf_counter() - start
    return _finish(cfg, method, folder, task, model, learner, data, curves, wall, best)


def _scored_data(cfg: RunConfig, task, data: TaskData) -> TaskData:
    """``data`` with the test split, read now that training is over (the run's test noise)."""
    scored = task.load_test(cfg, data)
    if cfg.noise > 0:
        _noisy_eval_split(scored, "test", cfg)
    return scored


def _build(
    cfg: RunConfig, method: PlacementMethod, task, data: TaskData, bar: Progress | None = None
):
    """(model, learner) of a run that starts from scratch: seeded, so building twice gives the
    same network, placement and random stream -- the weights from a generator seeded with
    ``cfg.seed`` (torch's initialisers draw from the global generator, so the build runs in a
    fork of it, `drawing_from`), the training stream from the learner's. Every method goes
    through `PlacementMethod.learner` with Algorithm 1's settings (a fixed one trains from
    phase 2)."""
    n = data.num_candidates
    with drawing_from(seeded(cfg.seed)):
        model = task.build(cfg, data, float(np.log(cfg.init_theta / (1.0 - cfg.init_theta))))
    budget = method.budget(cfg.budget, n)
    if budget > n:
        raise ValueError(f"budget {budget} exceeds the {n} candidates of {cfg.data}")
    colearn = CoLearningConfig.from_settings(cfg, budget, cfg.seed)
    score = _training_score(task, model, data)
    if bar is not None:
        score = bar.counting(score, "rounding: placements scored")
    pdata = placement_data(cfg, data)
    return model, method.learner(model, task.loss(cfg), colearn, pdata, cfg.seed, score)


# ----------------------------------------------------------------------------- checkpoints


def _learner_state_for_checkpoint(state: dict) -> dict:
    """`CoLearner.state_dict` with its per-epoch theta arrays (numpy) as tensors, so the
    checkpoint loads with ``weights_only=True``; `torch.from_numpy` keeps dtype and values."""
    return {**state, "thetas": [torch.from_numpy(np.asarray(t)) for t in state["thetas"]]}


def _learner_state_from_checkpoint(state: dict) -> dict:
    """The inverse of `_learner_state_for_checkpoint`: theta tensors back to numpy arrays."""
    return {**state, "thetas": [t.numpy() for t in state["thetas"]]}


def _read_checkpoint(path: Path, bad_checkpoint: str) -> dict | None:
    """The checkpoint's contents, read with ``weights_only=True`` (no code runs), or None when
    it is unreadable and ``bad_checkpoint == "retrain"`` (it was set aside)."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated zip, not a zip, a pickle asking for code, ...
        _bad_checkpoint(path, load_problem(err), bad_checkpoint)
        return None
    if not isinstance(state, dict) or not {"learner", "curves", "elapsed"} <= set(state):
        _bad_checkpoint(path, "is not a softsense training checkpoint", bad_checkpoint)
        return None
    return state


def set_aside(path: Path) -> Path:
    """Rename ``path`` to ``<name>.corrupt-<n>`` (the first free n >= 1); returns the new path."""
    n = 1
    while (target := path.with_name(f"{path.name}.corrupt-{n}")).exists():
        n += 1
    path.replace(target)
    return target


def _bad_checkpoint(path: Path, problem: str, bad_checkpoint: str) -> None:
    """Raise `CheckpointError`, or (``"retrain"``) set the file aside with a warning line."""
    if bad_checkpoint == "raise":
        raise CheckpointError(
            f"checkpoint {path} {problem}; delete it (or move it aside) to train this run "
            "from scratch"
        )
    kept = set_aside(path)
    print(
        f"warning: checkpoint {path} {problem}; kept as {kept.name}, training the run from scratch",
        file=sys.stderr,
        flush=True,
    )


def _better(best: dict | None, curves: dict, model: torch.nn.Module) -> dict | None:
    """``best`` updated with the epoch just logged in ``curves``: kept if it is scored (trained
    with the final placement, phase 2) and its validation error is strictly lower -- the first
    minimum, as `numpy.argmin` picks it; a NaN error (a diverged network) is worse than any
    number. The state dict is copied, not referenced, since training goes on updating the model
    in place."""
    epoch = len(curves["phase"]) - 1
    val = curves["val_error"][epoch]
    if curves["phase"][epoch] != 2:
        return best
    lower = best is None or val < best["val"] or (np.isnan(best["val"]) and not np.isnan(val))
    if not lower:
        return best
    weights = {k: v.detach().clone() for k, v in model.state_dict().items()}
    return {"epoch": epoch, "val": val, "model": weights}


def _training_score(task, model, data: TaskData):
    """``score(mask)`` for greedy rounding: the task's score (`tasks`: the error, or the loss
    for tactile tasks) with ``mask`` on an evenly spaced subset of the training split (512
    frames or 64 grasps) -- training data only, like every other placement strategy; ``data``
    holds no test split (refused). The subset is taken on the first call: a method that never
    rounds (a fixed placement) never copies it."""
    _check_locked(data)

    @functools.cache
    def subset() -> tuple[torch.Tensor, torch.Tensor]:
        x, y = data.points["train"], data.targets["train"]
        limit = 512 if x.dim() == 3 else 64
        idx = torch.linspace(0, len(x) - 1, min(limit, len(x))).round().long()
        return x[idx], y[idx]

    return lambda mask: task.score(model, *subset(), mask)


def training_noise(cfg: RunConfig) -> float:
    """Std of the Gaussian noise on every training minibatch's readings, a fraction of the
    channel std: the sensors' read noise (``cfg.noise``, which the validation and test
    splits carry too) and the regulariser ``cfg.augment_noise`` (training only), independent
    draws, so their variances add."""
    return math.hypot(cfg.noise, cfg.augment_noise)


def _noisy(
    points: torch.Tensor, sigma: float, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Points with Gaussian read noise of std ``sigma`` on the readings (the first 2 d
    features; readings are normalised by their channel std, so sigma is a fraction of it);
    the rest positions stay exact. The noise comes from ``generator`` (None: torch's global
    generator; training passes the learner's); sigma 0 draws nothing."""
    if sigma <= 0:
        return points
    channels = 2 * (points.shape[-1] // 3)
    noisy = points.clone()
    noisy[..., :channels] += sigma * torch.randn(
        (*points.shape[:-1], channels), generator=generator
    )
    return noisy


#: Seed offsets of the read noise drawn once per split (the run's seed added).
EVAL_NOISE_SEEDS = {"val": 10_000, "test": 20_000}


def _noisy_eval_split(data: TaskData, split: str, cfg: RunConfig) -> None:
    """Draw the read noise of ``split`` (val or test) once, from its own generator seeded by
    the run's seed (`EVAL_NOISE_SEEDS`), so reading the test split later changes no draw."""
    gen = torch.Generator().manual_seed(EVAL_NOISE_SEEDS[split] + cfg.seed)
    data.points[split] = _noisy(data.points[split], cfg.noise, gen)


def _finish(cfg, method, folder, task, model, learner, data, curves, wall, kept) -> dict:
    placement = method.placement(learner, cfg.robot, cfg.seed)
    placement.rest_positions = data.rest[placement.indices].round(6).tolist()
    placement.save(folder / "placement.json")
    phase = np.asarray(curves["phase"])
    if kept is None or phase[kept["epoch"]] != 2:
        raise RuntimeError("no network of an epoch with the final placement was kept")
    best = int(kept["epoch"])  # the first lowest validation error of those (`_better`)
    # The test split, read once: the last epoch's network, then the best-validation one's.
    data = _scored_data(cfg, task, data)
    final_test_error = task.error(model, data.points["test"], data.targets["test"])
    model.load_state_dict(kept["model"])  # from here on the run is this network
    metrics = {
        "task": cfg.task,
        "test_error_at_best_val": task.error(model, data.points["test"], data.targets["test"]),
        "best_val_error": float(curves["val_error"][best]),
        "best_epoch": best,
        "train_error": float(curves["train_error"][best]),
        "final_test_error": final_test_error,
        "epochs": len(phase),
        "wall_s": float(wall),
        "code_commit": code_commit(),
    }
    metrics["model_epoch"] = best  # the network of model.pt (see the module docstring)
    metrics.update(data.split.record())  # what was held out: split_unit, split_val, ...
    metrics.update(task.finish(model, data, folder))
    # Predictors that are not networks, on the same splits and error (`references`).
    metrics["references"] = task.references(data, placement.indices)
    metrics["robustness"] = task.robustness(model, data, placement.indices, cfg.seed)
    metrics["contributions"] = contributions(task, model, data, placement.indices)
    extra, arrays = method.results(learner)
    metrics.update(extra)
    for name, array in arrays.items():
        np.save(folder / f"{name}.npy", array)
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
