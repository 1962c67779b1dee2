"""Sensor placement strategies; every one produces a `Placement`.

Today: `Placement` (JSON, the human baseline's format) and the mechanics of the learned
strategy, the paper's Algorithm 1 (`co_learn`: sparsify, round to exactly tau, fine-tune),
tested on a toy task. Not yet shown on the planted problem of issue 5 (recover the informative
sensors and beat random); the baselines (random, full, QR, variance, farthest point) follow.
"""

from .learned import CoLearningConfig, CoLearningResult, co_learn
from .placement import Placement

__all__ = ["CoLearningConfig", "CoLearningResult", "Placement", "co_learn"]
