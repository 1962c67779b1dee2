"""Closed-loop control from the learned observer (paper Section VI).

It sits at the end of the flow (robots -> sim -> sensing -> data -> models/placement ->
experiments -> control): the observer is a trained proprioception run's deployed encoder.
"""

from .closed_loop import (
    ClosedLoopResult,
    LatentController,
    closed_loop_rollout,
    command_size,
    held_actuation,
    imitate,
    line_command,
    optimise_closed_loop,
    optimise_open_loop,
)

__all__ = [
    "ClosedLoopResult",
    "LatentController",
    "closed_loop_rollout",
    "command_size",
    "held_actuation",
    "imitate",
    "line_command",
    "optimise_closed_loop",
    "optimise_open_loop",
]
