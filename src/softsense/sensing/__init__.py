"""Strain sensors on MPM particles: readings, candidate sites and sensor noise.

- `sensor_readings` / `launch_sensor_readings` (Warp, differentiable) and
  `sensor_readings_numpy`: per sensor the diagonal Green strain and strain rate, ``2 d``
  channels ordered as `channel_names` says (strain first, then rate).
- `choose_candidates`: the seeded random candidate set (400 particles in the paper), also the
  reconstruction targets of proprioception.
- `NoiseModel` and `channel_std`: Gaussian noise, bias and dead sensors, scaled per channel.
"""

from .candidates import DEFAULT_NUM_CANDIDATES, candidate_rest_positions, choose_candidates
from .noise import DROPOUT_MODES, NoiseModel, channel_std
from .strain import (
    CHANNEL_NAMES,
    as_index_array,
    channel_names,
    launch_sensor_readings,
    num_channels,
    sensor_launch_spec,
    sensor_readings,
    sensor_readings_numpy,
    sensor_readings_torch,
    strain_kernels,
)

__all__ = [
    "CHANNEL_NAMES",
    "DEFAULT_NUM_CANDIDATES",
    "DROPOUT_MODES",
    "NoiseModel",
    "as_index_array",
    "candidate_rest_positions",
    "channel_names",
    "channel_std",
    "choose_candidates",
    "launch_sensor_readings",
    "num_channels",
    "sensor_launch_spec",
    "sensor_readings",
    "sensor_readings_numpy",
    "sensor_readings_torch",
    "strain_kernels",
]
