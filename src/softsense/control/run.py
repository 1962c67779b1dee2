"""Moved: ``softsense control``'s experiment is `softsense.experiments.control_run`.

A temporary alias, the one import from `softsense.control` up into `softsense.experiments`
(listed in ``tests/test_architecture.py``): ``tests/test_user_mistakes.py`` still patches
``softsense.control.run.run_control``. Delete this file when it patches
``softsense.experiments.control_run.run_control`` instead.
"""

from ..experiments.control_run import run_control

__all__ = ["run_control"]
