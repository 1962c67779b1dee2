"""Shared pieces of the closed-loop control tests (disturbance suite, domain randomisation)."""

from __future__ import annotations

import numpy as np
import torch

from softsense.models import DeployedObserver, ProprioceptionVAE


def tiny_observer(tau: int) -> DeployedObserver:
    """A seeded, untrained float64 observer of ``tau`` sensors -> its 8-d latent: a
    ProprioceptionVAE with every sensor selected, identity-like normalisation (readings
    scaled by 0.01), frozen. Small and deterministic, so a closed loop through it is cheap."""
    torch.manual_seed(0)
    vae = ProprioceptionVAE(num_candidates=tau, num_targets=5, dim=2)
    vae.select.fix(torch.ones(tau))
    one = np.ones(4)
    obs = DeployedObserver(
        vae, list(range(tau)), 0 * one, 0.01 * one, 0 * one, one,
        np.linspace(-1, 1, 2 * tau).reshape(tau, 2), outputs=("latent",),
    ).double()  # fmt: skip
    return obs.requires_grad_(False)
