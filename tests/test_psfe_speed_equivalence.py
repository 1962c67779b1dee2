"""The PSFE's fused masked pooling (issue 19, item 6) against a plain reference.

The reference is the model's definition written out with autograd: per-point MLP
``a = relu(a W^T + b)`` over every candidate, ``(f * mask).sum(1) / max(sum(mask), 1)``, the VAE
heads, the reparameterised sample and the loss. Outputs and every gradient must agree to 1e-5
relative (float32), in train mode with the same random draws, for dense, half-selected, sparse,
empty and soft masks.
"""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from softsense.models import PSFE, ProprioceptionVAE

B, N = 4, 60


def _mlp_reference(seq: nn.Sequential, points: torch.Tensor) -> torch.Tensor:
    """The point MLP layer by layer, with plain autograd ops."""
    a = points
    for layer in seq:
        a = a @ layer.weight.t() + layer.bias if isinstance(layer, nn.Linear) else layer(a)
    return a


def _reference(model: ProprioceptionVAE, points, targets, gen, mask=None):
    """(loss, recon, mean, log_var, mask) from the definition; draws as the model does: the
    selection's N uniforms, then the latent's (B, latent) normals."""
    m = model.select(generator=gen) if mask is None else mask
    f = _mlp_reference(model.psfe.point_mlp, points)
    g = (f * m.reshape(1, -1, 1)).sum(1) / m.sum().clamp_min(1.0)
    mean = g @ model.to_mean.weight.t() + model.to_mean.bias
    log_var = g @ model.to_log_var.weight.t() + model.to_log_var.bias
    z = mean + torch.randn(mean.shape, generator=gen) * torch.exp(0.5 * log_var)
    recon = _mlp_reference(model.decoder, z).reshape(len(points), -1, 2 * model.dim)
    return _loss(recon, mean, log_var, targets), recon, mean, log_var, m


def _loss(recon, mean, log_var, targets):
    kl = (-0.5 * (1 + log_var - mean**2 - log_var.exp()).sum(-1)).mean()
    return torch.mean((recon - targets) ** 2) + 1e-4 * kl


def _assert_rel(new: torch.Tensor, ref: torch.Tensor, what: str) -> None:
    err = float((new - ref).abs().max()) if ref.numel() else 0.0
    assert err <= 1e-5 * float(ref.abs().max() if ref.numel() else 0.0), (what, err)


def _grads(model, points):
    out = {name: p.grad.clone() for name, p in model.named_parameters() if p.grad is not None}
    if points.requires_grad:
        out["points"] = points.grad.clone()
    return out


CASES = {  # name: (estimator, init_logit, dim, points need a gradient, explicit mask)
    "paper-theta0.95-2d": ("paper", 3.0, 2, False, None),
    "paper-theta0.5-3d": ("paper", 0.0, 3, False, None),
    "paper-theta0.05-2d-points-grad": ("paper", -3.0, 2, True, None),
    "paper-empty-3d": ("paper", -30.0, 3, False, None),
    "straight-through-2d": ("straight_through", 0.0, 2, False, None),
    "concrete-soft-3d": ("concrete", 0.0, 3, True, None),
    "soft-mask-with-zeros-needs-grad": ("paper", 0.0, 2, False, "soft-grad"),
    "soft-mask-no-grad": ("paper", 0.0, 3, True, "soft"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_forward_and_every_gradient_match_the_plain_reference(case):
    estimator, logit, dim, points_grad, explicit = CASES[case]
    torch.manual_seed(3)
    model = ProprioceptionVAE(N, 20, dim, estimator=estimator, init_logit=logit).train()
    points = torch.randn(B, N, 3 * dim, requires_grad=points_grad)
    targets = torch.randn(B, 20, 2 * dim)
    mask = None
    if explicit is not None:
        mask = torch.rand(N, generator=torch.Generator().manual_seed(1))
        mask[::3] = 0.0
        mask.requires_grad_(explicit == "soft-grad")

    ref_mask = None if mask is None else mask.detach().clone().requires_grad_(mask.requires_grad)
    loss_ref, recon_ref, mean_ref, log_var_ref, m_ref = _reference(
        model, points, targets, torch.Generator().manual_seed(7), ref_mask
    )
    loss_ref.backward()
    ref = _grads(model, points)
    if ref_mask is not None and ref_mask.requires_grad:
        ref["mask"] = ref_mask.grad.clone()
    model.zero_grad()
    points.grad = None

    gen = torch.Generator().manual_seed(7)
    model.generator = model.select.generator = gen
    recon, mean, log_var = model(points, mask)
    loss = _loss(recon, mean, log_var, targets)
    loss.backward()
    new = _grads(model, points)
    if mask is not None and mask.requires_grad:
        new["mask"] = mask.grad.clone()

    on = int((m_ref.detach() != 0).sum())
    if case.startswith("paper-theta"):  # the masks these cases are about: some on, some off
        assert 0 < on < N, on
    if case == "paper-empty-3d":
        assert on == 0
    for what, a, b in (("loss", loss, loss_ref), ("recon", recon, recon_ref)):
        _assert_rel(a.detach(), b.detach(), what)
    _assert_rel(mean.detach(), mean_ref.detach(), "mean")
    _assert_rel(log_var.detach(), log_var_ref.detach(), "log_var")
    assert new.keys() == ref.keys()
    assert "psfe.select.logits" in new or explicit is not None
    for name in ref:
        _assert_rel(new[name], ref[name], name)


def _train(model: ProprioceptionVAE, points, targets, steps: int, reference: bool) -> None:
    gen = torch.Generator().manual_seed(11)
    model.generator = model.select.generator = gen
    opt = torch.optim.SGD(model.parameters(), lr=0.1)  # Adam would magnify float rounding
    for _ in range(steps):
        opt.zero_grad()
        if reference:
            loss = _reference(model, points, targets, gen)[0]
        else:
            loss = _loss(*model(points), targets)
        loss.backward()
        opt.step()


def test_seeded_training_is_deterministic_and_follows_the_reference_trajectory():
    torch.manual_seed(5)
    model = ProprioceptionVAE(N, 20, 2, init_logit=0.5).train()
    points, targets = torch.randn(B, N, 6), torch.randn(B, 20, 4)
    runs = [copy.deepcopy(model) for _ in range(3)]
    _train(runs[0], points, targets, 6, reference=False)
    _train(runs[1], points, targets, 6, reference=False)
    _train(runs[2], points, targets, 6, reference=True)
    for (name, a), b, r in zip(
        runs[0].named_parameters(), runs[1].parameters(), runs[2].parameters()
    ):
        assert torch.equal(a, b), name  # bit for bit
        assert not torch.equal(a, model.state_dict()[name]), name  # it trained
        torch.testing.assert_close(a, r, rtol=1e-4, atol=1e-6, msg=name)


def test_state_dict_keys_unchanged_and_a_saved_state_loads():
    model = ProprioceptionVAE(N, 20, 2)
    psfe_keys = [k for k in model.state_dict() if k.startswith("psfe.")]
    assert psfe_keys == [
        "psfe.point_mlp.0.weight",
        "psfe.point_mlp.0.bias",
        "psfe.point_mlp.2.weight",
        "psfe.point_mlp.2.bias",
        "psfe.point_mlp.4.weight",
        "psfe.point_mlp.4.bias",
        "psfe.select.logits",
        "psfe.select.fixed_mask",
        "psfe.select._extra_state",
    ]
    fresh = ProprioceptionVAE(N, 20, 2)
    fresh.load_state_dict(model.state_dict())
    points = torch.randn(B, N, 6)
    torch.testing.assert_close(fresh.eval()(points)[0], model.eval()(points)[0])


def test_any_other_point_mlp_takes_the_general_path():
    torch.manual_seed(2)
    psfe = PSFE(N, 2).train()
    psfe.point_mlp = nn.Sequential(nn.Linear(6, 16), nn.Tanh(), nn.Linear(16, 8), nn.Tanh())
    points = torch.randn(B, N, 6)
    mask = torch.rand(N).requires_grad_(True)
    out = psfe(points, mask)
    ref = (_mlp_reference(psfe.point_mlp, points) * mask[None, :, None]).sum(1) / mask.sum()
    _assert_rel(out.detach(), ref.detach(), "out")
    assert out.shape == (B, 8)
