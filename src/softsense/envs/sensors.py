"""Which particles carry the environment's tau sensors: given, from a placement file, or the
documented default.

The default is the ``farthest_point`` placement baseline (`softsense.placement`'s
`FarthestPointPlacement`: start at the candidate closest to the centroid, then add the one
farthest from those chosen) at tau = `DEFAULT_BUDGET` over the robot's motion-dataset
candidates (400 particles, `choose_candidates` with seed 0, clamped ones excluded: the sites
a proprioception observer is trained on). It reads no data, so it is deterministic and spreads
the sensors over the body.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..placement.baselines import FarthestPointPlacement, PlacementData
from ..sensing import DEFAULT_NUM_CANDIDATES, choose_candidates


def default_sensors(rest: np.ndarray, clamped: np.ndarray, budget: int) -> np.ndarray:
    """(budget,) particle indices of the default choice (see the module docstring), in the
    placement's order (ascending candidate index).

    Args:
        rest: (P, d) rest positions of one robot's particles (m).
        clamped: (P,) bool, particles that may not carry a sensor.
        budget: tau.
    """
    p = len(rest)
    n = min(DEFAULT_NUM_CANDIDATES, p - int(np.sum(clamped)))
    if not 1 <= budget <= n:
        raise ValueError(
            f"budget (tau) must lie in [1, {n}] (the robot's candidates), got {budget}"
        )
    candidates = choose_candidates(p, n, seed=0, exclude=np.asarray(clamped, bool))
    d = rest.shape[1]
    data = PlacementData(np.zeros((1, n, 2 * d), np.float32), rest[candidates])
    placement = FarthestPointPlacement().fit(data, budget)
    return candidates[placement.indices]


def placement_sensors(path: str | Path, robot: str) -> np.ndarray:
    """The ``particle_indices`` of a ``placement.json`` written by ``softsense place``.

    A run's own ``placement.json`` (what ``softsense export`` copies) lists candidate
    indices only, which name particles only together with the run's dataset; it is refused
    with a message saying what to pass instead. Raises ``ValueError`` (one line) for an
    unreadable file, a file for another robot, or indices that are not integers."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ValueError(f"placement {path}: cannot be read ({e.strerror or e})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"placement {path}: not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"placement {path}: expected a JSON object")
    if "particle_indices" not in data:
        raise ValueError(
            f"placement {path} lists no particle_indices (a run's placement.json holds candidate "
            "indices only): use the placement.json of softsense place, or pass sensors="
        )
    if data.get("robot", robot) != robot:
        raise ValueError(f"placement {path} is for robot {data['robot']!r}, not {robot!r}")
    return np.asarray(_integers(data["particle_indices"], f"placement {path}: particle_indices"))


def check_sensors(sensors, num_particles: int, clamped: np.ndarray) -> np.ndarray:
    """``sensors`` as an (tau,) int64 array, in the order given; a one-line ``ValueError``
    for an empty or non-integer list, a repeated index, one outside [0, P) or a clamped
    particle."""
    idx = np.asarray(_integers(sensors, "sensors"), np.int64)
    if idx.size == 0:
        raise ValueError("sensors must name at least one particle")
    bad = idx[(idx < 0) | (idx >= num_particles)]
    if bad.size:
        raise ValueError(
            f"sensor index {int(bad[0])} is outside [0, {num_particles}) (the particles)"
        )
    if len(np.unique(idx)) != len(idx):
        raise ValueError(f"sensor indices must be unique, got {idx.tolist()}")
    if np.any(np.asarray(clamped, bool)[idx]):
        raise ValueError("a sensor sits on a clamped particle, which does not deform")
    return idx


def _integers(values, what: str) -> list[int]:
    """``values`` as a list of Python ints; a ``ValueError`` naming ``what`` otherwise."""
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise ValueError(f"{what} must be a list of particle indices, got {values!r}")
    out = []
    for v in values:
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"{what} must be integers, got {v!r}")
        out.append(int(v))
    return out
