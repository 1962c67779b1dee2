"""The tactile tasks on grasp stores (paper Section V): the gripper closes on an object.

- ``grasp-shape``: sequences of T frames, `TactileLSTM` with 4 outputs, cross-entropy;
  error = classification error rate (fraction of test grasps misclassified).
- ``grasp-stiffness``: the same with one output, log10 E standardised with training-split
  statistics; error = MSE of the standardised log10 E (1.0 = predicting the mean).

Both run on gripper2d (built as the grasp datasets build it) and are filed under the task's
name; ``frame_stride`` and ``reading_scale = "sensor"`` apply to them (their default).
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


class GraspTask(LearningTask):
    """Shape classification or stiffness regression from grasp sequences (`classify`)."""

    robot = "gripper2d"
    #: The paper's Adam 5e-4, minibatch 8, w_s = 0.01 (Section V-A), with fewer epochs than
    #: proprioception because one tactile sample is a whole 50-frame grasp, and each sensor
    #: standardised on its own (learned error at tau = 5: shape 0.061 -> 0.036, stiffness
    #: 0.048 -> 0.023; docs/results.md).
    defaults = {
        "epochs": 60,
        "max_sparsify_epochs": 100,
        "w_s": 0.01,
        "batch_size": 8,
        "lr": 5e-4,
        "reading_scale": "sensor",
        "augment_noise": 0.0,
    }
    #: Class labels (cross-entropy, error rate) or a standardised scalar (MSE).
    classify: bool = False
    #: Heading of the task's report figures.
    figure_heading = ""

    def profiles(self) -> dict:
        from ...data.grasp import PROFILES

        return PROFILES

    def check(self, cfg: RunConfig) -> None:
        """A grasp is split by item: a grasp store has no restarts to split by."""
        if cfg.split_unit == "restart" or cfg.train_restarts:
            raise ValueError(
                "split_unit='restart' and train_restarts apply to motion stores (proprioception);"
                " a grasp store is split by item"
            )

    def settings(self, run: dict) -> dict:
        """A grid's settings without those of a split by restart (they apply to motion)."""
        settings = dict(run)
        settings.pop("train_restarts", None)
        if settings.get("split_unit") == "restart":
            settings.pop("split_unit")
        return settings

    def load(self, cfg: RunConfig) -> TaskData:
        """Grasps of the training and validation items (`run_split`: a grasp is one item)."""
        from ...data.torch_datasets import SequenceDataset
        from .tensors import (
            every_kth_frame,
            load_splits,
            per_sensor_scaled,
            run_split,
            scaled_rest,
            sensor_scale,
            with_rest,
        )

        split = run_split(cfg)
        splits = load_splits(SequenceDataset, cfg, split)
        train = splits["train"]
        rest = train.rest_positions.astype(np.float32)
        scaled = scaled_rest(rest)
        info: dict = {}
        targets = {k: ds.labels for k, ds in splits.items()}
        if not self.classify:  # standardise log10 E with training statistics
            mean, std = float(train.labels.mean()), float(train.labels.std().clamp_min(1e-6))
            targets = {k: (v - mean) / std for k, v in targets.items()}
            info = {"label_mean": mean, "label_std": std}
        frames = {k: every_kth_frame(ds.readings, cfg.frame_stride) for k, ds in splits.items()}
        readings = frames["train"].numpy()  # per-channel scaled: what placement strategies see
        if cfg.reading_scale == "sensor":
            info["sensor_scale"] = sensor_scale(frames["train"])
            frames = per_sensor_scaled(frames, info["sensor_scale"])
        return TaskData(
            {k: with_rest(r, scaled) for k, r in frames.items()},
            targets,
            readings.reshape(-1, *readings.shape[2:]),
            rest,
            scaled,
            rest.shape[1],
            train.reading_norm,
            info,
            split,
        )

    def load_test(self, cfg: RunConfig, data: TaskData) -> TaskData:
        """``data`` with its test grasps, scaled and labelled with training statistics."""
        from ...data.torch_datasets import SequenceDataset
        from .tensors import every_kth_frame, per_sensor_scaled, with_rest

        test = SequenceDataset(cfg.data, "test", splits=data.split.items)
        labels = test.labels
        if not self.classify:
            labels = (labels - data.info["label_mean"]) / data.info["label_std"]
        frames = every_kth_frame(test.readings, cfg.frame_stride)
        if cfg.reading_scale == "sensor":
            frames = per_sensor_scaled({"test": frames}, data.info["sensor_scale"])["test"]
        return data.with_split("test", with_rest(frames, data.rest_scaled), labels)

    def placement_targets(self, data: TaskData) -> np.ndarray:
        """Each training frame's grasp target: (S T, 4) one-hot classes (grasp-shape) or
        (S T, 1) standardised log10 E (grasp-stiffness). ``readings_train`` stacks the T
        frames (after ``frame_stride``) of each of the S training grasps grasp by grasp, so
        every target repeats T times."""
        labels = data.targets["train"].numpy()
        frames = data.points["train"].shape[1]  # (S, T, N, 3 d)
        if self.classify:
            labels = np.eye(4)[labels]
        return np.repeat(labels.reshape(len(labels), -1), frames, axis=0)

    def build(self, cfg: RunConfig, data: TaskData, init_logit: float) -> nn.Module:
        from ...models import TactileLSTM

        return TactileLSTM(
            data.num_candidates,
            data.dim,
            outputs=4 if self.classify else 1,
            estimator=cfg.estimator,
            init_logit=init_logit,
        )

    def loss(self, cfg: RunConfig):
        import torch
        import torch.nn.functional as F

        def loss(model, batch):
            out = model(batch[0])
            if self.classify:
                return F.cross_entropy(out, batch[1])
            return torch.mean((out - batch[1]) ** 2)

        return loss

    def _predict(self, model, points, mask=None):
        import torch

        from .tensors import batched

        model.eval()
        with torch.no_grad():
            return batched(lambda x: model(x, mask), points, 16)

    def error(self, model, points, targets, mask=None) -> float:
        """Classification error rate, or MSE of the standardised log10 E."""
        out = self._predict(model, points, mask)
        if self.classify:
            return float((out.argmax(dim=-1) != targets).float().mean())
        return float(((out - targets) ** 2).mean())

    def score(self, model, points, targets, mask=None) -> float:
        """What greedy rounding minimises: the task loss (cross-entropy or MSE) in eval mode --
        an error *rate* on a few dozen grasps ties between most candidates."""
        import torch.nn.functional as F

        out = self._predict(model, points, mask)
        if self.classify:
            return float(F.cross_entropy(out, targets))
        return float(((out - targets) ** 2).mean())

    def finish(self, model, data: TaskData, folder: Path) -> dict:
        write_json(
            folder / "model.json",
            {
                "task": self.name,
                "num_candidates": data.num_candidates,
                "dim": data.dim,
                "outputs": int(model.outputs),
            },
        )
        return self._predictions(self._predict(model, data.points["test"]), data, folder)

    def _predictions(self, out, data: TaskData, folder: Path) -> dict:
        """Write ``predictions.npz`` of the test split's outputs ``out``; the task metrics."""
        raise NotImplementedError

    def references(self, data: TaskData, indices: list[int]) -> dict[str, dict]:
        """The reference predictors (`softsense.experiments.references`) on the run's splits:
        a grasp's features are its (T, 2 d) normalised readings per candidate -- the network's
        input after ``frame_stride`` and ``reading_scale``, without the rest positions --
        flattened over the sensors read; targets are the classes (error rate; ridge is a
        ``RidgeClassifier``) or the standardised log10 E (MSE), as `error` scores them."""
        from ..references import ReferenceProblem, evaluate

        c = 2 * data.dim
        features = {}
        for k, v in data.points.items():  # (S, T, N, 3 d) -> (S, N, T * 2 d)
            readings = v[..., :c].numpy().transpose(0, 2, 1, 3)
            features[k] = readings.reshape(*readings.shape[:2], -1)
        targets = {k: v.numpy() for k, v in data.targets.items()}
        return evaluate(ReferenceProblem(features, targets, classify=self.classify), indices)

    # ------------------------------------------------------------------ report

    def body(self) -> np.ndarray:
        """gripper2d as the grasp datasets build it."""
        from ...viz.plots import robot_rest

        return robot_rest(self.robot, grasp=True)

    def report_section(self, problem: str, records: list[RunRecord], figs: Figures) -> list[str]:
        """Fig. 3-style content: a figure per budget and method, seed 0 (or the lowest seed),
        drawn by `_figure`."""
        from ..figures import pick_run, safe_name
        from ..stats import method_sort_key

        md = [f"### {self.figure_heading}", ""]
        drew = False
        for tau in sorted({r.tau for r in records}):
            for method in sorted({r.method for r in records if r.tau == tau}, key=method_sort_key):
                run = pick_run(records, lambda r, t=tau, m=method: r.tau == t and r.method == m)
                title = f"{method}, tau = {tau}, seed {run.seed}"
                name = f"{safe_name(problem)}_{safe_name(method)}_tau{tau}_seed{run.seed}"
                lines = self._figure(problem, run, name, title, figs)
                md += lines
                drew = drew or bool(lines)
        if not drew:
            md += ["_No run recorded test predictions._", ""]
        return md

    def _figure(self, problem: str, run: RunRecord, name: str, title: str, figs) -> list[str]:
        """Markdown lines of ``run``'s figure (file ``name_*.png``), or [] without its data."""
        raise NotImplementedError


class GraspShapeTask(GraspTask):
    """Which of four shapes (square, diamond, triangle, none) the gripper holds."""

    name = "grasp-shape"
    dataset_kind = "grasp-shape"
    classify = True
    metrics = ("confusion",)
    figure_heading = "Confusion matrices"

    def _predictions(self, out, data: TaskData, folder: Path) -> dict:
        truth = data.targets["test"]
        pred = out.argmax(dim=-1)
        confusion = np.zeros((4, 4), np.int64)
        np.add.at(confusion, (truth.numpy(), pred.numpy()), 1)
        np.savez(folder / "predictions.npz", truth=truth.numpy(), predicted=pred.numpy())
        return {"confusion": confusion.tolist()}

    def _figure(self, problem: str, run: RunRecord, name: str, title: str, figs) -> list[str]:
        from ...data.grasp import SHAPE_CLASSES
        from ...viz import plots

        if "confusion" not in run.metrics:
            return []

        def draw(path: Path) -> Path:
            return plots.confusion_plot(run.metrics["confusion"], SHAPE_CLASSES, path, title)

        return [figs.draw(f"{name}_confusion.png", draw, f"{problem} confusion {title}"), ""]


class GraspStiffnessTask(GraspTask):
    """log10 of the grasped ball's Young's modulus."""

    name = "grasp-stiffness"
    dataset_kind = "grasp-stiffness"
    classify = False
    metrics = ("test_log10_E_rmse",)
    figure_heading = "Predicted stiffness"

    def _predictions(self, out, data: TaskData, folder: Path) -> dict:
        import torch

        truth = data.targets["test"]
        mean, std = data.info["label_mean"], data.info["label_std"]
        np.savez(
            folder / "predictions.npz",
            truth_log10_E=truth.numpy() * std + mean,
            predicted_log10_E=out.numpy() * std + mean,
        )
        rmse = float(torch.sqrt(((out - truth) ** 2).mean()) * std)
        return {"test_log10_E_rmse": rmse}

    def _figure(self, problem: str, run: RunRecord, name: str, title: str, figs) -> list[str]:
        from ...viz import plots

        pred = run.path / "predictions.npz"
        if not pred.exists():
            return []
        with np.load(pred) as f:
            truth, guess = f["truth_log10_E"], f["predicted_log10_E"]

        def draw(path: Path) -> Path:
            return plots.stiffness_scatter(truth, guess, path, title)

        return [figs.draw(f"{name}_stiffness.png", draw, f"{problem} stiffness {title}"), ""]
