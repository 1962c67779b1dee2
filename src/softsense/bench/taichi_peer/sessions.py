"""Peer sessions: a peer compiled once and then run call by call, to alternate with ours.

`block_session` (the peer of ``softsense.sim``'s own equations, `mpm`) and `walker_session`
(the DiffTaichi-style walker, `difftaichi_style`) return a `PeerSession` whose ``forward`` and
``gradient`` each run one rollout and return when Taichi has finished (``ti.sync``). Taichi runs
in the calling process on the CPU with its default thread pool; `PeerSession.info` says so.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from .mpm import sim_class
from .runtime import fresh_taichi, sync
from .scene import prepare_scene
from .walker import DiffTaichi


@dataclass
class PeerSession:
    """One compiled peer: ``forward()`` runs ``steps`` steps, ``gradient()`` a taped forward of
    ``backward_steps`` steps plus its backward pass; both block until Taichi is done.

    ``particles`` P; ``info``: ``taichi`` version, ``arch``, ``threads`` (Taichi's CPU thread
    pool size), ``process`` and ``style`` (what the peer is); ``sim``: the Taichi simulator of
    the gradient (its fields hold the last results).
    """

    forward: Callable[[], None]
    gradient: Callable[[], None]
    particles: int
    steps: int
    backward_steps: int
    info: dict = field(default_factory=dict)
    sim: object = None


def taped_advance(sim) -> Callable[[int], None]:
    """``advance(s)``: step ``s -> s + 1`` of the block peer ``sim`` (an `mpm.sim_class`
    instance with one slot per step) for use inside ``ti.ad.Tape``; its gradient first
    recomputes the step's grid (shared by all steps), then runs the adjoint kernels."""
    import taichi as ti

    @ti.ad.grad_replaced
    def advance(s: int) -> None:
        sim.substep(s, s + 1, s)

    @ti.ad.grad_for(advance)
    def advance_grad(s: int) -> None:
        sim.clear_grid()
        sim.p2g(s, s + 1, s)
        sim.grid_op()
        sim.g2p.grad(s, s + 1)
        sim.grid_op.grad()
        sim.p2g.grad(s, s + 1, s)

    return advance


def _runtime_info(ti, style: str) -> dict:
    from taichi.lang import impl

    return {
        "taichi": ".".join(str(k) for k in ti.__version__),
        "arch": "cpu",
        "threads": int(impl.current_cfg().cpu_max_num_threads),
        "process": "the benchmark's own process, called in turn with ours",
        "style": style,
    }


def block_session(scene: dict, steps: int, backward_steps: int) -> PeerSession:
    """The peer of the block scene (``scene``: the dict of `run_peer`), compiled for ``steps``
    forward steps (two ping-pong slots) and ``backward_steps`` taped steps (one slot per step,
    gradient of the sum of the final positions), after a fresh Taichi start."""
    import taichi as ti

    fresh_taichi()
    cls = sim_class()
    n = int(np.asarray(scene["x"]).reshape(-1, int(scene["dim"])).shape[0])
    fwd = cls(prepare_scene(scene, steps), n_slots=2, needs_grad=False)
    bwd = cls(prepare_scene(scene, backward_steps), n_slots=backward_steps + 1, needs_grad=True)

    advance = taped_advance(bwd)

    def forward() -> None:
        fwd.load_initial()
        for s in range(steps):
            fwd.substep(s % 2, (s + 1) % 2, s)
        sync()
        fwd.check_domain()

    def gradient() -> None:
        bwd.load_initial()
        with ti.ad.Tape(loss=bwd.loss):
            for s in range(backward_steps):
                advance(s)
            bwd.compute_loss(backward_steps)
        sync()
        bwd.check_domain()

    style = "softsense's MLS-MPM equations written in Taichi (taichi_peer.mpm)"
    return PeerSession(
        forward, gradient, n, steps, backward_steps, _runtime_info(ti, style), sim=bwd
    )


def walker_session(
    x: np.ndarray,
    actuator: np.ndarray,
    steps: int,
    weights: np.ndarray,
    bias: np.ndarray,
    constants: DiffTaichi | None = None,
) -> PeerSession:
    """The DiffTaichi-style walker (`difftaichi_style`) for ``steps`` steps, after a fresh
    Taichi start: ``forward`` is DiffTaichi's forward(), ``gradient`` the same inside
    ``ti.ad.Tape(loss)``. ``x`` (P, 2), ``actuator`` (P,), ``weights`` (A, 4), ``bias`` (A,)
    as in `walker.walker_particles` / `walker.initial_weights`; ``constants`` default to
    DiffTaichi's (its ``steps`` is replaced by ``steps``)."""
    from .difftaichi_style import walker_class

    ti = fresh_taichi()
    c = replace(constants or DiffTaichi(), steps=int(steps))
    sim = walker_class()(x, actuator, steps, weights, bias, c)

    def forward() -> None:
        sim.forward()
        sync()

    def gradient() -> None:
        sim.gradient()
        sync()

    style = "DiffTaichi diffmpm.py style (a state slot per step, ti.ad.Tape; difftaichi_style)"
    return PeerSession(forward, gradient, sim.n, steps, steps, _runtime_info(ti, style), sim=sim)
