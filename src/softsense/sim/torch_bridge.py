"""PyTorch bridge: rollouts as a differentiable `torch.autograd.Function`.

`simulate` runs a checkpointed rollout whose inputs (initial state, actuation sequence and
optionally per-particle Young's moduli) are torch tensors, and returns the observed states as
tensors. Calling ``.backward()`` on any loss of those tensors runs the simulator's adjoint, so
actuation sequences (or the torch controller that produced them) can be trained with torch
optimizers. For a controller that reads the state every n steps, call `simulate` once per
control interval with ``observe=[n]``: torch then keeps only the interval boundaries and each
interval recomputes its own steps in the backward pass.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch
import warp as wp

from .adjoint import FIELDS, CheckpointedRollout
from .model import Model
from .state import make_state


class _Rollout(torch.autograd.Function):
    @staticmethod
    def forward(ctx, model, observe, engine, x0, v0, C0, F0, actuation, E):
        if E is not None:
            model = dataclasses.replace(
                model,
                E=wp.array(
                    E.detach().cpu().numpy(),
                    dtype=model.scalar,
                    device=model.device,
                    requires_grad=True,
                ),
            )
        npdt = model.numpy_scalar()
        state0 = make_state(
            model.dim,
            model.scalar,
            *(t.detach().cpu().numpy().astype(npdt) for t in (x0, v0, C0, F0)),
            device=model.device,
        )
        act = wp.array(
            actuation.detach().cpu().numpy().astype(npdt),
            dtype=model.scalar,
            device=model.device,
            requires_grad=True,
        )
        roll = engine if E is None else CheckpointedRollout(model, engine.checkpoint_every)
        obs = roll.forward(state0, act, observe=observe)
        ctx.roll = roll
        ctx.observe = observe
        ctx.has_E = E is not None
        ctx.device, ctx.dtype = x0.device, x0.dtype
        return tuple(
            torch.from_numpy(np.stack([obs[t].numpy()[f] for t in observe])).to(x0.device, x0.dtype)
            for f in FIELDS
        )

    @staticmethod
    def backward(ctx, *grad_outputs):
        adjoints = {}
        for i, t in enumerate(ctx.observe):
            adjoints[t] = {
                f: g[i].detach().cpu().numpy()
                for f, g in zip(FIELDS, grad_outputs)
                if g is not None
            }
        grads = ctx.roll.backward(adjoints)

        def to_t(a):
            return torch.from_numpy(np.asarray(a)).to(ctx.device, ctx.dtype)

        g_state = [to_t(grads.state0[f]) for f in FIELDS]
        g_act = to_t(grads.actuation)
        g_E = to_t(grads.params["E"]) if ctx.has_E else None
        return (None, None, None, *g_state, g_act, g_E)


def simulate(
    model: Model,
    x0: torch.Tensor,
    v0: torch.Tensor,
    actuation: torch.Tensor,
    *,
    C0: torch.Tensor | None = None,
    F0: torch.Tensor | None = None,
    E: torch.Tensor | None = None,
    observe: Sequence[int] | None = None,
    checkpoint_every: int | None = None,
    engine: CheckpointedRollout | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Differentiable rollout of ``T = actuation.shape[0]`` steps.

    Args:
        model: the scene (its own E is replaced by ``E`` when given; the model is not changed).
        x0, v0: (P, d) initial positions (m) and velocities (m/s).
        actuation: (T, S, G) actuation per step, scene and actuator group (or (T, G) for one
            scene).
        C0, F0: (P, d, d) initial affine velocity and deformation gradient (default 0 and I).
        E: (P,) Young's moduli (Pa) to differentiate with respect to.
        observe: step indices to return (0 = initial state); default ``[T]``.
        checkpoint_every: segment length (default: see `default_checkpoint_every`).
        engine: a `CheckpointedRollout` of ``model`` to reuse across calls (an optimisation
            loop should pass one: it keeps its buffers and recorded launches). It must not be
            shared by two calls whose backward passes are both still pending.

    Returns:
        ``(x, v, C, F)`` at the observed steps, shapes (K, P, d) and (K, P, d, d).
    """
    P, d = model.num_particles, model.dim
    if actuation.ndim == 2:
        actuation = actuation[:, None, :]
    steps = actuation.shape[0]
    observe = [steps] if observe is None else [int(t) for t in observe]
    if sorted(set(observe)) != observe:
        raise ValueError(f"observe must be sorted and unique, got {observe}")
    if C0 is None:
        C0 = x0.new_zeros(P, d, d)
    if F0 is None:
        F0 = torch.eye(d, dtype=x0.dtype, device=x0.device).expand(P, d, d).contiguous()
    if engine is None:
        engine = CheckpointedRollout(model, checkpoint_every=checkpoint_every)
    elif engine.model is not model:
        raise ValueError("engine was built for a different model")
    return _Rollout.apply(model, observe, engine, x0, v0, C0, F0, actuation, E)
