"""Controllers and trajectory optimisation: no datasets, no experiments.

- `open_loop`: the sinusoid controller of the motion datasets and of the open-loop baseline,
  its task losses and its optimiser (backtracking Adam);
- `closed_loop`: closed-loop control from a learned observer (paper Section VI): a controller
  that sees only the placed sensors through a `softsense.models.DeployedObserver`;
- `scenarios`: the disturbance suite (pushes, friction, slopes, a payload, a long walk) as
  named, seeded configurations and the scenes they build (no torch, no Warp at import);
- `randomised`: domain randomisation, the controllers optimised for the mean walk over
  scenes drawn from the suite;
- `falls`: the one fall rule of walking robots (`tilt_degrees`, `fell`; NumPy only).

The whole experiment of ``softsense control`` (data, observer training, the three controllers,
pictures) is an application and lives in `softsense.experiments.control_run`.

Names are loaded on first use, so the motion datasets (which need only `open_loop`) do not
import torch.
"""

from __future__ import annotations

from ..lazy import lazy_exports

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
    "open_loop_rollout": "closed_loop",
    "TrainingScenes": "randomised",
    "optimise_closed_loop_randomised": "randomised",
    "optimise_open_loop_randomised": "randomised",
    "walk_and_gradient": "randomised",
    "FALL_TILT_DEG": "falls",
    "fell": "falls",
    "tilt_degrees": "falls",
    "SCENARIOS": "scenarios",
    "Disturbance": "scenarios",
    "Payload": "scenarios",
    "Push": "scenarios",
    "Realised": "scenarios",
    "Scenario": "scenarios",
    "BASIS": "open_loop",
    "BacktrackingAdam": "open_loop",
    "Task": "open_loop",
    "actuation_from": "open_loop",
    "adam_moments": "open_loop",
    "adam_step": "open_loop",
    "loss_and_gradient": "open_loop",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
