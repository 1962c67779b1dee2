"""PSFE and the sparse sensor selection layer."""

from __future__ import annotations

import pytest
import torch

from softsense.models import PSFE, SparseSensorSelection


def test_permutation_invariance():
    torch.manual_seed(0)
    model = PSFE(num_candidates=50, dim=2).eval()
    pts = torch.randn(3, 50, 6)
    perm = torch.randperm(50)
    # Permuting the points together with their selection leaves the output unchanged.
    mask = (torch.rand(50) > 0.5).float()
    out = model(pts, mask)
    out_perm = model(pts[:, perm], mask[perm])
    torch.testing.assert_close(out, out_perm, rtol=1e-5, atol=1e-6)


def test_deployed_model_reads_only_its_sensors_and_matches_the_masked_model():
    torch.manual_seed(1)
    model = PSFE(num_candidates=40, dim=3)
    chosen = torch.tensor([3, 7, 19, 22, 38])
    mask = torch.zeros(40)
    mask[chosen] = 1.0
    model.select.fix(mask)
    model.eval()
    pts = torch.randn(4, 40, 9)
    masked = model(pts)
    # The deployed model gets only the 5 sensors' rows; everything else is garbage here.
    deployed = model.deploy(pts[:, chosen])
    torch.testing.assert_close(masked, deployed, rtol=1e-5, atol=1e-6)
    garbage = pts.clone()
    others = torch.ones(40, dtype=torch.bool)
    others[chosen] = False
    garbage[:, others] = 1e6
    torch.testing.assert_close(model(garbage), masked, rtol=1e-5, atol=1e-6)
    assert model.select.selected().tolist() == chosen.tolist()


def test_paper_estimator_forward_and_overridden_gradient():
    sel = SparseSensorSelection(1000, "paper", init_logit=0.0)  # theta = 0.5
    gen = torch.Generator().manual_seed(0)
    b = sel(generator=gen)
    assert set(b.unique().tolist()) <= {0.0, 1.0}
    assert abs(b.mean().item() - 0.5) < 0.05  # Bernoulli(0.5)
    # d b / d theta = theta - U with the same U: recompute U from the same generator.
    gen = torch.Generator().manual_seed(0)
    u = torch.rand(1000, generator=gen)
    sel.zero_grad()
    gen = torch.Generator().manual_seed(0)
    sel(generator=gen).sum().backward()
    theta = torch.sigmoid(sel.logits.detach())
    expected = (theta - u) * theta * (1 - theta)  # chain through sigmoid
    torch.testing.assert_close(sel.logits.grad, expected)


@pytest.mark.parametrize("estimator", ["straight_through", "concrete"])
def test_other_estimators_give_gradients(estimator):
    sel = SparseSensorSelection(20, estimator)
    sel(generator=torch.Generator().manual_seed(0)).sum().backward()
    assert sel.logits.grad is not None and torch.all(sel.logits.grad.abs() > 0)
    sel.eval()
    assert set(sel().unique().tolist()) <= {0.0, 1.0}


def test_eval_and_fixed_masks_are_deterministic():
    sel = SparseSensorSelection(6, init_logit=-2.0)
    with torch.no_grad():
        sel.logits[[1, 4]] = 2.0
    sel.eval()
    assert sel().tolist() == [0, 1, 0, 0, 1, 0]
    sel.fix(torch.tensor([1.0, 0, 0, 0, 0, 1]))
    sel.train()
    assert sel().tolist() == [1, 0, 0, 0, 0, 1] and not sel.logits.requires_grad


def test_bad_arguments():
    with pytest.raises(ValueError, match="estimator must be one of"):
        SparseSensorSelection(5, "magic")
    with pytest.raises(ValueError, match="3 d = 6 features"):
        PSFE(5, 2)(torch.randn(1, 5, 4))


def test_an_empty_sampled_mask_gives_a_zero_feature_and_a_bounded_gradient():
    """Regression: an all-off draw used to divide by 1e-6, and the ~1e3 gradient froze the
    logits' Adam state for the rest of phase 1 (seen on elephant2d)."""
    torch.manual_seed(0)
    model = PSFE(num_candidates=30, dim=2)
    pts = torch.randn(4, 30, 6)
    empty = torch.zeros(30, requires_grad=True)  # a sampled mask (it carries a gradient)
    out = model(pts, empty)
    assert torch.count_nonzero(out) == 0
    out.sum().backward()
    f = model.point_mlp(pts).detach()
    # d out / d b_i = f_i / max(sum b, 1): no larger than the features themselves.
    torch.testing.assert_close(empty.grad, f.sum(dim=(0, 2)))
    # Non-empty hard masks: the floor never changes the mean.
    mask = torch.zeros(30, requires_grad=True)
    with torch.no_grad():
        mask[[7, 9]] = 1.0
    torch.testing.assert_close(model(pts, mask), model.point_mlp(pts[:, [7, 9]]).mean(1))
