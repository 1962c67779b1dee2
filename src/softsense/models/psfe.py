"""The Particle Sparsifying Feature Extractor (PSFE) and its sparse sensor selection layer.

Paper Section IV. Each of the N candidate sensors is a point with features
``[strain diagonal (d), strain-rate diagonal (d), rest position (d)]`` (3 d values); a shared
per-point MLP maps it to a feature vector and an order-invariant mean over the *selected*
points gives the global feature. The selection is the Sparse Sensor Selection Layer (SSSL):
logits W, theta = sigmoid(W), b = ceil(theta - U) with U ~ Unif(0, 1), and the backward pass
overrides d b / d theta = theta - U (the paper's estimator, Eq. 3). A straight-through and a
concrete (Gumbel-sigmoid) estimator are offered for ablation.

Because pooling runs over the selected points only, a model deployed with its tau sensors reads
only those sensors' data and gives exactly the output of the masked model (`PSFE.deploy`).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.autograd.function import once_differentiable

ESTIMATORS = ("paper", "straight_through", "concrete")


class _PaperBernoulli(torch.autograd.Function):
    """b = ceil(theta - U) forward; d b / d theta := theta - U backward (paper Eq. 2-3)."""

    @staticmethod
    def forward(ctx, theta: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(theta, u)
        return torch.ceil(theta - u).clamp(0.0, 1.0)

    @staticmethod
    def backward(ctx, grad_b: torch.Tensor):
        theta, u = ctx.saved_tensors
        return grad_b * (theta - u), None


class SparseSensorSelection(nn.Module):
    """Stochastic binary mask over N candidate sensors.

    Args:
        num_candidates: N.
        estimator: ``"paper"`` (b = ceil(theta - U), gradient theta - U), ``"straight_through"``
            (Bernoulli sample, identity gradient) or ``"concrete"`` (relaxed Bernoulli with
            ``temperature``; hard 0/1 in eval mode).
        init_logit: initial W (sigmoid(3) = 0.95: start with almost every sensor on).

    In training mode `forward` samples a mask (N,); in eval mode, and once `fix` has been
    called (Algorithm 1's rounding), the mask is deterministic: ``round(theta)`` or the fixed
    selection.

    The state dict holds the fixed selection whole: the ``fixed_mask`` buffer (N,) and, as the
    module's extra state (key ``<prefix>_extra_state``), the flag that the model uses it -- a
    0-d bool tensor, so ``torch.load(..., weights_only=True)`` reads it. Loading a fixed
    model's state into a fresh layer therefore gives a fixed layer with the same mask (W not
    trainable), not ``round(theta)``.

    Randomness: a sample's U ~ Unif(0, 1) is drawn from the ``generator`` given to `forward`,
    else from the attribute ``generator`` (a `torch.Generator` on the logits' device; None,
    the default: torch's global generator). `softsense.placement.CoLearner` sets the
    attribute to its own generator, so training draws nothing from the global stream.
    """

    #: Where `forward` draws its uniforms when none is passed (None: torch's global generator).
    generator: torch.Generator | None = None

    def __init__(
        self,
        num_candidates: int,
        estimator: str = "paper",
        init_logit: float = 3.0,
        temperature: float = 0.5,
    ) -> None:
        super().__init__()
        if estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
        if num_candidates < 1:
            raise ValueError(f"num_candidates must be >= 1, got {num_candidates}")
        self.estimator = estimator
        self.temperature = float(temperature)
        self.logits = nn.Parameter(torch.full((num_candidates,), float(init_logit)))
        self.register_buffer("fixed_mask", torch.zeros(num_candidates))
        self.fixed = False

    @property
    def theta(self) -> torch.Tensor:
        """(N,) selection probabilities sigmoid(W)."""
        return torch.sigmoid(self.logits)

    def fix(self, mask: torch.Tensor) -> None:
        """Freeze the selection to a 0/1 ``mask`` (N,); W no longer trains."""
        self.fixed_mask.copy_(mask.detach().to(self.fixed_mask.dtype))
        self.fixed = True
        self.logits.requires_grad_(False)

    def get_extra_state(self) -> torch.Tensor:
        """The ``fixed`` flag, a 0-d bool tensor (what the state dict stores beside
        ``fixed_mask``)."""
        return torch.tensor(self.fixed)

    def set_extra_state(self, state: torch.Tensor) -> None:
        """Restore the ``fixed`` flag (``fixed_mask`` is a buffer, loaded before this):
        fixed, W stops training as after `fix`; not fixed, W trains again."""
        self.fixed = bool(state)
        self.logits.requires_grad_(not self.fixed)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        flag, mask = prefix + "_extra_state", state_dict.get(prefix + "fixed_mask")
        if flag not in state_dict and isinstance(mask, torch.Tensor):
            # A state dict written before the flag was stored (old model.pt and
            # checkpoint.pt files): only `fix` writes a non-zero fixed_mask (nothing else
            # fills the buffer, and an unfixed layer keeps it zero), so a non-zero one means
            # the layer was fixed. ``state_dict`` is `load_state_dict`'s own copy.
            state_dict[flag] = torch.tensor(bool((mask != 0).any()))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def selected(self) -> torch.Tensor:
        """Indices of the sensors of the deterministic mask."""
        return torch.nonzero(self.deterministic_mask() > 0.5).flatten()

    def deterministic_mask(self) -> torch.Tensor:
        return self.fixed_mask if self.fixed else torch.round(self.theta.detach())

    def forward(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """(N,) mask: sampled in training mode (N uniforms from ``generator``, else from
        ``self.generator``), deterministic otherwise (draws nothing)."""
        if self.fixed or not self.training:
            return self.deterministic_mask()
        theta = self.theta
        gen = self.generator if generator is None else generator
        u = torch.rand(theta.shape, generator=gen, device=theta.device, dtype=theta.dtype)
        if self.estimator == "paper":
            return _PaperBernoulli.apply(theta, u)
        if self.estimator == "straight_through":
            hard = (u < theta).to(theta.dtype)
            return hard + theta - theta.detach()
        # Concrete / Gumbel-sigmoid relaxation of Bernoulli(theta).
        noise = torch.log(u) - torch.log1p(-u)
        return torch.sigmoid((self.logits + noise) / self.temperature)


def mlp(sizes: list[int], final_activation: bool = False) -> nn.Sequential:
    """ReLU MLP with the given layer sizes."""
    layers: list[nn.Module] = []
    for k, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if k < len(sizes) - 2 or final_activation:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def _linear_relu_pairs(seq: nn.Module) -> list[nn.Linear] | None:
    """The Linear layers of ``seq`` when it is Linear, ReLU, Linear, ReLU, ... (every Linear
    with a bias and followed by a ReLU, as `PSFE` builds it); None for any other module."""
    mods = list(seq) if isinstance(seq, nn.Sequential) else []
    pairs = list(zip(mods[0::2], mods[1::2]))
    ok = len(mods) > 0 and len(mods) % 2 == 0
    ok = ok and all(type(r) is nn.ReLU and not r.inplace for _, r in pairs)
    ok = ok and all(type(lin) is nn.Linear and lin.bias is not None for lin, _ in pairs)
    return [lin for lin, _ in pairs] if ok else None


class _MaskedPointSum(torch.autograd.Function):
    """``sum_n mask_n relu-MLP(points)[:, n]`` (B, F) with a hand-written backward.

    ``apply(points (B, N, C), mask (N,), W_1, b_1, ..., W_L, b_L)``, every layer
    ``a = relu(a W^T + b)``: the same numbers, and the same gradients w.r.t. every input, as
    autograd through ``(point_mlp(points) * mask[:, None]).sum(1)`` -- up to float rounding --
    in fewer passes over the (B N, F) activations (the ReLUs in place, the pooling and the
    mask's gradient as matrix products, no (B, N, F) temporaries of the masked product), so
    fewer large allocations, which on CPU cost page faults each step.

    Candidates with ``mask_n == 0`` (the unselected ones of a hard sample) contribute nothing
    to the output nor to any parameter's gradient: their rows run forward without saving
    activations, only for the mask's gradient ``d total / d mask_n = f_n . grad`` (skipped
    when the mask needs no gradient), and the backward through the MLP runs on the selected
    rows alone. Differentiable once (no double backward).
    """

    @staticmethod
    def forward(ctx, points: torch.Tensor, mask: torch.Tensor, *params: torch.Tensor):
        B, N, C = points.shape
        weights, biases = params[0::2], params[1::2]
        on = mask != 0
        k = int(on.sum())
        sel = rest = None
        if k == N:
            x, m_sel = points.reshape(B * N, C), mask
        else:
            sel, rest = torch.nonzero(on).flatten(), torch.nonzero(~on).flatten()
            x, m_sel = points[:, sel].reshape(B * k, C), mask[sel]
        acts = [x]  # the input and each layer's output, (B k, width)
        for w, b in zip(weights, biases):
            acts.append(torch.addmm(b, acts[-1], w.t()).clamp_min_(0.0))
        F = acts[-1].shape[1]
        total = torch.matmul(m_sel, acts[-1].view(B, k, F))  # (B, F)
        f_rest = None
        if rest is not None and ctx.needs_input_grad[1]:
            r = points[:, rest].reshape(B * (N - k), C)
            for w, b in zip(weights, biases):
                r = torch.addmm(b, r, w.t()).clamp_min_(0.0)
            f_rest = r.view(B, N - k, F)
        ctx.sizes = (B, N, C, k, F)
        ctx.save_for_backward(m_sel, sel, rest, f_rest, *acts, *weights)
        return total

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: torch.Tensor):
        B, N, C, k, F = ctx.sizes
        m_sel, sel, rest, f_rest, *saved = ctx.saved_tensors
        L = (len(saved) - 1) // 2
        acts, weights = saved[: L + 1], saved[L + 1 :]
        grad_points = grad_mask = None
        grads: list[torch.Tensor | None] = [None] * (2 * L)
        if ctx.needs_input_grad[1]:  # d total / d mask_n = sum_b f[b, n] . grad[b]
            grad_mask = torch.einsum("bnf,bf->n", acts[-1].view(B, k, F), grad)
            if sel is not None:
                full = grad.new_zeros(N)
                full[sel] = grad_mask
                full[rest] = torch.einsum("bnf,bf->n", f_rest, grad)
                grad_mask = full
        if ctx.needs_input_grad[0] or any(ctx.needs_input_grad[2:]):
            g = (grad.unsqueeze(1) * m_sel.view(1, k, 1)).view(B * k, F)  # d / d output
            for i in range(L - 1, -1, -1):
                # Through the ReLU in place (its output is > 0 where its input was), then
                # the layer's weight (as (a^T g)^T: far faster when a is narrow), bias, input.
                torch.ops.aten.threshold_backward.grad_input(g, acts[i + 1], 0.0, grad_input=g)
                grads[2 * i] = acts[i].t().mm(g).t().contiguous()
                grads[2 * i + 1] = g.sum(0)
                if i > 0 or ctx.needs_input_grad[0]:
                    g = g.mm(weights[i])
            if ctx.needs_input_grad[0]:
                grad_points = g.view(B, k, C)
                if sel is not None:
                    grad_points = g.new_zeros(B, N, C).index_copy_(1, sel, grad_points)
        return (grad_points, grad_mask, *grads)


class PSFE(nn.Module):
    """PointNet-style feature extractor over the candidate sensors.

    Input ``points``: (B, N, 3 d) -- ``[strain (d), strain rate (d), rest position (d)]`` per
    candidate (normalised). Output: (B, F) global features, the mean of the per-point features
    over the selected points (mask from the `SparseSensorSelection` ``self.select``).

    Args:
        num_candidates: N.
        dim: d (2 or 3).
        hidden: per-point MLP hidden sizes; ``features``: F.
        estimator: see `SparseSensorSelection`.
    """

    def __init__(
        self,
        num_candidates: int,
        dim: int,
        hidden: tuple[int, ...] = (64, 128),
        features: int = 128,
        estimator: str = "paper",
        init_logit: float = 3.0,
    ) -> None:
        super().__init__()
        self.dim = dim
        self.point_mlp = mlp([3 * dim, *hidden, features], final_activation=True)
        self.select = SparseSensorSelection(num_candidates, estimator, init_logit)
        self.features = features

    def forward(self, points: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        if points.shape[-1] != 3 * self.dim:
            raise ValueError(
                f"points must have 3 d = {3 * self.dim} features per point, got {points.shape[-1]}"
            )
        m = self.select() if mask is None else mask  # (N,)
        if not m.requires_grad and bool(((m == 0) | (m == 1)).all()):
            # A hard mask that needs no gradient (fixed placement, eval): run the point MLP on
            # the selected points only -- the same numbers as the masked mean, N / tau cheaper.
            idx = torch.nonzero(m).flatten()
            if len(idx) == 0:
                return points.new_zeros(points.shape[0], self.features)
            return self.deploy(points[:, idx])
        layers = _linear_relu_pairs(self.point_mlp)
        if layers is None or points.dim() != 3 or m.dim() != 1 or m.dtype != points.dtype:
            f = self.point_mlp(points)  # (B, N, F): the general path, any point MLP
            total = (f * m.reshape(1, -1, 1)).sum(dim=1)
        else:
            params = [t for lin in layers for t in (lin.weight, lin.bias)]
            total = _MaskedPointSum.apply(points, m, *params)
        # Mean over the selected points only. A sampled mask can be empty when sum(theta) is
        # small (e^-6 of the draws at sum(theta) = 6): the denominator is floored at 1, not at
        # a tiny epsilon, so such a draw gives a zero feature with a bounded gradient -- with
        # 1e-6 the gradient w.r.t. the mask reached ~1e3 and froze the logits' Adam state.
        # A hard mask that is not empty sums to >= 1, so the floor never changes its mean.
        return total / m.reshape(1, -1, 1).sum(dim=1).clamp_min(1.0)

    def deploy(self, sensor_points: torch.Tensor) -> torch.Tensor:
        """Global features from the selected sensors' data alone: ``sensor_points`` is
        (B, tau, 3 d), the rows of the selected candidates in ascending index order."""
        return self.point_mlp(sensor_points).mean(dim=1)
