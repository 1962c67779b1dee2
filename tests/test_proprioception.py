"""The proprioception head: shapes, the deployed observer, the KL term, learning a planted map."""

from __future__ import annotations

import torch

from softsense.models import ProprioceptionVAE, kl_divergence, proprioception_loss


def test_shapes_and_deterministic_eval():
    torch.manual_seed(0)
    model = ProprioceptionVAE(num_candidates=30, num_targets=12, dim=3, latent=8)
    pts = torch.randn(5, 30, 9)
    recon, mean, log_var = model(pts)
    assert recon.shape == (5, 12, 6) and mean.shape == (5, 8) and log_var.shape == (5, 8)
    model.eval()
    torch.testing.assert_close(model(pts)[0], model(pts)[0])  # latent mean, fixed mask


def test_deployed_observer_reads_only_its_sensors_and_matches_the_masked_model():
    torch.manual_seed(1)
    model = ProprioceptionVAE(num_candidates=25, num_targets=10, dim=2)
    chosen = torch.tensor([2, 9, 11, 20])
    mask = torch.zeros(25)
    mask[chosen] = 1.0
    model.select.fix(mask)
    model.eval()
    pts = torch.randn(6, 25, 6)
    deployed = model.deploy(pts[:, chosen])
    torch.testing.assert_close(model(pts)[0], deployed, rtol=1e-5, atol=1e-6)
    # The masked mean written out in full (the path Algorithm 1 trains through) agrees too.
    f = model.psfe.point_mlp(pts)
    pooled = (f * mask[None, :, None]).sum(1) / mask.sum()
    torch.testing.assert_close(model.decode(model.to_mean(pooled)), deployed, rtol=1e-5, atol=1e-6)
    assert model.observe(pts[:, chosen]).shape == (6, 8)


def test_kl_matches_torch_distributions():
    mean, log_var = torch.randn(7, 8), torch.randn(7, 8)
    q = torch.distributions.Normal(mean, torch.exp(0.5 * log_var))
    p = torch.distributions.Normal(torch.zeros(8), torch.ones(8))
    expected = torch.distributions.kl_divergence(q, p).sum(-1).mean()
    torch.testing.assert_close(kl_divergence(mean, log_var), expected)


def _planted() -> tuple[torch.Tensor, torch.Tensor]:
    """(600, 20, 6) points and (600, 10, 4) unit-variance targets, a fixed linear image of 3
    hidden factors that sensors 0-4 read directly (the other sensors read noise)."""
    g = torch.Generator().manual_seed(0)
    factors = torch.randn(600, 3, generator=g)
    readings = torch.randn(600, 20, 4, generator=g) * 0.1
    readings[:, :5, 0] = factors @ torch.randn(3, 5, generator=g)
    rest = torch.randn(20, 2, generator=g)
    pts = torch.cat([readings, rest.expand(600, 20, 2)], -1)
    targets = (factors @ torch.randn(3, 40, generator=g)).reshape(600, 10, 4)
    return pts, (targets - targets.mean(0)) / targets.std(0)


def test_latent_sample_starts_near_its_mean_so_the_first_epochs_learn_the_signal():
    """With a log-variance near 0 at initialisation the decoder's input is mostly noise and
    it first learns the mean state (held-out MSE 0.91-0.94 after 2 epochs on the planted
    problem); starting at `LOG_VAR_INIT` the same 2 epochs already explain > 15 %."""
    from softsense.models.proprioception import LOG_VAR_INIT

    torch.set_num_threads(1)
    pts, targets = _planted()
    mask = torch.zeros(20)
    mask[:5] = 1.0
    for seed in range(4):
        torch.manual_seed(seed)
        model = ProprioceptionVAE(20, 10, 2, latent=8)
        model.select.fix(mask)
        _, _, log_var = model(pts[:50])
        assert float(torch.exp(0.5 * log_var).max()) < 2 * torch.exp(
            torch.tensor(0.5 * LOG_VAR_INIT)
        )
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        for _ in range(2):
            for i in range(0, 500, 16):
                opt.zero_grad()
                proprioception_loss(model, pts[i : i + 16], targets[i : i + 16])[0].backward()
                opt.step()
        model.eval()
        with torch.no_grad():
            assert proprioception_loss(model, pts[500:], targets[500:])[1] < 0.85


def test_learns_a_planted_low_dimensional_body_state():
    """Targets are a fixed linear image of 3 hidden factors that sensors 0-4 read directly: the
    VAE with those 5 sensors must explain almost all of the target variance."""
    torch.set_num_threads(1)
    pts, targets = _planted()
    torch.manual_seed(0)
    model = ProprioceptionVAE(20, 10, 2, latent=8)
    mask = torch.zeros(20)
    mask[:5] = 1.0
    model.select.fix(mask)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(150):
        for i in range(0, 500, 50):
            opt.zero_grad()
            proprioception_loss(model, pts[i : i + 50], targets[i : i + 50])[0].backward()
            opt.step()
    model.eval()
    with torch.no_grad():
        mse = proprioception_loss(model, pts[500:], targets[500:])[1]
    assert mse < 0.1  # targets have unit variance: > 90% explained on held-out frames


def test_train_benchmark_reports_its_figures_and_machine():
    from softsense.bench.train_bench import run_train_benchmark

    r = run_train_benchmark(dim=3, candidates=40, budget=4, batch=4, steps=2)
    for key in ("train_frames_per_s_sparsify", "train_frames_per_s_fixed"):
        assert r[key] > 0
    assert 0 < r["observer_latency_ms_median"] <= r["observer_latency_ms_p99"]
    assert r["candidates"] == 40 and r["budget"] == 4 and r["dim"] == 3 and r["machine"]
