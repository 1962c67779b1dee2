"""Experiments: grids of proprioception runs (robot x budget x method x seed), their
statistics and the report. See `layout` for the folder format; `load_run_model` loads a
finished run's network (placement applied, normalisation attached)."""

from .config import METHODS, GridConfig, RunConfig
from .runner import plan_runs, run_grid

__all__ = [
    "METHODS",
    "GridConfig",
    "RunConfig",
    "RunModel",
    "load_run_model",
    "plan_runs",
    "run_grid",
]


def __getattr__(name: str):
    # `run_model` imports torch; importing the package (the CLI, the task registry) must not.
    if name in ("RunModel", "load_run_model"):
        from . import run_model

        return getattr(run_model, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
