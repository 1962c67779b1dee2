"""Experiments: grids of proprioception runs (robot x budget x method x seed), their
statistics and the report. See `layout` for the folder format."""

from .config import METHODS, GridConfig, RunConfig
from .runner import plan_runs, run_grid

__all__ = ["METHODS", "GridConfig", "RunConfig", "plan_runs", "run_grid"]
