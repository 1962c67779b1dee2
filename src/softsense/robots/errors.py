"""The errors and warnings of robot specs and mesh files (no dependencies, so that every
module of `softsense.robots` and the CLI can name them without importing a parser)."""

from __future__ import annotations

__all__ = ["RobotSpecError", "RobotSpecWarning"]


class RobotSpecError(ValueError):
    """An invalid robot spec. ``path`` names the field (e.g. ``regions[2].shape.radius``),
    ``problem`` says what is wrong with it; ``str(err)`` is ``"path: problem"``."""

    def __init__(self, path: str, problem: str) -> None:
        self.path, self.problem = path, problem
        super().__init__(f"{path}: {problem}" if path else problem)


class RobotSpecWarning(UserWarning):
    """A suspicious but usable spec (e.g. a mesh that is not watertight)."""
