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
        f = self.point_mlp(points)  # (B, N, F)
        weight = m.reshape(1, -1, 1)
        # Mean over the selected points only. A sampled mask can be empty when sum(theta) is
        # small (e^-6 of the draws at sum(theta) = 6): the denominator is floored at 1, not at
        # a tiny epsilon, so such a draw gives a zero feature with a bounded gradient -- with
        # 1e-6 the gradient w.r.t. the mask reached ~1e3 and froze the logits' Adam state.
        # A hard mask that is not empty sums to >= 1, so the floor never changes its mean.
        return (f * weight).sum(dim=1) / weight.sum(dim=1).clamp_min(1.0)

    def deploy(self, sensor_points: torch.Tensor) -> torch.Tensor:
        """Global features from the selected sensors' data alone: ``sensor_points`` is
        (B, tau, 3 d), the rows of the selected candidates in ascending index order."""
        return self.point_mlp(sensor_points).mean(dim=1)
