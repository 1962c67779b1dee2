"""The network inputs of every candidate: normalised readings and a scaled rest position.

Every learned part reads a candidate as the point ``[readings (2 d), rest position (d)]``:

- `Normalizer`: readings (and targets) standardised per channel with statistics of the
  *training* frames only (fit on the training split, applied to every split).
- `scaled_rest`: rest positions centred and scaled to unit RMS radius.
- `with_rest`: the two put together, (..., N, 2 d) -> (..., N, 3 d).

Here, in ``sensing``, because every layer that builds those inputs may import it: the training
runs' datasets (``data``, ``experiments``) and the in-memory learned strategy (``placement``)
use this one copy. NumPy only at import; `with_rest` imports torch when it is called.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

__all__ = ["Normalizer", "scaled_rest", "with_rest"]


@dataclass
class Normalizer:
    """``(x - mean) / std`` per channel (last axis); std floors at 1e-12 for dead channels.

    Attributes:
        mean: (c,) float64, the channels' means over the fitted values (their units).
        std: (c,) float64, their standard deviations (population, ``ddof=0``), at least 1e-12.
    """

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, values: np.ndarray) -> Normalizer:
        """Statistics of ``values`` (..., c) over every axis but the last (in float64)."""
        flat = values.reshape(-1, values.shape[-1]).astype(np.float64)
        return cls(flat.mean(axis=0), np.maximum(flat.std(axis=0), 1e-12))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(..., c) values -> (..., c) float32 normalised values."""
        return ((x - self.mean) / self.std).astype(np.float32)

    def inverse(self, x: np.ndarray) -> np.ndarray:
        """(..., c) normalised values -> (..., c) values in the fitted units (float64)."""
        return x * self.std + self.mean


def scaled_rest(rest: np.ndarray) -> np.ndarray:
    """(N, d) rest positions centred and scaled to unit RMS radius (the network's input)."""
    centred = rest - rest.mean(axis=0)
    return (centred / np.sqrt((centred**2).sum(axis=1).mean())).astype(np.float32)


def with_rest(readings: torch.Tensor, rest_scaled: np.ndarray) -> torch.Tensor:
    """(..., N, 2 d) readings -> (..., N, 3 d) points with each candidate's scaled rest position
    (``rest_scaled`` (N, d), `scaled_rest`)."""
    import torch

    r = torch.from_numpy(rest_scaled)
    return torch.cat([readings, r.expand(*readings.shape[:-1], r.shape[-1])], dim=-1)
