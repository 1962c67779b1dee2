"""A `Placement`: which tau candidate sensors are used, as data a person or a fabricator reads.

Saved as JSON, so a person can write one by hand (the paper's human baseline)::

    {"budget": 3, "indices": [4, 17, 250], "strategy": "manual", "robot": "arm2d"}
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class Placement:
    """``indices`` into the candidate set (sorted, unique, ``len == budget``), the candidates'
    ``rest_positions`` (tau, d) in metres when known, the ``strategy`` that chose them and its
    ``settings``, and the ``robot`` name."""

    indices: list[int]
    budget: int
    strategy: str
    robot: str = ""
    rest_positions: list[list[float]] | None = None
    settings: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.indices = sorted(int(i) for i in self.indices)
        self.validate()

    def validate(self, num_candidates: int | None = None) -> None:
        """Raise ``ValueError`` naming the problem (duplicates, out of range, wrong count)."""
        if len(set(self.indices)) != len(self.indices):
            raise ValueError(f"placement indices must be unique, got {self.indices}")
        if len(self.indices) != self.budget:
            raise ValueError(
                f"placement has {len(self.indices)} sensors for a budget of {self.budget}"
            )
        if self.indices and self.indices[0] < 0:
            raise ValueError(f"placement indices must be >= 0, got {self.indices[0]}")
        if num_candidates is not None and self.indices and self.indices[-1] >= num_candidates:
            raise ValueError(
                f"placement index {self.indices[-1]} is out of range for "
                f"{num_candidates} candidates"
            )

    def mask(self, num_candidates: int) -> np.ndarray:
        """(N,) float32 0/1 mask of the selected candidates."""
        self.validate(num_candidates)
        m = np.zeros(num_candidates, np.float32)
        m[self.indices] = 1.0
        return m

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(asdict(self), indent=2))
        return path

    @classmethod
    def load(cls, path: str | Path) -> Placement:
        """Read a placement JSON (e.g. written by hand: budget, indices, strategy required)."""
        try:
            data = json.loads(Path(path).read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None
        missing = [k for k in ("indices", "budget", "strategy") if k not in data]
        if missing:
            raise ValueError(f"{path}: placement JSON lacks {', '.join(missing)}")
        unknown = set(data) - {
            "indices",
            "budget",
            "strategy",
            "robot",
            "rest_positions",
            "settings",
        }
        if unknown:
            raise ValueError(f"{path}: unknown placement fields {sorted(unknown)}")
        return cls(**data)
