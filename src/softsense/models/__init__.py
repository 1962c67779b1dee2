"""Learned models: the PSFE with its sparse sensor selection layer, task heads, and the
deployed observer (`observer`: raw readings of the placed sensors -> state in SI units), and
`seeding` (networks built from an explicit generator)."""

from .observer import DeployedObserver
from .proprioception import ProprioceptionVAE, kl_divergence, proprioception_loss
from .psfe import ESTIMATORS, PSFE, SparseSensorSelection, mlp
from .seeding import drawing_from, seeded
from .tactile import TactileLSTM

__all__ = [
    "ESTIMATORS",
    "DeployedObserver",
    "PSFE",
    "ProprioceptionVAE",
    "SparseSensorSelection",
    "TactileLSTM",
    "drawing_from",
    "kl_divergence",
    "mlp",
    "proprioception_loss",
    "seeded",
]
