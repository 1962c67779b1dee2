"""The deployed observer: raw readings of the tau placed sensors -> body state in SI units.

A trained proprioception model reads **only the tau placed sensors**. `DeployedObserver` wraps
its `ProprioceptionVAE` with everything that turns raw sensor readings into a body state in SI
units, so nothing outside the network has to know the training statistics:

    raw readings (B, tau, 2 d)                           strain (1), strain rate (1/s)
      -> (x - reading_mean) / reading_std                 per channel, training-split stats
      -> append the sensors' scaled rest positions        (B, tau, 3 d) PSFE points
      -> ProprioceptionVAE.deploy / observe               latent mean, decoder
      -> y * target_std + target_mean                     (B, N_t, 2 d): m, then m/s

It is a plain `nn.Module` built from arrays; `softsense.experiments.export.load_observer`
builds it from a finished run folder, and closed-loop control (`softsense.control`) reads the
robot through it.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .proprioception import ProprioceptionVAE

__all__ = ["OUTPUTS", "DeployedObserver"]

#: Outputs a `DeployedObserver` can return, in the order they are returned.
OUTPUTS = ("state", "latent")


class DeployedObserver(nn.Module):
    """Raw readings of the tau placed sensors -> body state in m and m/s (and latent mean).

    Args:
        model: the trained `ProprioceptionVAE` (its selection layer is not used).
        indices: (tau,) candidate indices of the placed sensors, ascending.
        reading_mean, reading_std: (2 d,) training-split statistics of the raw readings.
        target_mean, target_std: (2 d,) training-split statistics of the targets (m, m/s).
        sensor_rest_scaled: (tau, d) the placed sensors' rest positions as the network saw
            them (centred on the candidates' mean, scaled to unit RMS radius): the
            ``rest_scaled`` rows of ``indices``.
        outputs: which outputs `forward` returns, a subset of `OUTPUTS` in that order:
            ``"state"`` (B, N_t, 2 d) and/or ``"latent"`` (B, latent) -- the VAE's latent mean,
            the control observer's state. One output is returned as a tensor, two as a tuple.

    ``forward(readings)``: ``readings`` (B, tau, 2 d) float32 -- per sensor, in ``indices``
    order, the diagonal Green strain (d, dimensionless) then its rate (d, 1/s).
    """

    def __init__(
        self,
        model: ProprioceptionVAE,
        indices: list[int],
        reading_mean: np.ndarray,
        reading_std: np.ndarray,
        target_mean: np.ndarray,
        target_std: np.ndarray,
        sensor_rest_scaled: np.ndarray,
        outputs: tuple[str, ...] = ("state",),
    ) -> None:
        super().__init__()
        d = model.dim
        outputs = tuple(outputs)
        if (
            not outputs
            or any(o not in OUTPUTS for o in outputs)
            or len(set(outputs)) < len(outputs)
        ):
            raise ValueError(f"outputs must be distinct names of {OUTPUTS}, got {outputs}")
        self.outputs = tuple(o for o in OUTPUTS if o in outputs)
        self.indices = [int(i) for i in indices]
        if self.indices != sorted(set(self.indices)):
            raise ValueError(f"sensor indices must be unique and ascending, got {self.indices}")
        shapes = {
            "reading_mean": (np.shape(reading_mean), (2 * d,)),
            "reading_std": (np.shape(reading_std), (2 * d,)),
            "target_mean": (np.shape(target_mean), (2 * d,)),
            "target_std": (np.shape(target_std), (2 * d,)),
            "sensor_rest_scaled": (np.shape(sensor_rest_scaled), (len(self.indices), d)),
        }
        for name, (got, want) in shapes.items():
            if tuple(got) != want:
                raise ValueError(f"{name} must have shape {want}, got {tuple(got)}")
        self.model = model.eval()
        self.dim, self.budget = d, len(self.indices)
        self.num_targets, self.latent = model.num_targets, model.latent

        def buf(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x, np.float32))

        self.register_buffer("reading_mean", buf(reading_mean))
        self.register_buffer("reading_std", buf(reading_std))
        self.register_buffer("target_mean", buf(target_mean))
        self.register_buffer("target_std", buf(target_std))
        self.register_buffer("sensor_rest_scaled", buf(sensor_rest_scaled))

    def forward(self, readings: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, ...]:
        """(B, tau, 2 d) raw readings -> state (B, N_t, 2 d) [m, m/s] and/or latent
        (B, latent), as chosen by ``outputs``."""
        x = (readings - self.reading_mean) / self.reading_std
        rest = self.sensor_rest_scaled.unsqueeze(0).expand(x.shape[0], -1, -1)
        points = torch.cat([x, rest], dim=-1)  # (B, tau, 3 d)
        z = self.model.observe(points)  # (B, latent): = model.deploy before its decoder
        result = []
        if "state" in self.outputs:
            state = self.model.decode(z)  # (B, N_t, 2 d), normalised
            result.append(state * self.target_std + self.target_mean)
        if "latent" in self.outputs:
            result.append(z)
        return result[0] if len(result) == 1 else tuple(result)
