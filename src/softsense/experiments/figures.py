"""What the report's sections share to draw figures: `Figures` (a failure becomes a note),
`pick_run` (the run a figure shows) and `safe_name` (file names from run names).

The report (`report`) and the tasks' report sections (`tasks`) draw through these; this
module imports no plotting library (the sections import `softsense.viz.plots` lazily).
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path

from .stats import RunRecord

__all__ = ["MISSING", "Figures", "pick_run", "safe_name"]

#: What a report cell or note shows for a missing value.
MISSING = "–"


def safe_name(name: object) -> str:
    """``name`` with every run of characters other than letters, digits, ``.`` and ``-``
    replaced by ``_`` (a file name)."""
    return re.sub(r"[^\w.-]+", "_", str(name))


def pick_run(records: Iterable[RunRecord], want: Callable[[RunRecord], bool]) -> RunRecord | None:
    """The run with the lowest (seed, tau) that satisfies ``want`` -- seed 0 when there is one."""
    got = [r for r in records if want(r)]
    return min(got, key=lambda r: (r.seed, r.tau)) if got else None


class Figures:
    """Draws figures into the report folder; a failure becomes a note instead of an error."""

    def __init__(self, folder: Path, link_base: str) -> None:
        self.folder = folder
        self.link_base = link_base

    def draw(self, name: str, fn: Callable[[Path], Path], alt: str) -> str:
        """Markdown image of ``fn(folder / name)``, or a one-line note when drawing fails."""
        try:
            fn(self.folder / name)
        except Exception as e:  # a bad run must not take the report down
            warnings.warn(f"report figure {name} failed: {e}", RuntimeWarning, stacklevel=2)
            return f"_Could not draw {alt}: {type(e).__name__}: {e}_"
        return f"![{alt}]({self.link_base}/{name})"
