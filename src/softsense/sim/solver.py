"""Advance a scene: ``step(model, state_in, control, state_out)`` and forward rollouts.

`step` is pure with respect to its arguments: it reads ``model``, ``state_in`` and ``control``
and writes ``state_out`` (and the optional scratch ``grid``). No module-level state is touched,
so batched scenes, several models and autodiff tapes can coexist.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import warp as wp

from .errors import NonFiniteStateError, ParticleOutOfDomainError
from .kernels_2d import kernels_2d
from .kernels_3d import kernels_3d
from .kernels_common import NO_ERROR
from .model import Model
from .state import Control, State, empty_state_like


def kernels_for(model: Model):
    """The kernel set matching the model's dimension and precision."""
    return kernels_2d(model.scalar) if model.dim == 2 else kernels_3d(model.scalar)


@dataclass
class Grid:
    """Scratch grid of one step, for all batched scenes: shape (S * res**dim,).

    ``mv`` momentum (kg m/s), ``m`` mass (kg), ``lock`` clamp weight (dimensionless, or kg for
    ``clamp_nodes="inside"``), ``v`` updated velocity (m/s).
    ``err`` holds two int32 error keys (out of domain, non-finite); see `check_errors`.
    """

    mv: wp.array
    m: wp.array
    lock: wp.array
    v: wp.array
    err: wp.array

    def zero_grad(self) -> None:
        """Zero the adjoint arrays (values are kept)."""
        for a in (self.mv, self.m, self.v):
            if a.grad is not None:
                a.grad.zero_()

    def clear(self) -> None:
        """Zero the accumulated values and the adjoints before a step."""
        for a in (self.mv, self.m, self.lock):
            a.zero_()
            if a.grad is not None:
                a.grad.zero_()
        if self.v.grad is not None:
            self.v.grad.zero_()

    @staticmethod
    def allocate(model: Model, requires_grad: bool = False) -> Grid:
        n = model.num_scenes * model.nodes_per_scene
        k = kernels_for(model)
        kw = {"device": model.device, "requires_grad": requires_grad}
        return Grid(
            mv=wp.zeros(n, dtype=k.vec, **kw),
            m=wp.zeros(n, dtype=model.scalar, **kw),
            lock=wp.zeros(n, dtype=model.scalar, device=model.device),
            v=wp.zeros(n, dtype=k.vec, **kw),
            err=new_error_slots(model.device),
        )


def new_error_slots(device: str) -> wp.array:
    """Two int32 slots (out-of-domain, non-finite) initialised to 'no error'."""
    return wp.array(np.full(2, NO_ERROR, np.int32), dtype=wp.int32, device=device)


@dataclass
class LaunchSpec:
    """One kernel launch of a step: kernel, thread count, inputs and outputs."""

    kernel: object
    dim: int
    inputs: list
    outputs: list

    def launch(self, device, record_cmd: bool = False):
        """Launch the kernel on ``device``; with ``record_cmd=True`` nothing runs and the
        recorded `wp.Launch` is returned (for replay)."""
        return wp.launch(
            self.kernel,
            dim=self.dim,
            inputs=self.inputs,
            outputs=self.outputs,
            device=device,
            record_cmd=record_cmd,
        )


def step_launch_specs(
    model: Model,
    state_in: State,
    control: Control,
    state_out: State,
    grid: Grid,
    err_offset: int = 0,
) -> list[LaunchSpec]:
    """The three launches (P2G, grid update, G2P) of one step from ``state_in`` to ``state_out``.

    ``err_offset`` is added to the particle index stored in the error slots, so a caller that
    checks only every k steps can recover the step (see `check_errors`).
    """
    k = kernels_for(model)
    s = model.scalar
    n = model.num_particles
    nodes = model.num_scenes * model.nodes_per_scene
    return [
        LaunchSpec(
            k.p2g,
            n,
            [
                state_in.x,
                state_in.v,
                state_in.C,
                state_in.H,
                model.mass,
                model.vol,
                model.E,
                model.nu,
                model.material,
                model.group,
                model.fiber,
                model.fixed,
                model.scene,
                control.actuation,
                s(model.actuation_strength),
                model.res,
                s(model.dx),
                s(model.dt),
                err_offset,
                int(model.clamp_nodes == "inside"),
            ],
            [state_out.H, grid.mv, grid.m, grid.lock, grid.err],
        ),
        LaunchSpec(
            k.grid_update,
            nodes,
            [
                grid.mv,
                grid.m,
                grid.lock,
                s(model.lock_fraction),
                s(model.min_node_mass),
                model.res,
                s(model.dx),
                s(model.dt),
                model.gravity_vec(),
                model.bound,
                s(model.ground_height),
                s(0.0 if model.sticky else model.friction),
                int(model.sticky),
            ],
            [grid.v],
        ),
        LaunchSpec(
            k.g2p,
            n,
            [
                state_in.x,
                grid.v,
                model.fixed,
                model.scene,
                model.res,
                s(model.dx),
                s(model.dt),
                err_offset,
                int(model.clamp_nodes == "inside"),
            ],
            [state_out.x, state_out.v, state_out.C, grid.err],
        ),
    ]


def launch_step(
    model: Model,
    state_in: State,
    control: Control,
    state_out: State,
    grid: Grid,
    err_offset: int = 0,
    record_cmd: bool = False,
) -> list | None:
    """Launch the three kernels of one step (no error check, no grid clearing).

    With ``record_cmd=True`` nothing runs: the three recorded `wp.Launch` objects are
    returned, for replay (see `StepReplay`).
    """
    specs = step_launch_specs(model, state_in, control, state_out, grid, err_offset)
    launches = [sp.launch(model.device, record_cmd) for sp in specs]
    state_out.step = state_in.step + 1
    return launches if record_cmd else None


class StepReplay:
    """Replays the recorded launches of steps ``a -> b`` and ``b -> a`` (ping-pong buffers).

    Re-packing ~25 kernel arguments costs ~10 us per launch in Python; a recorded launch only
    swaps the two arguments that change per step (the actuation row and the error offset).
    """

    def __init__(self, model: Model, a: State, b: State, grid: Grid, actuation_row: wp.array):
        ctrl = Control(actuation_row)
        self.model, self.grid = model, grid
        self.states = (a, b)
        self.cmds = (
            launch_step(model, a, ctrl, b, grid, record_cmd=True),
            launch_step(model, b, ctrl, a, grid, record_cmd=True),
        )
        a.step = b.step = 0

    def step(self, parity: int, actuation_row: wp.array, err_offset: int) -> None:
        """Advance ``states[parity]`` into ``states[1 - parity]``."""
        p2g, grid_update, g2p = self.cmds[parity]
        self.grid.clear()
        p2g.set_param_by_name("actuation", actuation_row)
        p2g.set_param_by_name("err_offset", err_offset)
        g2p.set_param_by_name("err_offset", err_offset)
        p2g.launch()
        grid_update.launch()
        g2p.launch()


def check_errors(err: wp.array, first_step: int, num_particles: int) -> None:
    """Raise the named exception if an error slot was set, and reset the slots.

    A slot holds ``min(local_step * P + particle)`` over offending particles, where
    ``local_step`` counts from ``first_step`` (the step of the first launch since the last
    check).
    """
    keys = err.numpy()
    if keys[0] == NO_ERROR and keys[1] == NO_ERROR:
        return
    # Report the earliest problem; on a tie the non-finite one is the root cause.
    kind = 1 if keys[1] <= keys[0] else 0
    key = int(keys[kind])
    step = first_step + key // num_particles
    particle = key % num_particles
    err.assign(np.full(2, NO_ERROR, np.int32))
    if kind == 1:
        raise NonFiniteStateError(
            f"non-finite position/velocity of particle {particle} at step {step}: the "
            "simulation blew up (try a smaller dt, softer material or weaker actuation)",
            step,
            particle,
        )
    raise ParticleOutOfDomainError(
        f"particle {particle} left the simulation domain at step {step} (its stencil reached "
        "the grid edge); enlarge the domain, raise the walls (bound) or slow the body down",
        step,
        particle,
    )


def check_state_finite(state: State) -> None:
    """Raise `NonFiniteStateError` naming the first particle with a NaN/inf in x, v, C or F.

    Run on the host once per rollout: inside the kernels only positions are checked on the
    hot path (the check of every field cost 10% of a step), so bad input is caught here.
    """
    bad = np.zeros(state.num_particles, dtype=bool)
    for a in state.arrays():
        vals = a.numpy().reshape(state.num_particles, -1)
        bad |= ~np.all(np.isfinite(vals), axis=1)
    if bad.any():
        p = int(np.argmax(bad))
        raise NonFiniteStateError(
            f"particle {p} has a non-finite position, velocity, affine velocity or deformation "
            f"gradient in the state at step {state.step}",
            state.step,
            p,
        )


def step(
    model: Model,
    state_in: State,
    control: Control,
    state_out: State,
    grid: Grid | None = None,
) -> State:
    """Advance one time step ``model.dt`` from ``state_in`` into ``state_out``.

    Args:
        model: static scene.
        state_in: state at step ``k`` (read only).
        control: actuation at step ``k``, shape (S, G).
        state_out: receives the state at step ``k + 1`` (must not alias ``state_in``).
        grid: optional reusable scratch grid (allocated when omitted).

    Returns:
        ``state_out``.

    Raises:
        ParticleOutOfDomainError, NonFiniteStateError: naming the step and the particle.
    """
    if state_out is state_in:
        raise ValueError("state_out must be a different State than state_in")
    check_control(model, control.actuation)
    check_state_finite(state_in)
    grid = grid or Grid.allocate(model)
    grid.clear()
    launch_step(model, state_in, control, state_out, grid)
    check_errors(grid.err, state_in.step, model.num_particles)
    return state_out


def check_control(model: Model, actuation: wp.array) -> None:
    """Raise ``ValueError`` unless ``actuation`` has shape (S, G) (or (T, S, G) with ``T``
    arbitrary) and the model's scalar type."""
    want = (model.num_scenes, max(model.num_groups, 1))
    if tuple(actuation.shape[-2:]) != want or actuation.ndim not in (2, 3):
        raise ValueError(
            f"actuation must have shape (scenes, groups) = {want} per step, "
            f"got {tuple(actuation.shape)}"
        )
    if actuation.dtype != model.scalar:
        raise ValueError(f"actuation must be of dtype {model.precision}, got {actuation.dtype}")


def zero_actuation(model: Model, steps: int | None = None) -> wp.array:
    """Zero actuation of shape (S, G) or (steps, S, G)."""
    shape = (model.num_scenes, max(model.num_groups, 1))
    if steps is not None:
        shape = (steps, *shape)
    return wp.zeros(shape, dtype=model.scalar, device=model.device)


def as_actuation(model: Model, values: np.ndarray, requires_grad: bool = False) -> wp.array:
    """A Warp actuation array from NumPy values of shape (T, S, G) or (T, G) (one scene)."""
    a = np.asarray(values, dtype=model.numpy_scalar())
    if a.ndim == 2:
        a = a[:, None, :]
    check_shape = (model.num_scenes, max(model.num_groups, 1))
    if a.ndim != 3 or a.shape[1:] != check_shape:
        raise ValueError(
            f"actuation sequence must have shape (T, {check_shape[0]}, {check_shape[1]}) "
            f"or (T, {check_shape[1]}), got {np.shape(values)}"
        )
    return wp.array(a, dtype=model.scalar, device=model.device, requires_grad=requires_grad)


def rollout(
    model: Model,
    state: State,
    actuation: wp.array | None = None,
    steps: int | None = None,
    callback: Callable[[State], None] | None = None,
    check_every: int | None = None,
) -> State:
    """Run ``steps`` forward steps from ``state`` (not modified); return the final state.

    Args:
        actuation: (T, S, G) per-step actuation; ``None`` means passive. ``steps`` defaults
            to ``T``.
        callback: called with the state after every step (e.g. to record frames); the state
            object is reused, so copy what you keep.
        check_every: check for errors every this many steps (default 1 on CPU, where the
            check costs a few microseconds, and 100 on CUDA, where it synchronises). The
            reported step is exact either way.
    """
    if actuation is None:
        if steps is None:
            raise ValueError("give an actuation sequence or a number of steps")
        actuation = zero_actuation(model, 1)
        per_step = False
    else:
        check_control(model, actuation)
        per_step = actuation.ndim == 3
        steps = actuation.shape[0] if steps is None else steps
        if per_step and steps > actuation.shape[0]:
            raise ValueError(f"steps={steps} exceeds the actuation length {actuation.shape[0]}")
    if check_every is None:
        check_every = 1 if wp.get_device(model.device).is_cpu else 100
    check_every = max(1, min(check_every, (2**31 - 1) // max(model.num_particles, 1) - 1))
    check_state_finite(state)
    a = empty_state_like(state, requires_grad=False)
    b = empty_state_like(state, requires_grad=False)
    grid = Grid.allocate(model)
    replay = StepReplay(model, a, b, grid, actuation[0])
    a.assign(state)
    window_start = step0 = state.step
    current = a
    for t in range(steps):
        parity = t % 2
        offset = (step0 + t - window_start) * model.num_particles
        replay.step(parity, actuation[t] if per_step else actuation[0], offset)
        current = replay.states[1 - parity]
        current.step = step0 + t + 1
        if (t + 1) % check_every == 0 or t + 1 == steps:
            check_errors(grid.err, window_start, model.num_particles)
            window_start = current.step
        if callback is not None:
            callback(current)
    return current
