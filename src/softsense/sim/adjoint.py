"""Reverse-mode gradients through long rollouts with bounded memory (checkpointing).

The forward pass keeps only every k-th `State` (the checkpoints) and runs the last segment
directly in the taped buffers. The backward pass walks the segments from last to first: it
restores the segment's checkpoint, re-runs its k steps in the taped buffers (so the per-step
grids of just this segment are alive), seeds the adjoint of the segment's last state and runs
the adjoint kernels of the k steps in reverse. Memory is therefore ``T/k`` states plus ``k``
taped steps instead of ``T`` taped steps; the price is at most one extra forward pass, and none
when the whole rollout fits one segment (``k = T``, the plain full-tape gradient).

The taped steps are replayed from recorded launches (`_SegmentSlots`): exactly the launches a
`wp.Tape` would issue, without re-packing ~25 kernel arguments per launch. The tests compare
the result against a plain `wp.Tape` over every step and against finite differences.

Gradients are produced with respect to the initial state (x, v, C, F), the per-step actuation
sequence and any per-particle model parameter whose array has ``requires_grad`` (``E``, ``nu``).
The state stores ``H = F - I`` (`softsense.sim.state`); since ``dL/dF = dL/dH``, the adjoints
keyed ``"F"`` (given and returned) are those of the stored array.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import warp as wp

from .model import Model
from .solver import (
    Grid,
    StepReplay,
    check_control,
    check_errors,
    check_state_finite,
    launch_step,
    step_launch_specs,
)
from .state import Control, State, empty_state_like

#: Names of the state's fields in `State.arrays` order for the adjoints; ``"F"`` is the stored
#: ``H = F - I``, whose adjoint equals ``dL/dF``.
FIELDS = ("x", "v", "C", "F")
#: Per-particle model arrays that can carry gradients.
PARAMS = ("E", "nu", "mass", "vol")


@dataclass
class Gradients:
    """Result of `CheckpointedRollout.backward`.

    ``state0``: adjoint of the initial state, NumPy arrays keyed ``x``, ``v`` (P, d) and
    ``C``, ``F`` (P, d, d; ``dL/dF``, which is ``dL/dH``). ``actuation``: (T, S, G) NumPy array. ``params``: per-particle
    parameter gradients (P,) keyed by name, for the model arrays with ``requires_grad``.
    """

    state0: dict[str, np.ndarray]
    actuation: np.ndarray
    params: dict[str, np.ndarray]


@dataclass
class ArrayGradients:
    """Result of `CheckpointedRollout.backward_arrays`: the fields of `Gradients` as Warp arrays
    on the model's device (``state0`` of shape (P,) of vec/mat, ``actuation`` (T, S, G))."""

    state0: dict[str, wp.array]
    actuation: wp.array
    params: dict[str, wp.array]


def _state_bytes(state: State) -> int:
    return sum(a.capacity for a in state.arrays())


def _grid_bytes(model: Model) -> int:
    n = model.num_scenes * model.nodes_per_scene
    itemsize = 8 if model.precision == "float64" else 4
    return n * itemsize * (2 * model.dim + 2)


#: Memory (bytes) the taped segment may use by default. Longer segments mean fewer restarts and,
#: when the whole rollout fits, no recomputation at all.
SEGMENT_BUDGET = 256 * 1024**2


def default_checkpoint_every(
    model: Model, state: State, steps: int, budget: int = SEGMENT_BUDGET
) -> int:
    """Default segment length k.

    The longest segment whose taped steps fit in ``budget`` bytes, but never shorter than the
    memory-optimal ``sqrt(T s / t)`` (which minimises ``(T/k) s + k t`` for state size ``s``
    and taped-step size ``t``).
    """
    s = _state_bytes(state)
    taped = 2 * (_grid_bytes(model) + s)  # values + adjoints of one step's grid and state
    k_opt = int(round(math.sqrt(steps * s / taped)))
    k_budget = budget // taped
    return max(1, min(steps, max(k_opt, k_budget)))


class CheckpointedRollout:
    """A differentiable rollout of a fixed actuation sequence.

    Usage::

        roll = CheckpointedRollout(model)
        obs = roll.forward(state0, actuation, observe=[T])   # states at the observed steps
        grads = roll.backward({T: {"x": dloss_dxT}})

    Args:
        model: the scene. Per-particle parameters get gradients when their array has
            ``requires_grad`` (see `Model.requires_grad`).
        checkpoint_every: segment length k; ``None`` picks `default_checkpoint_every` (the
            longest segment within a 256 MiB budget, at least the memory-optimal length);
            the number of steps gives the full tape.
    """

    def __init__(self, model: Model, checkpoint_every: int | None = None) -> None:
        self.model = model
        self.checkpoint_every = checkpoint_every
        self._checkpoints: dict[int, State] = {}
        self._actuation: wp.array | None = None
        self._steps = 0
        self._k = 1
        self._slots: _SegmentSlots | None = None
        self._taped_segment = -1
        self._slots_key: tuple | None = None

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

        # Checkpoint buffers are reused across forward() calls: fresh allocations cost page
        # faults that showed up as +-40% timing noise in optimisation loops.
        previous = self._checkpoints
        self._checkpoints = {}

        def checkpoint(t: int, s: State) -> None:
            c = previous.pop(t, None)
            if c is None or c.x.shape != s.x.shape:
                c = empty_state_like(s, requires_grad=False)
            c.assign(s)
            c.step = t
            self._checkpoints[t] = c

        out: dict[int, State] = {}
        checkpoint(0, state0)
        if 0 in observe:
            out[0] = snapshot(state0)
        # Steps before the last segment run on the fast replay path, keeping checkpoints; the
        # last segment runs directly in the taped slots, so backward() need not recompute it.
        last_start = ((steps - 1) // self._k) * self._k
        a = empty_state_like(state0, requires_grad=False)
        b = empty_state_like(state0, requires_grad=False)
        grid = Grid.allocate(model)
        replay = StepReplay(model, a, b, grid, actuation[0])
        a.assign(state0)
        current = a
        for t in range(last_start):
            replay.step(t % 2, actuation[t], 0)
            check_errors(grid.err, state0.step + t, model.num_particles)
            current = replay.states[1 - t % 2]
            current.step = state0.step + t + 1
            if (t + 1) % self._k == 0:
                checkpoint(t + 1, current)
            if t + 1 in observe:
                out[t + 1] = snapshot(current)
        slots = self._segment_slots(state0)
        slots.states[0].assign(current)
        for j in range(steps - last_start):
            slots.grids[j].clear()
            slots.forward(j, actuation[last_start + j])
            check_errors(slots.grids[j].err, state0.step + last_start + j, model.num_particles)
            slots.states[j + 1].step = state0.step + last_start + j + 1
            if last_start + j + 1 in observe:
                out[last_start + j + 1] = snapshot(slots.states[j + 1])
        self._taped_segment = last_start
        self._step_offset = state0.step
        for s in out.values():
            s.step += state0.step
        return out

    def _segment_slots(self, like: State) -> _SegmentSlots:
        key = (self._k, tuple(getattr(self.model, n).requires_grad for n in PARAMS))
        if self._slots is None or self._slots_key != key:
            self._slots = _SegmentSlots(self.model, like, self._k, self._actuation[0])
            self._slots_key = key
        return self._slots

    def backward(self, adjoints: Mapping[int, Mapping[str, np.ndarray | wp.array]]) -> Gradients:
        """Gradients given the adjoints ``dL/d state_t`` of the observed states.

        Args:
            adjoints: ``{t: {"x": (P, d), "v": ..., "C": (P, d, d), "F": ...}}`` as NumPy
                arrays or Warp arrays of the state's dtype on the model's device; missing
                fields are zero.

        Returns:
            The gradients as NumPy arrays (see `backward_arrays` to keep them on the device).
        """
        state0, actuation, params = self._backward(adjoints)
        return Gradients(
            state0={f: a.numpy().copy() for f, a in state0.items()},
            actuation=actuation.numpy().copy(),
            params={n: a.numpy().copy() for n, a in params.items()},
        )

    def backward_arrays(
        self, adjoints: Mapping[int, Mapping[str, np.ndarray | wp.array]]
    ) -> ArrayGradients:
        """`backward` with the gradients left on the model's device, as fresh Warp arrays (no
        host round trip; the torch bridge wraps them with ``wp.to_torch``)."""
        state0, actuation, params = self._backward(adjoints)
        return ArrayGradients(
            state0={f: wp.clone(a) for f, a in state0.items()},
            actuation=wp.clone(actuation),
            params={n: wp.clone(a) for n, a in params.items()},
        )

    def _backward(
        self, adjoints: Mapping[int, Mapping[str, np.ndarray | wp.array]]
    ) -> tuple[dict[str, wp.array], wp.array, dict[str, wp.array]]:
        """Run the adjoint; return views of the gradient arrays (state 0, actuation, params).

        The adjoint of a segment's first state is the seed of the previous segment's last
        state: it is copied slot to slot on the device (``wp.copy``), never through the host.
        """
        if self._actuation is None:
            raise RuntimeError("call forward() before backward()")
        model = self.model
        steps, k = self._steps, self._k
        act = self._actuation
        act.grad.zero_()
        params = {n: getattr(model, n) for n in PARAMS if getattr(model, n).requires_grad}
        for arr in params.values():
            arr.grad.zero_()
        slots = self._segment_slots(self._checkpoints[0])
        states = slots.states
        starts = list(range(0, steps, k))
        first = True
        for s0 in reversed(starts):
            s1 = min(s0 + k, steps)
            length = s1 - s0
            if first:
                for st in states[: length + 1]:
                    st.zero_grad()
            else:
                # Seed the last state of this segment with the adjoint of the first state of
                # the segment after it (slot 0), then clear the other slots' adjoints.
                for dst, src in zip(states[length].arrays(), states[0].arrays()):
                    wp.copy(dst.grad, src.grad)
                for st in states[:length]:
                    st.zero_grad()
            if s0 == self._taped_segment:  # left in the slots by forward()
                for g in slots.grids[:length]:
                    g.zero_grad()
            else:
                states[0].assign(self._checkpoints[s0])
                for j in range(length):
                    slots.grids[j].clear()
                    slots.forward(j, act[s0 + j])
                for g in slots.grids[:length]:
                    check_errors(g.err, self._step_offset + s0, model.num_particles)
            for t in range(s0 + 1, s1 + 1):
                if t in adjoints:
                    _add_adjoint(states[t - s0], adjoints[t])
            for j in reversed(range(length)):
                slots.adjoint(j, act[s0 + j])
            first = False
        self._taped_segment = -1  # the slots now hold the first segment
        if 0 in adjoints:
            _add_adjoint(states[0], adjoints[0])
        state0 = {f: a.grad for f, a in zip(FIELDS, states[0].arrays())}
        return state0, act.grad, {n: a.grad for n, a in params.items()}


class _SegmentSlots:
    """Reusable buffers and recorded launches for one taped segment of ``k`` steps.

    Slot ``j`` holds state ``j`` (with gradients), the grid of step ``j`` and the recorded
    forward and adjoint launches of step ``j -> j + 1``. Replaying a recorded launch only
    swaps the per-step actuation row; packing ~25 kernel arguments anew costs ~10-30 us per
    launch, which is 10% of a backward step on the CPU. This replaces a `wp.Tape`, whose
    ``backward`` would issue exactly these adjoint launches in reverse order.
    """

    def __init__(self, model: Model, like: State, k: int, act_row: wp.array) -> None:
        self.states = [empty_state_like(like, requires_grad=True) for _ in range(k + 1)]
        self.grids = [Grid.allocate(model, requires_grad=True) for _ in range(k)]
        adjoint_of = wp.Tape().get_adjoint  # the tape's rule for an argument's adjoint
        dev = model.device
        self._forward: list[list] = []
        self._adjoint: list[list] = []
        for j in range(k):
            specs = step_launch_specs(
                model, self.states[j], Control(act_row), self.states[j + 1], self.grids[j]
            )
            self._forward.append(
                launch_step(
                    model,
                    self.states[j],
                    Control(act_row),
                    self.states[j + 1],
                    self.grids[j],
                    record_cmd=True,
                )
            )
            self._adjoint.append(
                [
                    wp.launch(
                        sp.kernel,
                        dim=sp.dim,
                        inputs=sp.inputs,
                        outputs=sp.outputs,
                        adj_inputs=[adjoint_of(a) for a in sp.inputs],
                        adj_outputs=[adjoint_of(a) for a in sp.outputs],
                        adjoint=True,
                        device=dev,
                        record_cmd=True,
                    )
                    for sp in specs
                ]
            )

    def forward(self, j: int, act_row: wp.array) -> None:
        """Run step ``j`` of the segment with actuation ``act_row`` (S, G)."""
        p2g, grid_update, g2p = self._forward[j]
        p2g.set_param_by_name("actuation", act_row)
        p2g.launch()
        grid_update.launch()
        g2p.launch()

    def adjoint(self, j: int, act_row: wp.array) -> None:
        """Back-propagate step ``j``: the adjoint launches in reverse order."""
        p2g, grid_update, g2p = self._adjoint[j]
        g2p.launch()
        grid_update.launch()
        p2g.set_param_by_name("actuation", act_row)
        p2g.set_param_by_name("actuation", act_row.grad, adjoint=True)
        p2g.launch()


@wp.kernel
def _accumulate(dst: wp.array(dtype=Any), src: wp.array(dtype=Any)):
    i = wp.tid()
    dst[i] = dst[i] + src[i]


def _add_adjoint(state: State, adj: Mapping[str, np.ndarray | wp.array]) -> None:
    """``state.<field>.grad += adj[field]`` for the given fields (NumPy or Warp arrays)."""
    for name, arr in zip(FIELDS, state.arrays()):
        a = adj.get(name)
        if a is None:
            continue
        if isinstance(a, wp.array):
            if a.dtype != arr.dtype or a.shape != arr.shape or a.device != arr.device:
                raise ValueError(
                    f"adjoint of {name} must be a {arr.shape} array of {arr.dtype.__name__} on "
                    f"{arr.device}, got {a.shape} of {a.dtype.__name__} on {a.device}"
                )
            wp.launch(_accumulate, dim=arr.shape[0], inputs=[arr.grad, a], device=arr.device)
        else:
            g = arr.grad.numpy()
            arr.grad.assign(g + np.asarray(a, dtype=g.dtype).reshape(g.shape))
