"""``learned``: Algorithm 1 (`CoLearner`) as a strategy on in-memory arrays.

The same call as every baseline (`baselines`)::

    strategy = make_strategy("learned", epochs=50)
    placement = strategy.fit(PlacementData(readings, rest, targets=targets), budget=5, seed=0)
    strategy.model_  # the trained ProprioceptionVAE, eval mode, placement fixed

No Zarr store and no run folder: `fit` co-learns the placement with the proprioception
network (`softsense.models.ProprioceptionVAE`) from ``data.readings`` to ``data.targets``
(reshaped to (frames, N_t, 2 d)) and writes nothing. It follows a training run
(`softsense.experiments.train`) step by step -- inputs normalised per channel with
training-frame statistics, every candidate a point ``[readings (2 d), scaled rest position
(d)]``, the network built from a generator seeded with ``seed`` and every training draw
(minibatch order, augmentation noise, mask and latent samples) from the `CoLearner`'s, the
best validation epoch among those with the final placement kept -- so one seed gives one
placement and one network.

Validation: the last ``val_fraction`` of the frames, one contiguous block (frames are usually
stacked trajectory by trajectory, so one block shares a boundary, not every other frame, with
the training frames). It is the same block for every seed. The normalisers are fitted on the
remaining (training) frames only.

The inputs are prepared by the training runs' own code (`softsense.sensing.normalize`:
`Normalizer`, `scaled_rest`, `with_rest`; it lives in ``sensing`` so that ``placement``, below
``data`` and ``experiments`` in tests/test_architecture.py, may import it). The greedy-rounding
score follows `softsense.experiments.train._training_score`'s rule, which ``placement`` cannot
import.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..models import ProprioceptionVAE, drawing_from, proprioception_loss, seeded
from ..sensing.normalize import Normalizer, scaled_rest, with_rest
from .learned import CoLearner, CoLearningConfig
from .placement import Placement

__all__ = ["LearnedStrategy"]

#: Frames the greedy rounding scores a mask on (evenly spaced training frames), as a run does.
SCORE_FRAMES = 512


def points(readings: np.ndarray, rest: np.ndarray, norm: Normalizer) -> torch.Tensor:
    """(F, N, 2 d) raw readings -> (F, N, 3 d) float32 network points: readings normalised by
    ``norm``, then each candidate's rest position (N, d) centred and scaled to unit RMS radius
    (what a training run's tasks feed the network)."""
    return with_rest(torch.from_numpy(norm(readings)), scaled_rest(rest))


class LearnedStrategy:
    """Algorithm 1 with the proprioception network, on in-memory arrays (module docstring).

    Settings (defaults: the proprioception task's and `RunSettings`'): ``epochs`` fine-tuning
    epochs after the placement is fixed (phase 2), ``max_sparsify_epochs`` (phase 1's limit),
    ``warmup_epochs`` (phase 0), ``w_s`` and ``w_s_growth`` (sparsity weight and its growth per
    phase-1 epoch), ``lr`` and ``logit_lr`` (Adam, network and selection logits), ``batch_size``
    (frames), ``estimator`` (`softsense.models.ESTIMATORS`), ``rounding`` (``greedy`` or
    ``theta``), ``greedy_pool``, ``augment_noise`` (std of Gaussian noise on the training
    minibatches' normalised readings), ``latent`` (VAE latent size), ``init_theta`` (every
    candidate's first selection probability), ``w_r`` (KL weight), ``val_fraction`` (frames
    held out to pick the best epoch), ``hidden`` (the PSFE's and decoder's MLP hidden sizes,
    and the PSFE feature size is the last of them), ``threads`` (torch's intra-op threads
    during `fit`, restored after; None: leave torch's setting), ``progress`` (a tqdm bar on
    stderr). One thread is the default, as in a training run: on these small networks more
    threads only contend for the cores (a README-sized fit on a loaded 2-core machine: 9 s with
    one thread, 130 s with torch's default of two).

    Fitted: ``placement_`` (exactly ``budget`` sensors), ``model_`` (the network of the best
    validation epoch, eval mode, its placement fixed; it reads points normalised as
    ``normalisation_`` says), ``history_`` (per epoch: ``train_loss``, ``val_error`` -- MSE
    of the normalised targets, eval mode -- and ``phase``: warmup, sparsify or finetune),
    ``best_epoch_``, ``normalisation_`` (``reading_mean``/``reading_std`` (2 d,),
    ``target_mean``/``target_std`` (2 d,), the raw units' statistics of the training frames),
    ``result_`` (the `CoLearningResult`: theta per epoch, phase-1 length, convergence).
    """

    name = "learned"

    def __init__(
        self,
        epochs: int = 150,
        max_sparsify_epochs: int = 200,
        warmup_epochs: int = 10,
        w_s: float = 1.0,
        w_s_growth: float = 1.02,
        lr: float = 1e-3,
        logit_lr: float = 0.01,
        batch_size: int = 16,
        estimator: str = "straight_through",
        rounding: str = "greedy",
        greedy_pool: int = 0,
        augment_noise: float = 0.5,
        latent: int = 8,
        init_theta: float = 0.95,
        w_r: float = 1e-4,
        val_fraction: float = 0.15,
        hidden: tuple[int, int] = (64, 128),
        threads: int | None = 1,
        progress: bool = False,
    ) -> None:
        if not 0.0 < val_fraction < 1.0:
            raise ValueError(f"val_fraction must lie in (0, 1), got {val_fraction}")
        if not 0.0 < init_theta < 1.0:
            raise ValueError(f"init_theta must lie in (0, 1), got {init_theta}")
        if batch_size < 1 or epochs < 1:
            raise ValueError(f"batch_size and epochs must be >= 1, got {batch_size}, {epochs}")
        self.epochs, self.max_sparsify_epochs = int(epochs), int(max_sparsify_epochs)
        self.warmup_epochs, self.w_s, self.w_s_growth = int(warmup_epochs), w_s, w_s_growth
        self.lr, self.logit_lr, self.batch_size = lr, logit_lr, int(batch_size)
        self.estimator, self.rounding, self.greedy_pool = estimator, rounding, int(greedy_pool)
        self.augment_noise, self.latent, self.init_theta = augment_noise, int(latent), init_theta
        self.w_r, self.val_fraction, self.hidden = w_r, val_fraction, tuple(hidden)
        self.threads, self.progress = threads, progress

    def settings(self) -> dict:
        """The constructor's settings (what the `Placement` records), but ``threads`` and
        ``progress``."""
        return {
            k: list(v) if isinstance(v, tuple) else v
            for k, v in vars(self).items()
            if not k.endswith("_") and k not in ("threads", "progress")
        }

    def fit(self, data, budget: int, seed: int = 0) -> Placement:
        """Co-learn a placement of exactly ``budget`` sensors from ``data`` (a `PlacementData`
        with ``targets``, (frames, N_t * 2 d)); ``seed`` seeds the network and training."""
        before = torch.get_num_threads()
        if self.threads:
            torch.set_num_threads(int(self.threads))
        try:
            return self._fit(data, budget, seed)
        finally:
            torch.set_num_threads(before)

    def _fit(self, data, budget: int, seed: int) -> Placement:
        from .baselines import _check_budget, _placement

        n, d = data.num_candidates, data.dim
        budget = _check_budget(budget, n)
        if data.targets is None:
            raise ValueError(
                "the learned strategy needs the training targets (PlacementData.targets, "
                "(frames, N_t * 2 d) body state per frame)"
            )
        m = data.targets.shape[1]
        if m % (2 * d):
            raise ValueError(
                f"targets must have N_t * 2 d values per frame (2 d = {2 * d}: positions "
                f"then velocities of N_t particles), got {m}"
            )
        frames = data.num_frames
        n_val = math.ceil(self.val_fraction * frames)
        if frames - n_val < 1 or n_val < 1:
            raise ValueError(f"{frames} frames are too few for a validation split")
        cut = frames - n_val  # training frames [0, cut), validation [cut, frames)
        targets = data.targets.reshape(frames, m // (2 * d), 2 * d)
        reading_norm = Normalizer.fit(data.readings[:cut])
        target_norm = Normalizer.fit(targets[:cut])
        x = points(data.readings, data.rest_positions, reading_norm)
        y = torch.from_numpy(target_norm(targets))
        x_train, y_train, x_val, y_val = x[:cut], y[:cut], x[cut:], y[cut:]

        init_logit = math.log(self.init_theta / (1.0 - self.init_theta))
        with drawing_from(seeded(seed)):  # the weights of torch.manual_seed(seed), no global draw
            model = ProprioceptionVAE(
                n,
                targets.shape[1],
                d,
                latent=self.latent,
                encoder_hidden=self.hidden,
                features=self.hidden[-1],
                decoder_hidden=self.hidden,
                estimator=self.estimator,
                init_logit=init_logit,
            )
        config = CoLearningConfig.from_settings(self, budget, seed)
        # Greedy rounding's score(mask): the error with that mask on evenly spaced training
        # frames (experiments.train._training_score's rule; never the validation frames).
        idx = torch.linspace(0, cut - 1, min(SCORE_FRAMES, cut)).round().long()
        x_score, y_score = x_train[idx], y_train[idx]

        def score(mask: torch.Tensor) -> float:
            return _error(model, x_score, y_score, mask)

        def loss(net, batch) -> torch.Tensor:
            return proprioception_loss(net, batch[0], batch[1], self.w_r)[0]

        learner = CoLearner(model, loss, config, score=score)
        self.history_ = {"train_loss": [], "val_error": [], "phase": []}
        best, best_val = None, math.inf
        bar = _bar(self.progress, config.max_epochs)
        try:
            while not learner.done:
                phase = learner.phase
                batches = self._batches(x_train, y_train, learner.generator)
                self.history_["train_loss"].append(learner.epoch(batches))
                val = _error(model, x_val, y_val)
                self.history_["val_error"].append(val)
                self.history_["phase"].append(phase)
                # The first lowest validation error among epochs trained with the final
                # placement (before it is fixed the network reads more than tau sensors).
                if phase == "finetune" and (best is None or val < best_val):  # NaN: never
                    best_val = val
                    best = (len(self.history_["phase"]) - 1, _copy(model))
                if bar is not None:
                    bar.update()
                    bar.set_postfix_str(f"{phase} val {val:.4g}")
        finally:
            if bar is not None:
                bar.close()
        self.best_epoch_ = best[0]
        model.load_state_dict(best[1])
        self.model_ = model.eval()
        self.result_ = learner.result(data.robot)
        self.normalisation_ = {
            "reading_mean": reading_norm.mean,
            "reading_std": reading_norm.std,
            "target_mean": target_norm.mean,
            "target_std": target_norm.std,
        }
        settings = {
            **self.settings(),
            "seed": int(seed),
            "best_epoch": int(best[0]),
            "phase1_epochs": int(learner.phase1_epochs),
            "converged": bool(learner.converged),
            "padded": int(learner.padded),
        }
        indices = learner.placement().indices
        self.placement_ = _placement(data, indices, self.name, settings)
        return self.placement_

    def _batches(self, x: torch.Tensor, y: torch.Tensor, gen: torch.Generator) -> list:
        """One epoch's minibatches: the order, then the augmentation noise, drawn from the
        learner's generator (as `softsense.experiments.train` draws them)."""
        perm = torch.randperm(len(x), generator=gen)
        out = []
        for i in range(0, len(x), self.batch_size):
            xb = x[perm[i : i + self.batch_size]]
            if self.augment_noise > 0:  # on the readings only; rest positions stay exact
                c = 2 * (xb.shape[-1] // 3)
                xb = xb.clone()
                xb[..., :c] += self.augment_noise * torch.randn((*xb.shape[:-1], c), generator=gen)
            out.append((xb, y[perm[i : i + self.batch_size]]))
        return out


def _error(model, x: torch.Tensor, y: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """Mean squared error of the normalised targets, eval mode (the proprioception task's)."""
    was_training = model.training
    model.eval()
    with torch.no_grad():
        recon = torch.cat([model(x[i : i + 256], mask)[0] for i in range(0, len(x), 256)])
    model.train(was_training)
    return float(((recon - y) ** 2).mean())


def _copy(model) -> dict:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def _bar(progress: bool, total: int):
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="learned placement", unit="epoch", leave=False)
