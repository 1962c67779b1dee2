"""PyTorch bridge: rollouts as a differentiable `torch.autograd.Function`.

`simulate` runs a checkpointed rollout whose inputs (initial state, actuation sequence and
optionally per-particle Young's moduli) are torch tensors, and returns the observed states as
tensors. Calling ``.backward()`` on any loss of those tensors runs the simulator's adjoint, so
actuation sequences (or the torch controller that produced them) can be trained with torch
optimizers. For a controller that reads the state every n steps, call `simulate` once per
control interval with ``observe=[n]``: torch then keeps only the interval boundaries and each
interval recomputes its own steps in the backward pass.

Tensors cross to Warp and back without copies (``wp.from_torch`` / ``wp.to_torch``) when they
have the model's precision and device; otherwise torch converts them once. Nothing goes through
NumPy, so a CUDA rollout keeps its data on the GPU.

The simulator stores ``H = F - I`` (`softsense.sim.state`); the bridge takes and returns ``F``:
``F0 - I`` and ``I + H`` are formed on the torch side in the wider of the tensors' and the
model's precision, so float64 tensors carry a float32 rollout's small strains exactly. The
adjoint of ``F`` is that of ``H`` (the identity is a constant).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import torch
import warp as wp

from .adjoint import FIELDS, CheckpointedRollout
from .model import Model
from .state import State
from .types import mat_type, vec_type


def _to_warp(t: torch.Tensor, model: Model, dtype, requires_grad: bool = False) -> wp.array:
    """``t`` as a Warp array of ``dtype`` (scalar, vec or mat) on the model's device.

    Zero-copy (``wp.from_torch``) when ``t`` already has the model's precision and device and is
    contiguous; otherwise one conversion on the torch side first. With ``requires_grad`` (the
    actuation and E, which the backward pass reads again) the array gets a zero gradient and
    its own device copy of the values, so changing ``t`` in place between forward and backward
    does not change the gradient.
    """
    torch_dtype = torch.float64 if model.precision == "float64" else torch.float32
    view = t.detach().to(device=wp.device_to_torch(model.device), dtype=torch_dtype).contiguous()
    if requires_grad and view.data_ptr() == t.data_ptr():
        view = view.clone()
    return wp.from_torch(view, dtype=dtype, requires_grad=requires_grad)


def _wide_dtype(model: Model, dtype: torch.dtype) -> torch.dtype:
    """float64 when the model or ``dtype`` is float64, else float32: where F = I + H is formed."""
    if model.precision == "float64" or dtype == torch.float64:
        return torch.float64
    return torch.float32


def _to_torch(a: wp.array, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    """A Warp array as a tensor on ``device`` of ``dtype`` (``wp.to_torch``, then a cast or
    transfer only where they differ)."""
    return wp.to_torch(a, requires_grad=False).to(device, dtype)


class _Rollout(torch.autograd.Function):
    @staticmethod
    def forward(ctx, model, observe, engine, x0, v0, C0, F0, actuation, E):
        if E is not None:
            model = dataclasses.replace(
                model, E=_to_warp(E, model, model.scalar, requires_grad=True)
            )
        vec, mat = vec_type(model.dim, model.scalar), mat_type(model.dim, model.scalar)
        wide = _wide_dtype(model, F0.dtype)
        eye = torch.eye(model.dim, dtype=wide, device=F0.device)
        H0 = F0.to(wide) - eye
        state0 = State(
            *(_to_warp(t, model, ty) for t, ty in zip((x0, v0, C0, H0), (vec, vec, mat, mat)))
        )
        act = _to_warp(actuation, model, model.scalar, requires_grad=True)
        roll = engine if E is None else CheckpointedRollout(model, engine.checkpoint_every)
        obs = roll.forward(state0, act, observe=observe)
        ctx.roll = roll
        ctx.observe = observe
        ctx.has_E = E is not None
        ctx.device, ctx.dtype = x0.device, x0.dtype
        ctx.types = (vec, vec, mat, mat)
        out = [
            torch.stack([wp.to_torch(a, requires_grad=False) for a in arrays])
            for arrays in zip(*(obs[t].arrays() for t in observe))
        ]
        wide = _wide_dtype(model, x0.dtype)
        out[3] = out[3].to(x0.device, wide) + torch.eye(model.dim, dtype=wide, device=x0.device)
        return tuple(t.to(x0.device, x0.dtype) for t in out)

    @staticmethod
    def backward(ctx, *grad_outputs):
        model = ctx.roll.model
        adjoints = {}
        for i, t in enumerate(ctx.observe):
            adjoints[t] = {
                f: _to_warp(g[i], model, ty)
                for f, g, ty in zip(FIELDS, grad_outputs, ctx.types)
                if g is not None
            }
        grads = ctx.roll.backward_arrays(adjoints)
        g_state = [_to_torch(grads.state0[f], ctx.device, ctx.dtype) for f in FIELDS]
        g_act = _to_torch(grads.actuation, ctx.device, ctx.dtype)
        g_E = _to_torch(grads.params["E"], ctx.device, ctx.dtype) if ctx.has_E else None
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
