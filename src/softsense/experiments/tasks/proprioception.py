"""``proprioception``: the body state of a moving robot from its sensors (motion stores).

Samples are frames; the network is a `ProprioceptionVAE`; error = MSE of the normalised body
state (see `layout`). Runs on every robot of a grid's ``robots``, filed under the robot's name;
the only task whose runs can be exported (`experiments.export`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..layout import write_json
from .base import LearningTask, TaskData

if TYPE_CHECKING:
    from torch import nn

    from ..config import RunConfig
    from ..figures import Figures
    from ..stats import RunRecord

TRAVERSAL_VALUES = np.linspace(-1.0, 1.0, 5)  # the paper's Fig. 4 range of latent activations


class ProprioceptionTask(LearningTask):
    """Proprioception (paper Section IV) on the motion datasets of any library robot."""

    name = "proprioception"
    dataset_kind = "motion"
    robot = None
    #: Chosen by the elephant2d ablation (docs/results.md).
    defaults = {
        "epochs": 150,
        "max_sparsify_epochs": 200,
        "w_s": 1.0,
        "batch_size": 16,
        "lr": 1e-3,
        "reading_scale": "channel",
        "augment_noise": 0.5,
    }
    metrics = (
        "test_position_rmse_mm",
        "test_velocity_rmse_mm_s",
        "test_position_error",
        "test_velocity_error",
        "test_body_position_rmse_mm",
    )
    exportable = True

    def profiles(self) -> dict:
        from ...data.motion import PROFILES

        return PROFILES

    def check(self, cfg: RunConfig) -> None:
        """Frames are not sequences (no ``frame_stride``) and are scaled per channel."""
        if cfg.frame_stride > 1:
            raise ValueError(
                "frame_stride subsamples the frames of a grasp; it applies to the tactile "
                "tasks (grasp-shape, grasp-stiffness), not to proprioception"
            )
        if cfg.reading_scale == "sensor":
            raise ValueError(
                "reading_scale='sensor' is implemented for the tactile tasks (grasp-shape, "
                "grasp-stiffness) only; proprioception scales readings per channel"
            )

    def settings(self, run: dict) -> dict:
        """A grid's settings without ``frame_stride`` (it subsamples grasps) and without the
        tactile default ``reading_scale = "sensor"``."""
        settings = dict(run)
        settings.pop("frame_stride", None)
        if settings.get("reading_scale") == "sensor":
            settings.pop("reading_scale")
        return settings

    def load(self, cfg: RunConfig) -> TaskData:
        """Frames of the training and validation restarts (or trajectories, `run_split`)."""
        from ...data.torch_datasets import FrameDataset
        from .tensors import load_splits, run_split, scaled_rest, with_rest

        split = run_split(cfg)
        splits = load_splits(FrameDataset, cfg, split)
        train = splits["train"]
        rest = train.rest_positions.astype(np.float32)
        scaled = scaled_rest(rest)
        d = rest.shape[1]
        return TaskData(
            {k: with_rest(ds.readings, scaled) for k, ds in splits.items()},
            {k: ds.targets for k, ds in splits.items()},
            train.readings.numpy(),
            rest,
            scaled,
            d,
            train.reading_norm,
            {"target_norm": train.target_norm},
            split,
        )

    def load_test(self, cfg: RunConfig, data: TaskData) -> TaskData:
        """``data`` with the frames of its test restarts (normalised with training statistics)."""
        from ...data.torch_datasets import FrameDataset
        from .tensors import with_rest

        test = FrameDataset(cfg.data, "test", splits=data.split.items)
        return data.with_split("test", with_rest(test.readings, data.rest_scaled), test.targets)

    def placement_targets(self, data: TaskData) -> np.ndarray:
        """(frames, N_t * 2 d) normalised body state of the training frames, flattened per
        frame; ``readings_train`` holds the same frames in the same order."""
        targets = data.targets["train"]
        return targets.reshape(len(targets), -1).numpy()

    def build(self, cfg: RunConfig, data: TaskData, init_logit: float) -> nn.Module:
        from ...models import ProprioceptionVAE

        return ProprioceptionVAE(
            data.num_candidates,
            data.targets["train"].shape[1],
            data.dim,
            latent=cfg.latent,
            estimator=cfg.estimator,
            init_logit=init_logit,
        )

    def loss(self, cfg: RunConfig):
        from ...models import proprioception_loss

        def loss(model, batch):
            return proprioception_loss(model, batch[0], batch[1], cfg.w_r)[0]

        return loss

    def error(self, model, points, targets, mask=None) -> float:
        """Mean squared error of the normalised body state, eval mode."""
        import torch

        from .tensors import batched

        model.eval()
        with torch.no_grad():
            recon = batched(lambda x: model(x, mask)[0], points, 256)
        return float(((recon - targets) ** 2).mean())

    def finish(self, model, data: TaskData, folder: Path) -> dict:
        """Task metrics of the final network -- its test error split by channel
        (`references.state_breakdown`, keys ``test_<key>``) --, and its task files."""
        import torch

        model.eval()
        d = data.dim
        with torch.no_grad():
            recon = model(data.points["test"])[0]
        breakdown = _breakdown(data, recon.numpy())
        np.savez(folder / "latent_traversal.npz", **latent_traversal(model, data))
        norm = data.info["target_norm"]
        np.savez(
            folder / "normalization.npz",
            reading_mean=data.reading_norm.mean,
            reading_std=data.reading_norm.std,
            target_mean=norm.mean,
            target_std=norm.std,
            rest_scaled=data.rest_scaled,
        )
        write_json(
            folder / "model.json",
            {
                "task": self.name,
                "num_candidates": data.num_candidates,
                "num_targets": int(model.num_targets),
                "dim": d,
                "latent": int(model.latent),
            },
        )
        return {f"test_{key}": value for key, value in breakdown.items()}

    def references(self, data: TaskData, indices: list[int]) -> dict[str, dict]:
        """The reference predictors (`softsense.experiments.references`) on the run's splits:
        features are each frame's normalised readings (N, 2 d) without the rest positions,
        targets the normalised body state flattened; each entry has the test split's
        `references.state_breakdown`."""
        from ..references import ReferenceProblem, evaluate

        c = 2 * data.dim
        problem = ReferenceProblem(
            {k: v[..., :c].numpy() for k, v in data.points.items()},
            {k: v.reshape(len(v), -1).numpy() for k, v in data.targets.items()},
        )
        shape = data.targets["test"].shape
        return evaluate(problem, indices, lambda test: _breakdown(data, test.reshape(shape)))

    def report_section(self, problem: str, records: list[RunRecord], figs: Figures) -> list[str]:
        """The latent traversal (Fig. 4 right) of the reference method's run."""
        from ...viz import plots
        from ..figures import pick_run, safe_name
        from ..stats import REFERENCE

        md = ["### Latent traversal", ""]
        run = pick_run(records, lambda r: r.method == REFERENCE and r.traversal_path is not None)
        if run is None:
            return md + [f"_No {REFERENCE} run of {problem} wrote a latent traversal._", ""]
        return md + [
            f"{REFERENCE}, tau = {run.tau}, seed {run.seed}.",
            "",
            figs.draw(
                f"{safe_name(problem)}_tau{run.tau}_seed{run.seed}_traversal.png",
                lambda p: plots.latent_traversal_picture(run.traversal_path, p),
                f"{problem} latent traversal",
            ),
            "",
        ]


def _breakdown(data: TaskData, predicted: np.ndarray) -> dict[str, float]:
    """`references.state_breakdown` of (F, N, 2 d) normalised test predictions."""
    from ..references import state_breakdown

    norm = data.info["target_norm"]
    truth = data.targets["test"].numpy()
    return state_breakdown(predicted, truth, norm.mean, norm.std, data.dim)


def latent_traversal(model, data: TaskData) -> dict[str, np.ndarray]:
    """Decode one-hot latents scaled by `TRAVERSAL_VALUES`: ``positions`` (latent, steps, N_t, d)
    in metres -- the decoded positions relative to the centre of mass, placed at the rest
    pose's centre (the mean of the candidates' rest positions, which are a uniform sample of
    equal-mass particles) so they overlay ``rest`` (N_t, d) --, ``velocities`` relative to the
    centre of mass's velocity in m/s, and ``values``."""
    import torch

    model.eval()
    d = data.dim
    eye = torch.eye(model.latent)
    z = (eye[:, None, :] * torch.from_numpy(TRAVERSAL_VALUES).float()[None, :, None]).reshape(
        -1, model.latent
    )
    with torch.no_grad():
        out = model.decode(z).numpy()
    norm = data.info["target_norm"]
    state = norm.inverse(out).reshape(model.latent, len(TRAVERSAL_VALUES), -1, 2 * d)
    return {
        "positions": (state[..., :d] + data.rest.mean(axis=0)).astype(np.float32),
        "velocities": state[..., d:].astype(np.float32),
        "values": TRAVERSAL_VALUES,
        "rest": data.rest,
    }
