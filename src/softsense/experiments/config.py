"""Typed configuration of one proprioception run and of an experiment grid.

A `RunConfig` is saved as ``config.json`` next to the run's results; the run is reproducible
from it (dataset + seed). CLI flags of ``softsense experiment`` map onto `GridConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: Every placement method an experiment can compare (``learned`` is Algorithm 1).
METHODS = ("learned", "random", "qr", "variance", "farthest_point", "manual", "full")


@dataclass
class RunConfig:
    """One training run: a robot's motion dataset, a placement method, a budget and a seed.

    Attributes:
        robot: library robot name (the dataset's robot).
        method: one of `METHODS`.
        budget: tau, the number of sensors (ignored by ``full``, which uses all N).
        seed: seeds the network initialisation, the mask sampling, minibatch order and the
            ``random`` placement; the train/val/test split is fixed by ``split_seed`` so that
            every seed and method is scored on the same test trajectories (a paired design).
        data: path of the motion dataset store (``softsense data generate motion``).
        manual: placement JSON file for ``method = "manual"``.
        epochs: epochs of training with a fixed placement (every non-learned method; the
            learned method's fine-tuning after its placement is fixed), so the downstream
            network trains equally long on every placement.
        warmup_epochs, max_sparsify_epochs, w_s, w_s_growth, logit_lr, estimator:
            Algorithm 1 (see `softsense.placement.CoLearningConfig`). The defaults were chosen
            by an ablation on elephant2d, tau = 5 (docs/results.md): with the paper's
            estimator every theta fell together and no selection emerged; the
            straight-through estimator with w_s growing 2 % per epoch separates the sensors
            and ends by the paper's stopping rule.
        init_theta: every candidate's selection probability at the start (sigmoid of the
            initial logits W).
        batch_size: frames per minibatch.
        lr: Adam learning rate of the networks (paper: 1e-3).
        w_r: weight of the VAE's KL term (paper: 1e-4).
        latent: VAE latent size (paper: 8).
        split_seed: seed of the split of trajectories into train/val/test (70/15/15).
    """

    robot: str
    method: str
    budget: int
    seed: int
    data: str
    manual: str | None = None
    epochs: int = 150
    warmup_epochs: int = 10
    max_sparsify_epochs: int = 200
    w_s: float = 1.0
    w_s_growth: float = 1.02
    logit_lr: float = 0.01
    estimator: str = "straight_through"
    init_theta: float = 0.95
    batch_size: int = 16
    lr: float = 1e-3
    w_r: float = 1e-4
    latent: int = 8
    split_seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; choose from {', '.join(METHODS)}")
        if self.method == "manual" and not self.manual:
            raise ValueError("method 'manual' needs a placement JSON file (manual=...)")
        if not 0.0 < self.init_theta < 1.0:
            raise ValueError(f"init_theta must lie in (0, 1), got {self.init_theta}")
        if self.budget < 1:
            raise ValueError(f"budget must be >= 1, got {self.budget}")


@dataclass
class GridConfig:
    """An experiment grid: every robot x budget x method x seed (``full`` once per robot and
    seed). ``profile`` picks the motion dataset profile; datasets live in ``data_dir``
    (default ``OUT/data``) and are generated there when missing. ``run`` holds the training
    settings shared by every run (the fields of `RunConfig` after ``data``)."""

    robots: list[str]
    budgets: list[int]
    methods: list[str]
    seeds: int
    profile: str = "quick"
    out: str = "experiment"
    data_dir: str | None = None
    manual_dir: str | None = None
    run: dict = field(default_factory=dict)
