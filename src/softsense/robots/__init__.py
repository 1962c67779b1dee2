"""Soft robots built from primitives (the full morphology library is being built in issue 3)."""

from .demo import crawler2d, periodic_actuation

__all__ = ["crawler2d", "periodic_actuation"]
