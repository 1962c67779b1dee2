"""Learned proprioception (paper Section V-B, Fig. 1c): PSFE -> VAE latent -> full body state.

The PSFE pools the selected sensors' per-point features into a global feature; two linear maps
give the mean and log-variance of a ``latent``-dimensional Gaussian (8 in the paper; the
log-variance starts near `LOG_VAR_INIT`); a sample
(reparameterisation trick; the mean in eval mode) is decoded by an MLP with hidden layers 64 and
128 into the positions and velocities of the N_t target particles, relative to the centre of
mass and its velocity, normalised per channel. Loss = mean squared error + w_r KL(q || N(0, I)),
w_r = 1e-4.
"""

from __future__ import annotations

import torch
from torch import nn

from .psfe import PSFE, mlp

#: Initial bias of the log-variance head: the latent sample starts with std e^-3 = 0.05. With
#: PyTorch's default bias (log-variance about 0, std about 1) the reparameterised sample is
#: mostly noise in the first epochs, so the decoder learns to predict the mean state and the
#: best-validation epoch (about epoch 20 on held-out restarts) came before the latent carried
#: the signal. Measured on elephant2d heldout-large, random tau = 5, 3 split seeds, validation
#: split only: 0.714 -> 0.706 mean validation error, lower on every seed.
LOG_VAR_INIT = -6.0


class ProprioceptionVAE(nn.Module):
    """Sensor readings of the candidates -> (B, N_t, 2 d) normalised body state.

    Args:
        num_candidates: N, the candidate sensors (the PSFE's selection layer has N logits).
        num_targets: N_t, the particles whose state is reconstructed.
        dim: d (2 or 3).
        latent: size of the VAE latent (paper: 8).
        encoder_hidden, features: PSFE per-point MLP sizes.
        decoder_hidden: decoder MLP hidden sizes (paper: 64, 128).
        estimator, init_logit: see `SparseSensorSelection`.

    ``forward(points)`` takes (B, N, 3 d) points ``[strain, strain rate, rest position]`` and
    returns ``(reconstruction (B, N_t, 2 d), mean (B, latent), log_var (B, latent))``.

    Randomness: in training mode the latent sample's (B, latent) standard normals are drawn
    from the attribute ``generator`` (None, the default: torch's global generator), as the
    selection layer's uniforms are from ``select.generator``; `softsense.placement.CoLearner`
    sets both to its own generator. Eval mode draws nothing.
    """

    #: Where the latent sample's normals come from (None: torch's global generator).
    generator: torch.Generator | None = None

    def __init__(
        self,
        num_candidates: int,
        num_targets: int,
        dim: int,
        latent: int = 8,
        encoder_hidden: tuple[int, ...] = (64, 128),
        features: int = 128,
        decoder_hidden: tuple[int, ...] = (64, 128),
        estimator: str = "paper",
        init_logit: float = 3.0,
    ) -> None:
        super().__init__()
        self.psfe = PSFE(num_candidates, dim, encoder_hidden, features, estimator, init_logit)
        self.select = self.psfe.select  # Algorithm 1 finds the selection layer here
        self.to_mean = nn.Linear(features, latent)
        self.to_log_var = nn.Linear(features, latent)
        with torch.no_grad():  # no random draw: every other parameter's init is unchanged
            self.to_log_var.bias.fill_(LOG_VAR_INIT)
        self.decoder = mlp([latent, *decoder_hidden, num_targets * 2 * dim])
        self.num_targets, self.dim, self.latent = num_targets, dim, latent

    def encode(
        self, points: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, 3 d) -> latent mean and log-variance, each (B, latent)."""
        g = self.psfe(points, mask)
        return self.to_mean(g), self.to_log_var(g)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """(B, latent) -> (B, N_t, 2 d) normalised positions and velocities."""
        return self.decoder(z).reshape(-1, self.num_targets, 2 * self.dim)

    def forward(self, points: torch.Tensor, mask: torch.Tensor | None = None):
        mean, log_var = self.encode(points, mask)
        if self.training:
            eps = torch.randn(
                mean.shape, generator=self.generator, dtype=mean.dtype, device=mean.device
            )
            z = mean + eps * torch.exp(0.5 * log_var)
        else:
            z = mean
        return self.decode(z), mean, log_var

    def deploy(self, sensor_points: torch.Tensor) -> torch.Tensor:
        """The observer as it runs on the robot: (B, tau, 3 d) points of the selected sensors
        only (ascending candidate order) -> (B, N_t, 2 d) reconstruction (latent mean)."""
        return self.decode(self.to_mean(self.psfe.deploy(sensor_points)))

    def observe(self, sensor_points: torch.Tensor) -> torch.Tensor:
        """(B, tau, 3 d) selected sensors' points -> (B, latent) latent mean (the control
        observer's state)."""
        return self.to_mean(self.psfe.deploy(sensor_points))


def kl_divergence(mean: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    """KL(N(mean, exp(log_var)) || N(0, I)), summed over the latent, averaged over the batch."""
    return (-0.5 * (1 + log_var - mean**2 - log_var.exp()).sum(dim=-1)).mean()


def proprioception_loss(
    model: ProprioceptionVAE,
    points: torch.Tensor,
    targets: torch.Tensor,
    w_r: float = 1e-4,
    mask: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(loss, mse)``: loss = mse + w_r KL; mse over every target value (normalised units)."""
    recon, mean, log_var = model(points, mask)
    mse = torch.mean((recon - targets) ** 2)
    return mse + w_r * kl_divergence(mean, log_var), mse
