"""Quiet Warp by default: no banner, no per-module load lines, no missing-CUDA-driver warning.

Warp prints a banner when it initialises, one line per kernel module it loads, and, on a machine
without an NVIDIA driver, ``Warp CUDA warning: Could not find or load the NVIDIA CUDA driver``
from its native library (a C ``fprintf`` to file descriptor 2 during ``wp.init()``; no Warp
setting silences it). softsense keeps all three out of a user's terminal unless asked:

- ``SOFTSENSE_VERBOSE=1`` in the environment (or ``softsense --verbose ...``) leaves Warp as it
  is by default: banner, load lines and the warning are printed.
- Otherwise `configure` sets ``wp.config.quiet`` and ``wp.config.log_level = wp.LOG_WARNING``
  and initialises Warp at once, with file descriptor 2 captured for the duration of that call
  only; everything Warp writes there is passed on to ``sys.stderr`` except the known
  missing-driver warning. Any other warning or error of Warp's still shows.

`softsense.sim` calls `configure` when it is imported, so library use and every CLI command
(and worker processes, which import the simulator) are quiet the same way. The environment
variable is inherited by worker processes.
"""

from __future__ import annotations

import os
import sys
import tempfile

VERBOSE_ENV = "SOFTSENSE_VERBOSE"
"""Environment variable: ``1`` (or ``true``, ``yes``, ``on``) shows Warp's own output."""

_DRIVER_WARNING = "Could not find or load the NVIDIA CUDA driver"


def verbose_requested() -> bool:
    """True if ``SOFTSENSE_VERBOSE`` asks for Warp's own output."""
    return os.environ.get(VERBOSE_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def configure(verbose: bool | None = None) -> None:
    """Set Warp's verbosity (see the module docstring); initialises Warp when quiet.

    Args:
        verbose: True shows Warp's banner, module-load lines and warnings (Warp's defaults);
            False silences them; None (default) reads ``SOFTSENSE_VERBOSE``.
    """
    import warp as wp

    if verbose is None:
        verbose = verbose_requested()
    if verbose:
        wp.config.quiet = False
        wp.config.log_level = wp.LOG_INFO
        return
    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING  # no per-module load messages
    _init_without_driver_warning(wp)


def _init_without_driver_warning(wp) -> None:
    """``wp.init()`` with fd 2 captured; re-emit what it wrote, less the missing-driver line."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):  # no usable fd 2: nothing to filter
        wp.init()
        return
    with tempfile.TemporaryFile(mode="w+b") as capture:
        try:
            os.dup2(capture.fileno(), 2)
            try:
                wp.init()
            finally:
                os.dup2(saved, 2)
        finally:
            os.close(saved)
        capture.seek(0)
        text = capture.read().decode("utf-8", "replace")
    kept = [line for line in text.splitlines(keepends=True) if _DRIVER_WARNING not in line]
    if kept:
        sys.stderr.write("".join(kept))
        sys.stderr.flush()
