"""What every learning task answers, and the tensors it hands to `train.train_run`.

A task (`LearningTask`) is one class holding all of its knowledge: its dataset kind and
profiles, its robot, its default settings and which settings apply to it, how it loads its
split data, builds its network, trains, scores and finishes a run, what its report section
draws and whether its runs can be exported. The module imports neither torch nor the
simulator: `RunConfig` and the grid's validation read the settings half of a task (the CLI
imports it), and the methods that train import torch when they run.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np
    import torch
    from torch import nn

    from ...data.torch_datasets import Normalizer, StoreSplit
    from ..config import RunConfig
    from ..figures import Figures
    from ..stats import RunRecord


@dataclass
class TaskData:
    """Split tensors of a task.

    ``points[s]``: (F, N, 3 d) frames (proprioception) or (S, T, N, 3 d) sequences (grasps);
    ``targets[s]``: (F, N, 2 d) normalised body state, (S,) int64 classes or (S,) float32
    standardised log10 E; ``readings_train``: (frames, N, 2 d) normalised training readings
    (what the non-learned placement strategies look at); ``rest`` (N, d) metres;
    ``rest_scaled`` (N, d) the network's rest-position input; ``info``: task specifics
    (normalisers, label statistics); ``split``: which items (restarts) each split holds.

    The test split is locked: `LearningTask.load` fills ``train`` and ``val`` only, so
    everything that trains or chooses (the placement strategies, greedy rounding, the best
    epoch, the normalisers) cannot see it; `LearningTask.load_test` adds ``test`` once the
    run's networks are trained (`with_split`), for the final scores."""

    points: dict[str, torch.Tensor]
    targets: dict[str, torch.Tensor]
    readings_train: np.ndarray
    rest: np.ndarray
    rest_scaled: np.ndarray
    dim: int
    reading_norm: Normalizer
    info: dict = field(default_factory=dict)
    split: StoreSplit | None = None

    @property
    def num_candidates(self) -> int:
        return self.points["train"].shape[-2]

    def with_split(self, name: str, points: torch.Tensor, targets: torch.Tensor) -> TaskData:
        """A copy that also holds split ``name`` (this one is left as it was)."""
        return replace(
            self,
            points={**self.points, name: points},
            targets={**self.targets, name: targets},
        )


class LearningTask:
    """One learning task: a registry entry of `softsense.experiments.tasks` (``TASKS``).

    Subclasses set the class attributes and implement the training methods (`load`, `build`,
    `loss`, `error`, `score`, `finish`); the other methods have defaults that fit a task
    whose runs are filed under its own name on a fixed robot (the grasp tasks) and are
    overridden where a task differs (proprioception runs on any motion robot).

    Attributes:
        name: the task's name (``--tasks``, `RunConfig.task`, ``model.json``'s ``task``).
        dataset_kind: the ``softsense data generate`` KIND of its datasets.
        robot: the robot every run of the task uses (``gripper2d`` for the grasp tasks), or
            None: the task runs on each robot of the grid's ``robots``.
        defaults: values of the `RunConfig` fields a run leaves as None.
        metrics: the task's own keys in ``metrics.json`` (written by `finish`).
        exportable: runs can be deployed (`experiments.export.load_observer`, ONNX).
    """

    name: str = ""
    dataset_kind: str = ""
    robot: str | None = None
    defaults: dict[str, Any] = {}
    metrics: tuple[str, ...] = ()
    exportable: bool = False

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"

    # ------------------------------------------------------------------ settings and data

    def profiles(self) -> dict:
        """The dataset profiles of `dataset_kind` (name -> profile with ``candidates``)."""
        raise NotImplementedError

    def candidates(self, profile: str) -> int:
        """N, the candidate sensors of the task's ``profile`` datasets; ValueError naming the
        profiles when ``profile`` is unknown."""
        profiles = self.profiles()
        if profile not in profiles:
            raise ValueError(f"unknown profile {profile!r}; choose one of {', '.join(profiles)}")
        return profiles[profile].candidates

    def problems(self, robots: list[str]) -> list[tuple[str, str]]:
        """(robot, problem) of every problem the task makes of a grid's ``robots``: one per
        robot for a task without a fixed `robot`, else one on its robot."""
        if self.robot is None:
            return [(robot, self.problem(robot)) for robot in robots]
        return [(self.robot, self.problem(self.robot))]

    def problem(self, robot: str) -> str:
        """The name a run on ``robot`` is filed and reported under: the robot for a task that
        runs on any robot, else the task's own name."""
        return robot if self.robot is None else self.name

    def dataset_file(self, problem: str, profile: str) -> str:
        """File name of a grid's dataset of ``problem``: ``<problem>-<kind>-<profile>.zarr``
        (``arm2d-motion-quick.zarr``), or ``<kind>-<profile>.zarr`` when the problem is named
        after the kind (``grasp-shape-quick.zarr``)."""
        name = problem if problem == self.dataset_kind else f"{problem}-{self.dataset_kind}"
        return f"{name}-{profile}.zarr"

    def dataset_robot(self, robot: str) -> str | None:
        """The ``robot`` argument of `softsense.data.generate` for a problem on ``robot``:
        the robot for a task that runs on any robot, None where the dataset kind builds its
        own (the grasp kinds build gripper2d)."""
        return robot if self.robot is None else None

    def check(self, cfg: RunConfig) -> None:
        """ValueError (one line) when a setting of ``cfg`` does not apply to the task."""

    def settings(self, run: dict) -> dict:
        """The grid's shared run settings (`GridConfig.run`) that apply to a run of the task."""
        return dict(run)

    # ------------------------------------------------------------------ training

    def load(self, cfg: RunConfig) -> TaskData:
        """The training and validation splits of the dataset ``cfg.data`` as tensors, split
        by `softsense.data.torch_datasets.split_store` (``cfg.split_unit``, the seed
        ``cfg.split_seed`` or else ``cfg.seed``, ``cfg.train_restarts``); no test split."""
        raise NotImplementedError

    def load_test(self, cfg: RunConfig, data: TaskData) -> TaskData:
        """``data`` with its test split added (`TaskData.with_split`): the split's items of
        ``data.split``, normalised as ``data``'s training split was. Called once, after
        training, for the final scores."""
        raise NotImplementedError

    def placement_targets(self, data: TaskData) -> np.ndarray | None:
        """(frames, m) float targets of the training split, row i belonging to row i of
        ``data.readings_train``: what a supervised placement strategy (``ridge_greedy``)
        fits. Default: None (the task gives none; such a strategy refuses it)."""
        return None

    def build(self, cfg: RunConfig, data: TaskData, init_logit: float) -> nn.Module:
        """The task's network over ``data.num_candidates`` candidates (selection logits start
        at ``init_logit``)."""
        raise NotImplementedError

    def loss(self, cfg: RunConfig):
        """``loss(model, batch) -> scalar tensor``, the training loss of one minibatch."""
        raise NotImplementedError

    def error(self, model, points, targets, mask=None) -> float:
        """The task's error on ``points``/``targets`` (eval mode; ``mask``: the sensors on)."""
        raise NotImplementedError

    def score(self, model, points, targets, mask=None) -> float:
        """What greedy rounding minimises (default: the error)."""
        return self.error(model, points, targets, mask)

    def finish(self, model, data: TaskData, folder: Path) -> dict:
        """The task's metrics of the final network (keys `metrics`), and its task files."""
        raise NotImplementedError

    def references(self, data: TaskData, indices: list[int]) -> dict[str, dict]:
        """Predictors that are not networks, fitted on ``data``'s training split and scored
        with the task's error (`softsense.experiments.references`), keyed by name, for the
        run's sensors ``indices``; default: none (a task without references still trains)."""
        return {}

    def robustness(self, model, data: TaskData, indices: list[int], seed: int) -> dict[str, float]:
        """Table IV: the task's test error (`error`, mask on ``indices``) of the trained
        ``model`` with the tau sensors' readings corrupted at evaluation time -- read noise at
        1, 5 and 10 % of each sensor's own training std, one sensor read as its training mean
        (mean and worst), a +10 % std bias -- keyed as `softsense.experiments.robustness.KEYS`
        (see that module); ``data`` holds the test split, ``seed`` is the run's."""
        from ..robustness import robustness

        return robustness(self, model, data, indices, seed)

    # ------------------------------------------------------------------ report

    def body(self) -> np.ndarray | None:
        """(P, d) rest positions (m) placement pictures draw the body from, or None: the
        library robot named after the problem."""
        return None

    def report_section(self, problem: str, records: list[RunRecord], figs: Figures) -> list[str]:
        """Markdown lines the task adds at the end of a problem's report section (``records``:
        the problem's finished runs)."""
        return []
