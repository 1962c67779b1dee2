"""Controllers and trajectory optimisation: no datasets, no experiments.

- `open_loop`: the sinusoid controller of the motion datasets and of the open-loop baseline,
  its task losses and its optimiser (backtracking Adam);
- `closed_loop`: closed-loop control from a learned observer (paper Section VI): a controller
  that sees only the placed sensors through a `softsense.models.DeployedObserver`.

The whole experiment of ``softsense control`` (data, observer training, the three controllers,
pictures) is an application and lives in `softsense.experiments.control_run`.

Names are loaded on first use, so the motion datasets (which need only `open_loop`) do not
import torch.
"""

from __future__ import annotations

import importlib

#: Public name -> the submodule that defines it.
_EXPORTS = {
    "ClosedLoopResult": "closed_loop",
    "LatentController": "closed_loop",
    "closed_loop_rollout": "closed_loop",
    "command_size": "closed_loop",
    "held_actuation": "closed_loop",
    "imitate": "closed_loop",
    "line_command": "closed_loop",
    "optimise_closed_loop": "closed_loop",
    "optimise_open_loop": "closed_loop",
    "BASIS": "open_loop",
    "BacktrackingAdam": "open_loop",
    "Task": "open_loop",
    "actuation_from": "open_loop",
    "adam_moments": "open_loop",
    "adam_step": "open_loop",
    "loss_and_gradient": "open_loop",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    """The public names of the submodules, imported when first asked for (PEP 562)."""
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
