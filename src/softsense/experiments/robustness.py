"""Table IV: how a deployed observer degrades when its sensors misbehave (issue 17, item 8).

Every finished run (`train._finish`, after the best-validation network is loaded) scores that
network once more on the TEST split, each time with the readings of the run's tau sensors
corrupted at evaluation time -- the network trained on clean readings (plus the run's own read
noise ``RunConfig.noise``, if any: then the test split already carries that noise and these
corruptions come on top). The score is the task's headline error (`LearningTask.error`, with
the run's placement mask), so a key reads like ``test_error_at_best_val`` of a worse sensor.

Units: the network's own. Readings are normalised before the network sees them (per channel
for proprioception, per sensor for the tactile tasks' ``reading_scale = "sensor"``), so "a
sensor's std" is that sensor's per-channel standard deviation over every frame of the training
split, in those units (`sensor_statistics`; population std, as
`softsense.sensing.noise.channel_std`). Issue 17 found that 1 % of the *pooled* channel std
changed nothing: a sensor that barely moves got noise far above its own signal, a lively one
far below it. Scaling by each sensor's own spread asks what a given signal-to-noise ratio does.

=================  ============================================================================
key                corruption of every test sample (only the readings of the tau sensors; the
                   rest positions appended as features stay exact)
=================  ============================================================================
``noise_1``        Gaussian read noise, std 1 % of each sensor's own std (per sensor and
``noise_5``        channel), independent per frame, sensor and channel (white noise, drawn by
``noise_10``       `softsense.sensing.noise.NoiseModel`); the error is the mean over
                   `NOISE_DRAWS` = 3 draws. Draw k comes from
                   ``numpy.random.default_rng((30_000 + seed, k))``: fixed per run seed, and the
                   same standard normals for every level (common random numbers), so the three
                   levels differ only in scale, never in luck
``dropout_mean``   one dead sensor: sensor j's readings (all channels, every frame) replaced by
``dropout_worst``  its training-split mean -- a dead sensor read as its calibration value, not
                   masked out (the network still gets its rest position and a plausible
                   reading); mean and worst (largest) error over the sensors j. With tau >
                   `DROPOUT_SENSORS` = 20 (``full``: N sensors) a fixed random subset of 20 of
                   them (drawn with ``default_rng((30_000 + seed, DROPOUT_STREAM))``) is
                   dropped in turn, so ``dropout_worst`` of such a run is the worst of 20
``bias_10``        a calibration drift: every tau sensor's every reading offset by +10 % of its
                   own std (sign convention: added, ``reading + 0.1 * std``, on every channel)
=================  ============================================================================

Cost: 3 x 3 noise passes, one bias pass and min(tau, 20) dropout passes of the test split, each
one `LearningTask.error` (a fixed mask runs the point network on the tau sensors only).
`softsense.sensing.noise.NoiseModel` draws the read noise; its own bias (a random offset of
random sign) and dropout (a sensor reading 0) are not what Table IV asks, so those two are
written here.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

    from .tasks.base import LearningTask, TaskData

__all__ = [
    "BIAS",
    "DROPOUT_SENSORS",
    "KEYS",
    "NOISE_DRAWS",
    "NOISE_LEVELS",
    "SEED_OFFSET",
    "dropout_sensors",
    "noise_rng",
    "robustness",
    "sensor_statistics",
]

#: Read-noise levels: key -> std as a fraction of each sensor's own std.
NOISE_LEVELS = {"noise_1": 0.01, "noise_5": 0.05, "noise_10": 0.10}
#: Draws of read noise averaged per level.
NOISE_DRAWS = 3
#: The bias, a fraction of each sensor's own std, added to every reading.
BIAS = 0.10
#: At most this many sensors are dropped in turn (a fixed random subset of larger placements).
DROPOUT_SENSORS = 20
#: Seed offset of the corruptions' generators (the run's seed added).
SEED_OFFSET = 30_000
#: The stream of the dropout subset's generator (noise draws use streams 0, 1, ...).
DROPOUT_STREAM = 1_000
#: The keys of ``metrics.json["robustness"]``, in table order.
KEYS = (*NOISE_LEVELS, "dropout_mean", "dropout_worst", "bias_10")


def noise_rng(seed: int, stream: int) -> np.random.Generator:
    """The generator of one corruption stream of the run ``seed``: ``default_rng((30_000 +
    seed, stream))`` -- the same draws every time."""
    return np.random.default_rng((SEED_OFFSET + int(seed), int(stream)))


def sensor_statistics(train: torch.Tensor, indices, channels: int) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) of each sensor of ``indices`` and channel over every training frame.

    Args:
        train: the training split's points, (F, N, 3 d) frames or (S, T, N, 3 d) sequences,
            normalised readings first (``channels`` = 2 d of them), then rest positions.
        indices: (tau,) candidate indices.
        channels: how many leading features are readings (2 d).

    Returns:
        Two float64 arrays (tau, channels) in the network's units: the mean and the population
        std (`softsense.sensing.noise.channel_std` with ``per_sensor=True``) over every frame
        (and sequence) of the split.
    """
    from ..sensing.noise import channel_std

    readings = train[..., _index(indices), :channels].double().numpy()
    flat = readings.reshape(-1, *readings.shape[-2:])
    return flat.mean(axis=0), channel_std(flat, per_sensor=True)


def dropout_sensors(tau: int, seed: int) -> np.ndarray:
    """Positions (into the placement's indices) of the sensors dropped in turn: all ``tau``,
    or a fixed random subset of `DROPOUT_SENSORS` of them, sorted, when tau is larger."""
    if tau <= DROPOUT_SENSORS:
        return np.arange(tau)
    rng = noise_rng(seed, DROPOUT_STREAM)
    return np.sort(rng.choice(tau, size=DROPOUT_SENSORS, replace=False))


def robustness(
    task: LearningTask,
    model,
    data: TaskData,
    indices,
    seed: int,
    levels: dict[str, float] | None = None,
    draws: int = NOISE_DRAWS,
) -> dict[str, float]:
    """The task's test error of ``model`` under every corruption of the module docstring.

    Args:
        task: scores with ``task.error(model, points, targets, mask)`` (eval mode).
        model: the trained network (the run's best-validation one).
        data: the run's data with its test split (``points["test"]``: (F, N, 3 d) or
            (S, T, N, 3 d)); statistics come from ``points["train"]``.
        indices: (tau,) the placement's candidate indices; the mask is 1 on them.
        seed: the run's seed (`noise_rng`).
        levels: read-noise levels, key -> fraction of each sensor's std (default
            `NOISE_LEVELS`); a level 0 gives the clean error exactly.
        draws: read-noise draws averaged per level (default `NOISE_DRAWS`).

    Returns:
        key -> error (float): the ``levels``' keys, ``dropout_mean``, ``dropout_worst`` and
        ``bias_10`` (`KEYS` for the default levels).
    """
    import torch

    from ..sensing.noise import NoiseModel

    levels = NOISE_LEVELS if levels is None else levels
    idx = _index(indices)
    if len(idx) == 0:
        raise ValueError("robustness needs at least one sensor in the placement")
    channels = 2 * data.dim
    mean, std = sensor_statistics(data.points["train"], idx, channels)
    points, targets = data.points["test"], data.targets["test"]
    clean = points[..., idx, :channels].numpy()  # (..., tau, 2 d)
    mask = torch.zeros(points.shape[-2])
    mask[idx] = 1.0
    work = points.clone()  # one copy; every corruption overwrites the tau sensors' readings

    def error(readings: np.ndarray) -> float:
        work[..., idx, :channels] = torch.from_numpy(np.ascontiguousarray(readings, np.float32))
        return float(task.error(model, work, targets, mask))

    out: dict[str, float] = {}
    for key, level in levels.items():
        noise = NoiseModel(sigma=float(level))
        out[key] = float(
            np.mean([error(noise.apply(clean, std, noise_rng(seed, k))) for k in range(draws)])
        )
    dropped = []
    for j in dropout_sensors(len(idx), seed):
        dead = clean.copy()
        dead[..., j, :] = mean[j]
        dropped.append(error(dead))
    out["dropout_mean"] = float(np.mean(dropped))
    out["dropout_worst"] = float(np.max(dropped))
    out["bias_10"] = error(clean + BIAS * std)
    return out


def _index(indices) -> torch.Tensor:
    import torch

    return torch.as_tensor(np.asarray(indices, np.int64).reshape(-1))
