"""Tactile sensing (paper Section V-A, Fig. 1b): PSFE at every frame -> LSTM -> one linear layer.

A grasp is T frames of the N candidates' readings. The PSFE turns each frame into a global
feature (pooling over the *selected* sensors; one mask per forward call, shared by every frame
of every sequence, as a physical sensor set is); an LSTM with 50 units reads the T features and
its last hidden state goes through one fully connected layer: 4 class logits for shape
classification (softmax cross-entropy) or one scalar for stiffness regression (log10 of
Young's modulus, standardised; squared error).
"""

from __future__ import annotations

import torch
from torch import nn

from .psfe import PSFE


class TactileLSTM(nn.Module):
    """(B, T, N, 3 d) points -> (B, outputs).

    Args:
        num_candidates: N.
        dim: d.
        outputs: 4 (shape classes) or 1 (stiffness).
        lstm_hidden: LSTM units (paper: 50).
        encoder_hidden, features, estimator, init_logit: see `PSFE`.
    """

    def __init__(
        self,
        num_candidates: int,
        dim: int,
        outputs: int,
        lstm_hidden: int = 50,
        encoder_hidden: tuple[int, ...] = (64, 128),
        features: int = 128,
        estimator: str = "paper",
        init_logit: float = 3.0,
    ) -> None:
        super().__init__()
        self.psfe = PSFE(num_candidates, dim, encoder_hidden, features, estimator, init_logit)
        self.select = self.psfe.select  # Algorithm 1 finds the selection layer here
        self.lstm = nn.LSTM(features, lstm_hidden, batch_first=True)
        self.head = nn.Linear(lstm_hidden, outputs)
        self.outputs = outputs

    def _read(self, features: torch.Tensor) -> torch.Tensor:
        _, (h, _) = self.lstm(features)  # h: (1, B, hidden), the state after the last frame
        out = self.head(h[-1])
        return out.squeeze(-1) if self.outputs == 1 else out

    def forward(self, points: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        B, T = points.shape[:2]
        g = self.psfe(points.reshape(B * T, *points.shape[2:]), mask)
        return self._read(g.reshape(B, T, -1))

    def deploy(self, sensor_points: torch.Tensor) -> torch.Tensor:
        """(B, T, tau, 3 d) points of the selected sensors only -> (B, outputs)."""
        B, T = sensor_points.shape[:2]
        g = self.psfe.deploy(sensor_points.reshape(B * T, *sensor_points.shape[2:]))
        return self._read(g.reshape(B, T, -1))
