"""Learned models: the PSFE with its sparse sensor selection layer, and task heads."""

from .proprioception import ProprioceptionVAE, kl_divergence, proprioception_loss
from .psfe import ESTIMATORS, PSFE, SparseSensorSelection, mlp
from .tactile import TactileLSTM

__all__ = [
    "ESTIMATORS",
    "PSFE",
    "ProprioceptionVAE",
    "SparseSensorSelection",
    "TactileLSTM",
    "kl_divergence",
    "mlp",
    "proprioception_loss",
]
