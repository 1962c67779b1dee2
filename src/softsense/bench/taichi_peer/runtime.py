"""The Taichi runtime of the peer: imported lazily, initialised fresh per run, banner off stdout.

Taichi prints a banner on stdout when it is imported and initialised, which would corrupt
``softsense bench sim --json``; every import and init here goes through `stdout_to_stderr`.
Taichi is imported with ``TI_ENABLE_PYBUF=0`` (unless set otherwise): where ``sys.stdout`` is
not the process's own (pytest's capture, Jupyter, or the redirect here) Taichi would otherwise
route its native output through Python and add that work to every kernel call of the peer.
"""

import contextlib
import os
import sys
from collections.abc import Iterator
from typing import Any


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Send file descriptor 1 to stderr: Taichi prints its banner on stdout at import and
    init, which would corrupt ``softsense bench sim --json``."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        # Python-level prints too, where sys.stdout is not file descriptor 1 (e.g. captured).
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def available() -> bool:
    """Return True if ``import taichi`` works in this environment."""
    os.environ.setdefault("TI_ENABLE_PYBUF", "0")
    try:
        with stdout_to_stderr():
            import taichi  # noqa: F401
    except (ImportError, OSError):  # pragma: no cover - depends on the environment
        return False
    return True


def fresh_taichi() -> Any:
    """(Re-)initialise Taichi on the CPU with float32 defaults and return the module.

    Every `run_peer` call starts from a reset runtime, so scenes of different dimension or
    size can be run one after the other in the same process without stale fields or kernels.
    """
    os.environ.setdefault("TI_ENABLE_PYBUF", "0")
    with stdout_to_stderr():
        import taichi as ti

        ti.reset()  # no-op before the first ti.init; drops fields/kernels of a previous call
        ti.init(arch=ti.cpu, default_fp=ti.f32, default_ip=ti.i32, log_level=ti.WARN)
    return ti


def sync() -> None:
    """Wait for the Taichi kernels launched so far (the end of a timed region)."""
    import taichi as ti

    ti.sync()
