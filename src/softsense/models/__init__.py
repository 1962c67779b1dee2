"""Learned models: the PSFE with its sparse sensor selection layer, and task heads."""

from .proprioception import ProprioceptionVAE, kl_divergence, proprioception_loss
from .psfe import ESTIMATORS, PSFE, SparseSensorSelection, mlp

__all__ = [
    "ESTIMATORS",
    "PSFE",
    "ProprioceptionVAE",
    "SparseSensorSelection",
    "kl_divergence",
    "mlp",
    "proprioception_loss",
]
