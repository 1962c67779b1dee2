"""Candidate sensor sites: a seeded random subset of the robot's particles.

The paper (Spielberg et al., Sec. V-B) does not offer every particle to the sparsifying input
layer: "400 randomly downsampled particles were simultaneously used as reconstruction targets
and candidate sensor locations". The network then learns which tau of these candidates carry
sensors, and in proprioception the same candidate set is the set of particles whose positions
and velocities the decoder reconstructs, so one seeded choice defines both.
"""

from __future__ import annotations

import numpy as np

#: Number of candidate sensors the paper samples per robot.
DEFAULT_NUM_CANDIDATES = 400


def _excluded_mask(num_particles: int, exclude: np.ndarray | None) -> np.ndarray:
    """Boolean (P,) mask of the excluded particles from a mask or an index list."""
    mask = np.zeros(num_particles, dtype=bool)
    if exclude is None:
        return mask
    ex = np.asarray(exclude)
    if ex.dtype == bool:
        if ex.shape != (num_particles,):
            raise ValueError(
                f"exclude as a boolean mask must have shape ({num_particles},), got {ex.shape}"
            )
        return ex.copy()
    if ex.size == 0:
        return mask
    if ex.ndim != 1 or not np.issubdtype(ex.dtype, np.integer):
        raise ValueError(
            "exclude must be a boolean mask of shape (num_particles,) or a 1-D array of "
            f"integer particle indices, got shape {ex.shape}, dtype {ex.dtype}"
        )
    if ex.min() < 0 or ex.max() >= num_particles:
        bad = int(ex[(ex < 0) | (ex >= num_particles)][0])
        raise ValueError(f"exclude index {bad} is outside [0, {num_particles})")
    mask[ex] = True
    return mask


def choose_candidates(
    num_particles: int,
    n: int = DEFAULT_NUM_CANDIDATES,
    seed: int = 0,
    exclude: np.ndarray | None = None,
) -> np.ndarray:
    """Choose ``n`` candidate sensor particles uniformly at random, without replacement.

    The draw is ``np.random.default_rng(seed).choice(available, n, replace=False)`` over the
    particles that are not excluded (in ascending index order), then sorted, so the same
    ``(num_particles, n, seed, exclude)`` always gives the same set. The paper samples 400
    candidates at random; the same set is the reconstruction target set in proprioception.

    Args:
        num_particles: particles of the robot, P (one scene; with batched scenes use the
            per-scene count and offset by ``s * P``).
        n: number of candidates (default 400, the paper's choice).
        seed: seed of the NumPy generator.
        exclude: particles that may not carry a sensor, e.g. clamped ones: either a boolean
            mask of shape (P,) or a 1-D array of integer indices. Note that an int 0/1 flag
            array such as ``model.fixed.numpy()`` is read as *indices*; pass
            ``model.fixed.numpy() != 0`` for the mask.

    Returns:
        Sorted (ascending) int64 array of shape (n,) of distinct particle indices.

    Raises:
        ValueError: ``n`` negative or larger than the number of available particles (the
            message says how many are available), or a malformed ``exclude``.
    """
    num_particles = int(num_particles)
    if num_particles < 0:
        raise ValueError(f"num_particles must be >= 0, got {num_particles}")
    n = int(n)
    if n < 0:
        raise ValueError(f"n (number of candidates) must be >= 0, got {n}")
    available = np.flatnonzero(~_excluded_mask(num_particles, exclude))
    if n > available.size:
        raise ValueError(
            f"cannot choose {n} candidate sensors: only {available.size} of {num_particles} "
            f"particles are available ({num_particles - available.size} excluded)"
        )
    rng = np.random.default_rng(seed)
    chosen = rng.choice(available, size=n, replace=False)
    return np.sort(chosen).astype(np.int64)


def candidate_rest_positions(x_rest: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Rest (material-space) positions of the candidates, e.g. for plotting a placement.

    Args:
        x_rest: rest positions of all particles, shape (P, d), metres (e.g.
            ``state0.x.numpy()`` of the initial state).
        indices: candidate particle indices, shape (N,).

    Returns:
        Array of shape (N, d), metres.
    """
    x = np.asarray(x_rest)
    if x.ndim != 2:
        raise ValueError(f"x_rest must have shape (P, d), got {x.shape}")
    idx = np.asarray(indices)
    if idx.ndim != 1 or (idx.size and not np.issubdtype(idx.dtype, np.integer)):
        raise ValueError(f"indices must be a 1-D integer array, got shape {idx.shape}")
    if idx.size and (idx.min() < 0 or idx.max() >= x.shape[0]):
        raise ValueError(f"indices must lie in [0, {x.shape[0]})")
    return x[idx].copy()
