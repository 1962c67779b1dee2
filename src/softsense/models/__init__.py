"""Learned models: the PSFE with its sparse sensor selection layer (heads follow in issue 5)."""

from .psfe import ESTIMATORS, PSFE, SparseSensorSelection, mlp

__all__ = ["ESTIMATORS", "PSFE", "SparseSensorSelection", "mlp"]
