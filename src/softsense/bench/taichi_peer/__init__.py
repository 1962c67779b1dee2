"""Independent Taichi implementation of the softsense MLS-MPM step, used as a speed peer.

The benchmark runs the same scene through ``softsense.sim`` (Warp) and through this package and
compares particle-steps per second. The equations are the ones specified in ``docs/physics.md``
(MLS-MPM, Hu et al. 2018, with the fixed-corotated material and the ChainQueen / DiffTaichi
active fiber stress); this package is written from that specification and shares no code with
the Warp simulator. Everything is float32 so that final positions agree with ``softsense.sim``
to float32 round-off over a few steps. A second peer, `difftaichi_style`, is DiffTaichi's walker
written the way DiffTaichi's ``diffmpm.py`` is and run at DiffTaichi's own constants (the
``walker`` scene of ``softsense bench sim``).

Only material 0 (fixed-corotated) is implemented, with per-particle Young's modulus and Poisson
ratio. A single scene is simulated per call (actuation has shape ``(steps, G)``).

Two layouts of the particle state are used:

* forward timing: two state slots ``(2, P)`` used as a ping-pong buffer;
* backward timing: one slot per step ``(steps + 1, P)`` (DiffTaichi ``diffmpm`` style), recorded
  with ``ti.ad.Tape``. The grid is shared by all steps, so the gradient of a step first recomputes
  that step's grid (checkpointing through ``ti.ad.grad_replaced``) and then runs the adjoint
  kernels in reverse order.

Modules, one job each: `runtime` (lazy import, fresh init, banner kept off stdout), `scene` (the
scene dict checked and converted, NumPy only), `mpm` (Taichi fields and kernels), `timing`
(best-of-N runs and `run_peer`), `smoke` (``python -m softsense.bench.taichi_peer``),
`walker` (DiffTaichi's walker scene, constants and controller, NumPy only),
`difftaichi_style` (the walker peer written the way DiffTaichi's ``diffmpm.py`` is),
`sessions` (a peer compiled once and run call by call: `block_session`, `walker_session`) and
`pairs` (ours and the peer timed alternately: `interleave`; no Taichi).

Taichi is imported lazily: importing this package never prints the Taichi banner or fails when
Taichi is missing; `available` reports whether it can be used.
"""

from .runtime import available
from .runtime import fresh_taichi as _fresh_taichi  # noqa: F401 (the banner test calls it)
from .sessions import PeerSession, block_session, walker_session
from .timing import run_peer

__all__ = ["PeerSession", "available", "block_session", "run_peer", "walker_session"]
