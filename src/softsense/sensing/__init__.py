"""Strain sensors on MPM particles: readings, candidate sites, sensor noise and network inputs.

- `sensor_readings` / `launch_sensor_readings` (Warp, differentiable; ``numpy=True`` for a
  NumPy copy) and `sensor_readings_numpy`: per sensor the diagonal Green strain and strain
  rate, ``2 d`` channels ordered as `channel_names` says (strain first, then rate).
- `record_readings`: a rollout's readings of the candidates every k-th step, (frames, N, 2 d).
- `choose_candidates`: the seeded random candidate set (400 particles in the paper), also the
  reconstruction targets of proprioception.
- `NoiseModel` and `channel_std`: Gaussian noise, bias and dead sensors, scaled per channel.
- `Normalizer`, `scaled_rest`, `with_rest`: the learned parts' inputs (per-channel
  training-split normalisation, rest positions at unit RMS radius).

Names are loaded on first use (PEP 562): the NumPy-only helpers (`Normalizer`, candidates,
noise) import without Warp, which only the readings need.
"""

from __future__ import annotations

from ..lazy import lazy_exports

#: Public name -> the submodule that defines it.
_EXPORTS = {
    "DEFAULT_NUM_CANDIDATES": "candidates",
    "candidate_rest_positions": "candidates",
    "choose_candidates": "candidates",
    "DROPOUT_MODES": "noise",
    "NoiseModel": "noise",
    "channel_std": "noise",
    "Normalizer": "normalize",
    "scaled_rest": "normalize",
    "with_rest": "normalize",
    "record_readings": "record",
    "CHANNEL_NAMES": "strain",
    "as_index_array": "strain",
    "channel_names": "strain",
    "launch_sensor_readings": "strain",
    "num_channels": "strain",
    "sensor_launch_spec": "strain",
    "sensor_readings": "strain",
    "sensor_readings_numpy": "strain",
    "sensor_readings_torch": "strain",
    "strain_kernels": "strain",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
