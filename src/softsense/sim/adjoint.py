"""Reverse-mode gradients through long rollouts with bounded memory (checkpointing).

The forward pass keeps only every k-th `State` (the checkpoints). The backward pass walks the
segments from last to first: it restores the segment's checkpoint, re-runs the k steps under a
`wp.Tape` (so the per-step grids of just this segment are alive), seeds the adjoint of the
segment's last state and replays the tape backwards. Memory is therefore
``T/k`` states plus ``k`` taped steps instead of ``T`` taped steps; the price is one extra
forward pass. ``k = T`` is the plain full-tape gradient (used to test the checkpointing).

Gradients are produced with respect to the initial state (x, v, C, F), the per-step actuation
sequence and any per-particle model parameter whose array has ``requires_grad`` (``E``, ``nu``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
import warp as wp

from .model import Model
from .solver import Grid, check_control, check_errors, check_state_finite, launch_step
from .state import Control, State, empty_state_like

FIELDS = ("x", "v", "C", "F")


@dataclass
class Gradients:
    """Result of `CheckpointedRollout.backward`.

    ``state0``: adjoint of the initial state, NumPy arrays keyed ``x``, ``v`` (P, d) and
    ``C``, ``F`` (P, d, d). ``actuation``: (T, S, G) NumPy array. ``params``: per-particle
    parameter gradients (P,) keyed by name, for the model arrays with ``requires_grad``.
    """

    state0: dict[str, np.ndarray]
    actuation: np.ndarray
    params: dict[str, np.ndarray]


def _state_bytes(state: State) -> int:
    return sum(a.capacity for a in state.arrays())


def _grid_bytes(model: Model) -> int:
    n = model.num_scenes * model.nodes_per_scene
    itemsize = 8 if model.precision == "float64" else 4
    return n * itemsize * (2 * model.dim + 2)


def default_checkpoint_every(model: Model, state: State, steps: int) -> int:
    """Segment length minimising ``(T/k) * state + k * taped_step`` memory: ``sqrt(T s / t)``."""
    s = _state_bytes(state)
    taped = 2 * (_grid_bytes(model) + s)  # values + adjoints of one step's grid and state
    k = int(round(math.sqrt(steps * s / taped)))
    return max(1, min(steps, k))


class CheckpointedRollout:
    """A differentiable rollout of a fixed actuation sequence.

    Usage::

        roll = CheckpointedRollout(model)
        obs = roll.forward(state0, actuation, observe=[T])   # states at the observed steps
        grads = roll.backward({T: {"x": dloss_dxT}})

    Args:
        model: the scene. Per-particle parameters get gradients when their array has
            ``requires_grad`` (see `Model.requires_grad`).
        checkpoint_every: segment length k; ``None`` picks the memory-optimal
            `default_checkpoint_every`; the number of steps gives the full tape.
    """

    def __init__(self, model: Model, checkpoint_every: int | None = None) -> None:
        self.model = model
        self.checkpoint_every = checkpoint_every
        self._checkpoints: dict[int, State] = {}
        self._actuation: wp.array | None = None
        self._steps = 0
        self._k = 1
        self._seg_states: list[State] = []
        self._seg_grids: list[Grid] = []

    @property
    def segment_length(self) -> int:
        return self._k

    def peak_bytes_estimate(self) -> int:
        """Bytes held by checkpoints and one taped segment (the dominant allocations)."""
        if not self._checkpoints:
            return 0
        s = _state_bytes(next(iter(self._checkpoints.values())))
        return len(self._checkpoints) * s + self._k * 2 * (_grid_bytes(self.model) + s) + 2 * s

    def forward(
        self, state0: State, actuation: wp.array, observe: Iterable[int] = ()
    ) -> dict[int, State]:
        """Run ``T = len(actuation)`` steps from ``state0``; return copies of the states at the
        ``observe`` step indices (0 = initial state, T = final).

        ``actuation`` (T, S, G) gets ``requires_grad`` so its gradient can be returned.
        """
        model = self.model
        check_control(model, actuation)
        check_state_finite(state0)
        if actuation.ndim != 3:
            raise ValueError("actuation must be a (T, scenes, groups) sequence")
        steps = actuation.shape[0]
        observe = sorted(set(int(t) for t in observe))
        if observe and (observe[0] < 0 or observe[-1] > steps):
            raise ValueError(f"observed steps must lie in [0, {steps}], got {observe}")
        if not actuation.requires_grad:
            actuation.requires_grad = True
        self._actuation = actuation
        self._steps = steps
        self._k = self.checkpoint_every or default_checkpoint_every(model, state0, steps)
        self._k = max(1, min(self._k, steps))

        def snapshot(s: State) -> State:
            c = empty_state_like(s, requires_grad=False)
            c.assign(s)
            c.step = s.step - state0.step
            return c

        out: dict[int, State] = {}
        self._checkpoints = {0: snapshot(state0)}
        if 0 in observe:
            out[0] = snapshot(state0)
        a = snapshot(state0)
        b = empty_state_like(a)
        grid = Grid.allocate(model)
        for t in range(steps):
            grid.clear()
            launch_step(model, a, Control(actuation[t]), b, grid)
            check_errors(grid.err, a.step + state0.step, model.num_particles)
            a, b = b, a
            if (t + 1) % self._k == 0 and t + 1 < steps:
                self._checkpoints[t + 1] = snapshot(a)
            if t + 1 in observe:
                out[t + 1] = snapshot(a)
        self._step_offset = state0.step
        for s in out.values():
            s.step += state0.step
        return out

    def _ensure_segment_buffers(self, like: State) -> None:
        need = self._k + 1
        if len(self._seg_states) != need:
            self._seg_states = [empty_state_like(like, requires_grad=True) for _ in range(need)]
            self._seg_grids = [
                Grid.allocate(self.model, requires_grad=True) for _ in range(need - 1)
            ]

    def backward(self, adjoints: Mapping[int, Mapping[str, np.ndarray]]) -> Gradients:
        """Gradients given the adjoints ``dL/d state_t`` of the observed states.

        Args:
            adjoints: ``{t: {"x": (P, d), "v": ..., "C": (P, d, d), "F": ...}}``; missing
                fields are zero.
        """
        if self._actuation is None:
            raise RuntimeError("call forward() before backward()")
        model = self.model
        steps, k = self._steps, self._k
        act = self._actuation
        act.grad.zero_()
        params = {
            name: getattr(model, name)
            for name in ("E", "nu", "mass", "vol")
            if getattr(model, name).requires_grad
        }
        for arr in params.values():
            arr.grad.zero_()
        self._ensure_segment_buffers(self._checkpoints[0])
        carry: dict[str, np.ndarray] | None = None
        starts = list(range(0, steps, k))
        for s0 in reversed(starts):
            s1 = min(s0 + k, steps)
            length = s1 - s0
            states = self._seg_states
            states[0].assign(self._checkpoints[s0])
            for st in states:
                st.zero_grad()
            for g in self._seg_grids[:length]:
                g.clear()
            tape = wp.Tape()
            with tape:
                for j in range(length):
                    launch_step(
                        model, states[j], Control(act[s0 + j]), states[j + 1], self._seg_grids[j]
                    )
            for g in self._seg_grids[:length]:
                check_errors(g.err, self._step_offset + s0, model.num_particles)
            if carry is not None:
                _add_adjoint(states[length], carry)
            for t in range(s0 + 1, s1 + 1):
                if t in adjoints:
                    _add_adjoint(states[t - s0], adjoints[t])
            tape.backward()
            carry = {f: a.grad.numpy().copy() for f, a in zip(FIELDS, states[0].arrays())}
            del tape  # not tape.reset(): that would zero the accumulated parameter gradients
        assert carry is not None
        if 0 in adjoints:
            for f, g in adjoints[0].items():
                carry[f] = carry[f] + np.asarray(g, dtype=carry[f].dtype).reshape(carry[f].shape)
        return Gradients(
            state0=carry,
            actuation=act.grad.numpy().copy(),
            params={n: a.grad.numpy().copy() for n, a in params.items()},
        )


def _add_adjoint(state: State, adj: Mapping[str, np.ndarray]) -> None:
    """``state.<field>.grad += adj[field]`` for the given fields."""
    for name, arr in zip(FIELDS, state.arrays()):
        if name in adj and adj[name] is not None:
            g = arr.grad.numpy()
            arr.grad.assign(g + np.asarray(adj[name], dtype=g.dtype).reshape(g.shape))
