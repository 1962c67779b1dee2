"""Sensor imperfections: Gaussian read noise, constant bias and dead sensors.

The paper's robustness study (Spielberg et al., Sec. V-D) adds zero-mean Gaussian noise "with
1% standard deviation" to the strain and strain-rate readings. Strain (dimensionless) and
strain rate (1/s) have very different magnitudes, so here every noise level is a fraction of
the channel's own standard deviation over the data set (`channel_std`): ``sigma = 0.01`` is
the paper's 1% case. Two further, optional effects of real sensors:

- a constant bias per sensor and channel (a calibration offset), drawn once per `apply` call;
- dropout: a sensor reads exactly 0 on all its channels. Per sequence (default) a dropped
  sensor is dead for the whole sequence, which is what a broken physical sensor does; per frame
  each frame drops sensors independently (intermittent contact loss).

Everything is drawn from one NumPy generator, so a seed reproduces the output exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DROPOUT_MODES = ("sequence", "frame")


def channel_std(readings: np.ndarray, per_sensor: bool = False) -> np.ndarray:
    """Standard deviation of each channel, the scale of `NoiseModel` noise.

    Args:
        readings: clean readings of shape (..., N, K) (K = 2 d channels, see
            `softsense.sensing.channel_names`), typically a whole data set (sequences, frames).
        per_sensor: ``False`` (default) pools all sensors: std over every axis but the last,
            shape (K,). ``True`` keeps sensors apart: std over the leading axes only, (N, K).

    Returns:
        float64 array of shape (K,) or (N, K), in the channels' units (population std,
        ``ddof=0``).
    """
    r = np.asarray(readings, dtype=np.float64)
    if r.ndim < 2:
        raise ValueError(f"readings must have shape (..., N, K), got {r.shape}")
    if per_sensor:
        if r.ndim < 3:
            # One frame: every sensor has a single sample, so its own std would be 0.
            raise ValueError(
                "per_sensor=True needs at least one leading (frame) axis: shape (..., N, K), "
                f"got {r.shape}"
            )
        return r.reshape(-1, *r.shape[-2:]).std(axis=0)
    return r.reshape(-1, r.shape[-1]).std(axis=0)


def _as_rng(rng: np.random.Generator | int) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise ValueError(f"rng must be a numpy Generator or an integer seed, got {type(rng).__name__}")


@dataclass(frozen=True)
class NoiseModel:
    """Noise added to clean sensor readings; all levels are fractions of the channel std.

    Attributes:
        sigma: standard deviation of the zero-mean Gaussian read noise, as a fraction of each
            channel's std (default 0.01, the paper's 1%). Independent per frame, sensor and
            channel (white noise).
        bias: standard deviation of a constant offset per sensor and channel, as a fraction of
            the channel std (default 0: none). Drawn once per `apply` call from
            ``N(0, (bias * std)^2)`` and added to every frame of every sequence (the same
            physical sensors read all of them).
        dropout: probability in [0, 1] that a sensor reads 0 on all channels (default 0).
        dropout_mode: ``"sequence"`` (default): a dropped sensor is dead for a whole sequence;
            ``"frame"``: every frame drops sensors independently.
    """

    sigma: float = 0.01
    bias: float = 0.0
    dropout: float = 0.0
    dropout_mode: str = "sequence"

    def __post_init__(self) -> None:
        for name in ("sigma", "bias"):
            value = getattr(self, name)
            if not _is_real(value) or not math.isfinite(value) or value < 0:
                raise ValueError(
                    f"NoiseModel.{name} must be a finite fraction >= 0 of the channel std, "
                    f"got {value!r}"
                )
        if not _is_real(self.dropout) or not 0.0 <= self.dropout <= 1.0:
            raise ValueError(
                f"NoiseModel.dropout must be a probability in [0, 1], got {self.dropout!r}"
            )
        if self.dropout_mode not in DROPOUT_MODES:
            raise ValueError(
                f"NoiseModel.dropout_mode must be one of {DROPOUT_MODES}, got {self.dropout_mode!r}"
            )

    def apply(
        self,
        readings: np.ndarray,
        channel_std: np.ndarray,
        rng: np.random.Generator | int,
        sequence_axes: int = 0,
    ) -> np.ndarray:
        """Noisy copy of ``readings`` (the input is not modified).

        ``out = keep * (readings + b + e)`` with bias ``b ~ N(0, (bias std)^2)`` of shape
        (N, K), noise ``e ~ N(0, (sigma std)^2)`` per entry and ``keep`` the 0/1 dropout mask
        (a dropped sensor reads exactly 0, noise included).

        Args:
            readings: clean readings of shape (..., N, K): leading axes (sequences, frames),
                N sensors, K channels (strain then rate, see `channel_names`).
            channel_std: per-channel scale, shape (K,) or (N, K) (see `channel_std`), in the
                channels' units; >= 0 and finite. A zero std gets no noise or bias.
            rng: a NumPy Generator, or an integer seed for a fresh one. Draw order (fixed, so a
                seed reproduces the output): bias, dropout mask, read noise; each draw is
                skipped when its level is 0.
            sequence_axes: how many leading axes index independent sequences (e.g. 1 for
                readings of shape (B, T, N, K)); the remaining leading axes are frames of one
                sequence. Only ``dropout_mode="sequence"`` uses it: a sensor is dead for all
                frames of a sequence. Default 0: the whole array is one sequence.

        Returns:
            Array of the shape of ``readings``; its float dtype (float64 for integer input).
        """
        r = np.asarray(readings)
        if r.ndim < 2:
            raise ValueError(f"readings must have shape (..., N, K), got {r.shape}")
        dtype = r.dtype if np.issubdtype(r.dtype, np.floating) else np.dtype(np.float64)
        n, k = r.shape[-2:]
        std = np.asarray(channel_std, dtype=np.float64)
        if std.shape not in ((k,), (n, k)):
            raise ValueError(
                f"channel_std must have shape ({k},) or ({n}, {k}) for readings of shape "
                f"{r.shape}, got {std.shape}"
            )
        if not np.all(np.isfinite(std)) or np.any(std < 0):
            raise ValueError("channel_std must be finite and >= 0")
        lead = r.shape[:-2]
        if not 0 <= int(sequence_axes) <= len(lead):
            raise ValueError(
                f"sequence_axes must lie in [0, {len(lead)}] for readings of shape {r.shape}, "
                f"got {sequence_axes}"
            )
        gen = _as_rng(rng)
        out = r.astype(np.float64, copy=True)
        if self.bias > 0:
            out += self.bias * np.broadcast_to(std, (n, k)) * gen.standard_normal((n, k))
        keep = None
        if self.dropout > 0:
            if self.dropout_mode == "sequence":
                # One alive/dead draw per (sequence, sensor), broadcast over its frames.
                seq = lead[: int(sequence_axes)]
                mask_shape = seq + (1,) * (len(lead) - len(seq)) + (n, 1)
            else:
                mask_shape = lead + (n, 1)
            keep = gen.random(mask_shape) >= self.dropout
        if self.sigma > 0:
            out += self.sigma * std * gen.standard_normal(r.shape)
        if keep is not None:
            out = np.where(keep, out, 0.0)
        return out.astype(dtype, copy=False)


def _is_real(value) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
