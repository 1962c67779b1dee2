"""``softsense bench sim``: simulator throughput in particle-steps per second, and its ratio to
a Taichi peer measured so that it can be trusted.

Two scenes (``scene``):

* ``block`` (default): 2D: 128^2 grid, 6,400 particles (an 80 x 80 block, 2 particles per cell
  per axis); 3D: 64^3 grid, 29,791 particles (a 31^3 block). Four actuator groups (quadrants)
  driven by sine waves, fixed-corotated material, gravity and a frictional ground. Its peer is
  ``taichi_peer.mpm``, softsense's own equations written in Taichi.
* ``walker``: DiffTaichi's walker (``taichi_peer.walker``: 2,976 particles, 128^2 grid, 1,023
  steps), 2D only, in softsense units (`walker_scene`). Its peer is
  ``taichi_peer.difftaichi_style``, written the way DiffTaichi's ``diffmpm.py`` is (a state slot
  per step, ``ti.ad.Tape``) and run at DiffTaichi's own constants: what a DiffTaichi user runs.

Ours alone: the best of ``repeats`` forward runs and of forward+backward runs (default
checkpointing, and ten checkpointed segments). Ratio to the peer (`interleave`): after both
are compiled and warmed up, ours and the peer are timed alternately, ours then the peer, for
``pairs`` pairs of forward rollouts and then ``pairs`` pairs of forward+backward; each pair
gives the ratio ours / peer of particle-steps per second, and the JSON reports every pair, the
median and the range. Both run in this process (Taichi on the CPU with its own thread pool,
Warp's CPU kernels on the calling thread); the JSON records the threads of each side and the
process CPU time per wall second of each timed call.

A run takes a minute or more, so each phase and each pair is announced on stderr as it starts
(see `run_sim_benchmark`'s ``progress``); nothing is printed inside a timed region.
"""

from __future__ import annotations

import importlib.util
import math
import os
import platform
import resource
import sys
import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from .. import __version__
from ..sim import ModelBuilder, as_actuation, rollout
from ..sim.adjoint import CheckpointedRollout
from ..sim.model import Model
from ..sim.state import State
from .taichi_peer.pairs import Contender, interleave
from .taichi_peer.walker import (
    DiffTaichi,
    controller,
    controller_gradient,
    initial_weights,
    sine_basis,
    walker_particles,
)

SCENE_NAMES = ("block", "walker")
SCENES = {
    2: {"res": 128, "block": 80, "dt": 1e-4},
    3: {"res": 64, "block": 31, "dt": 2e-4},
}
#: Default forward / forward+backward steps of each scene (the walker differentiates its
#: whole rollout, as DiffTaichi does).
DEFAULT_STEPS = {"block": (200, 100), "walker": (DiffTaichi().steps, DiffTaichi().steps)}


def bench_scene(dim: int, steps: int, precision: str = "float32", device: str | None = None):
    """Build the benchmark scene: returns ``(model, state, actuation (T, 1, 4), peer_dict)``."""
    cfg = SCENES[dim]
    b = ModelBuilder(dim=dim, res=cfg["res"], dt=cfg["dt"], friction=0.5, actuation_strength=2e4)
    h = b.dx / 2
    lo = np.array([0.34, 0.05] + [0.34] * (dim - 2))
    n = cfg["block"]
    axes = [lo[a] + h * (np.arange(n) + 0.5) for a in range(dim)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)
    centre = lo + n * h / 2
    quadrant = (pts[:, 0] > centre[0]).astype(np.int32) + 2 * (pts[:, 1] > centre[1])
    b.add_particles(
        pts, vol=h**dim, density=1000.0, E=5e4, nu=0.3, group=quadrant, fiber=np.eye(dim)[1]
    )
    model, state = b.finalize(precision=precision, device=device)
    t = np.arange(steps)[:, None] * model.dt
    act_np = 0.5 * np.sin(2 * np.pi * 5.0 * t + np.arange(4)[None, :] * np.pi / 2)
    actuation = as_actuation(model, act_np)
    m = model
    peer = {
        "dim": dim,
        "res": m.res,
        "dx": m.dx,
        "dt": m.dt,
        "gravity": np.array(m.gravity, np.float32),
        "bound": m.bound,
        "ground_height": m.ground_height,
        "friction": m.friction,
        "x": pts.astype(np.float32),
        "v": np.zeros_like(pts, np.float32),
        "mass": m.mass.numpy().copy(),
        "vol": m.vol.numpy().copy(),
        "E": m.E.numpy().copy(),
        "nu": m.nu.numpy().copy(),
        "group": quadrant.astype(np.int32),
        "fiber": m.fiber.numpy().copy(),
        "fixed": np.zeros(len(pts), np.int32),
        "actuation": act_np.astype(np.float32),
        "actuation_strength": m.actuation_strength,
        "min_node_mass": m.min_node_mass,
    }
    return model, state, actuation, peer


#: The walker in softsense units: density (kg/m^3); Poisson ratio 0.25 makes lambda = mu, as
#: DiffTaichi's mu = lambda = E; time step (s): DiffTaichi's 1e-3 is above softsense's stability
#: bound for this material (CFL 0.4: 5.7e-4 s), so ours takes the nearest round step below it.
WALKER_DENSITY = 1000.0
WALKER_NU = 0.25
WALKER_DT = 5e-4


@dataclass
class WalkerScene:
    """DiffTaichi's walker in softsense: ``model`` and ``state`` (P = 2,976 particles), the
    DiffTaichi positions ``x`` (P, 2) m and ``actuator`` (P,) (-1 body, 0..3 legs), the
    controller's ``weights`` (4, 4) and ``bias`` (4,), and its sine ``basis`` (T, 4) at ours'
    ``model.dt`` (see `walker.controller`)."""

    model: Model
    state: State
    x: np.ndarray
    actuator: np.ndarray
    weights: np.ndarray
    bias: np.ndarray
    basis: np.ndarray

    def actuation(self) -> np.ndarray:
        """The controller's actuation, (T, 4) dimensionless."""
        return controller(self.weights, self.bias, self.basis)


def walker_scene(
    steps: int,
    device: str | None = None,
    dt: float = WALKER_DT,
    seed: int = 0,
    weight_scale: float | None = None,
) -> WalkerScene:
    """DiffTaichi's walker (`taichi_peer.walker`) as a softsense scene for ``steps`` steps.

    What matches DiffTaichi: the 2,976 particle positions (DiffTaichi's unit square read as
    metres), the 128^2 grid (dx = 1/128 m), the step count, gravity 3.8 m/s^2, the wall and
    ground thickness (3 cells), a sticky ground, the fixed-corotated material with
    mu = lambda, the active stress along each leg's vertical material axis, the controller and
    equal mass and volume for every particle (DiffTaichi's boxes differ slightly in spacing,
    its particles do not). DiffTaichi's unit system has unit particle mass and volume
    (density 1), outside softsense's density range; since only stress / density enters the
    motion, every stress is scaled by `WALKER_DENSITY`: mu = lambda = 10 * 1000 Pa
    (E = 2.5e4 Pa, nu = 0.25), an active stress of 4 * 1000 Pa, particle volume (dx/2)^2.
    What cannot match: dt (`WALKER_DT`, half of DiffTaichi's 1e-3 s, which is above
    softsense's stability bound for this material; the work of a step does not depend on dt),
    and the side walls, where DiffTaichi stops both velocity components and softsense only
    the one into the wall (the walker stays far from them). Run at this dt, the
    DiffTaichi-style peer follows this scene to float32 round-off (tests/test_taichi_peer.py).

    ``seed`` and ``weight_scale`` (default DiffTaichi's 0.01) draw the controller's initial
    weights as DiffTaichi does (`walker.initial_weights`).
    """
    c = DiffTaichi()
    x, actuator = walker_particles(c.n_grid)
    mu = c.E * WALKER_DENSITY  # Pa; DiffTaichi's mu = lambda = E at density 1
    b = ModelBuilder(
        dim=2,
        res=c.n_grid,
        dt=dt,
        gravity=(0.0, -c.gravity),
        bound=c.bound,
        friction=math.inf,
        actuation_strength=c.act_strength * WALKER_DENSITY,
    )
    b.add_particles(
        x,
        vol=(c.dx / 2) ** 2,  # the same for every particle, as DiffTaichi's p_vol
        density=WALKER_DENSITY,
        E=2.0 * (1.0 + WALKER_NU) * mu,
        nu=WALKER_NU,
        group=actuator,
        fiber=(0.0, 1.0),
    )
    model, state = b.finalize(device=device)
    scale = c.weight_scale if weight_scale is None else weight_scale
    weights, bias = initial_weights(seed, scale)
    basis = sine_basis(steps, model.dt, c.omega, c.n_sin_waves)
    return WalkerScene(model, state, x, actuator, weights, bias, basis)


def block_contender(
    model: Model,
    state: State,
    actuation: wp.array,
    steps: int,
    backward_steps: int,
    checkpoint_every: int | None = None,
) -> Contender:
    """Ours on the block: ``steps`` forward steps of ``actuation`` (T, 1, G); forward+backward
    of the first ``backward_steps`` steps with one reused engine (as an optimisation loop
    would), seeded with d(sum of final positions)/dx = 1, gradients w.r.t. the initial state and
    every actuation value."""
    P, dim = model.num_particles, model.dim
    act_b = as_actuation(model, actuation.numpy()[:backward_steps], requires_grad=True)
    seed = {backward_steps: {"x": np.ones((P, dim), model.numpy_scalar())}}
    roll = CheckpointedRollout(model, checkpoint_every=checkpoint_every)

    def forward() -> None:
        rollout(model, state, actuation, steps=steps)
        wp.synchronize()

    def gradient() -> None:
        roll.forward(state, act_b, observe=[backward_steps])
        roll.backward(seed)
        wp.synchronize()

    return Contender(forward, gradient, P * steps, P * backward_steps, engine=roll)


def walker_contender(ws: WalkerScene, steps: int, checkpoint_every: int | None = None) -> Contender:
    """Ours on the walker, as a softsense user would write DiffTaichi's loop: the controller's
    actuation (NumPy), a rollout of ``steps`` steps and the loss -mean(x) at the end; the
    gradient of that loss through one reused engine, chained to the controller's weights."""
    model, state = ws.model, ws.state
    P = model.num_particles
    act_f = as_actuation(model, ws.actuation())
    act_b = as_actuation(model, ws.actuation(), requires_grad=True)
    seed_x = np.zeros((P, 2), model.numpy_scalar())
    seed_x[:, 0] = -1.0 / P
    roll = CheckpointedRollout(model, checkpoint_every=checkpoint_every)

    def forward() -> float:
        act_f.assign(ws.actuation()[:, None, :].astype(model.numpy_scalar()))
        final = rollout(model, state, act_f, steps=steps)
        return -float(final.x.numpy()[:, 0].mean())

    def gradient() -> tuple[np.ndarray, np.ndarray]:
        a = ws.actuation()
        act_b.assign(a[:, None, :].astype(model.numpy_scalar()))
        roll.forward(state, act_b, observe=[steps])
        g = roll.backward({steps: {"x": seed_x}})
        return controller_gradient(a, g.actuation[:, 0, :], ws.basis)

    return Contender(forward, gradient, P * steps, P * steps, engine=roll)


class _Phases:
    """One line on stderr as each phase of the benchmark starts, and one at the end.

    Called only between timed regions, so the printing is never part of a measurement.
    """

    def __init__(self, label: str, total: int, enabled: bool) -> None:
        self.label, self.total, self.enabled = label, total, enabled
        self.done = 0
        self.t0 = time.perf_counter()

    def start(self, what: str) -> None:
        self.done += 1
        self._print(f"[{self.done}/{self.total}] {what}")

    def finish(self) -> None:
        self._print("done")

    def _print(self, text: str) -> None:
        if self.enabled:
            elapsed = time.perf_counter() - self.t0
            print(f"{self.label}: {text} ({elapsed:.0f} s so far)", file=sys.stderr, flush=True)


def _best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        wp.synchronize()
        times.append(time.perf_counter() - t0)
    return min(times)


def machine_info() -> dict:
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform()}


def versions() -> dict:
    import torch

    return {
        "softsense": __version__,
        "warp": wp.config.version,
        "numpy": np.__version__,
        "torch": torch.__version__,
        "python": sys.version.split()[0],
    }


def _peer_contender(scene: str, steps: int, backward_steps: int, peer_scene, ws):
    """Start the peer session of ``scene``; returns ``(Contender, info dict)``."""
    from . import taichi_peer

    if scene == "block":
        s = taichi_peer.block_session(peer_scene, steps, backward_steps)
    else:
        s = taichi_peer.walker_session(ws.x, ws.actuator, steps, ws.weights, ws.bias)
    info = dict(s.info)
    if scene == "walker":
        info["dt"] = DiffTaichi().dt
        info["constants"] = "DiffTaichi's own (taichi_peer.walker.DiffTaichi)"
    return Contender(
        s.forward, s.gradient, s.particles * s.steps, s.particles * s.backward_steps
    ), info


def _check_arguments(scene: str, dim: int, steps: int, backward_steps: int, pairs: int) -> None:
    if scene not in SCENE_NAMES:
        raise ValueError(f"scene must be one of {', '.join(SCENE_NAMES)}, got {scene!r}")
    if dim not in SCENES:
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    if scene == "walker" and dim != 2:
        raise ValueError("the walker scene is 2D: --dim 3 applies to the block scene only")
    if scene == "walker" and backward_steps != steps:
        raise ValueError(
            "the walker differentiates its whole rollout, as DiffTaichi's Tape does: "
            f"--backward-steps must equal --steps ({steps}) or be left out"
        )
    if steps < 1 or backward_steps < 1:
        raise ValueError("steps and backward_steps must be >= 1")
    if pairs < 1:
        raise ValueError(f"pairs must be >= 1, got {pairs}")


def run_sim_benchmark(
    dim: int = 2,
    steps: int | None = None,
    backward_steps: int | None = None,
    repeats: int = 3,
    peer: bool = True,
    device: str | None = None,
    progress: bool | None = None,
    scene: str = "block",
    pairs: int = 5,
) -> dict:
    """Measure forward and forward+backward throughput; returns the JSON-ready dict.

    ``scene``: ``"block"`` or ``"walker"`` (see the module). ``steps`` / ``backward_steps``
    default to `DEFAULT_STEPS` (block 200 / 100, walker 1,023 / 1,023; the walker's must be
    equal). ``backward_pps`` uses the default checkpointing policy (for short rollouts the whole
    rollout is one taped segment, so nothing is recomputed); ``backward_checkpointed_pps``
    forces ten segments, each recomputed once in the backward pass. With the peer (Taichi
    installed and ``peer``), `interleave` runs ``pairs`` alternating pairs after a warm-up and
    adds its fields and the peer's description (``peer_run``, ``threads``).

    ``progress``: print one line per phase and pair on stderr as it starts; ``None`` (default)
    does so only when stderr is a terminal, so logs and pipes stay clean.

    Raises:
        ValueError: an unknown scene, the walker with ``dim`` 3 or unequal step counts, a count
            below 1.
    """
    d_steps, d_back = DEFAULT_STEPS.get(scene, (1, 1))
    steps = d_steps if steps is None else int(steps)
    backward_steps = (
        (steps if scene == "walker" else d_back) if backward_steps is None else int(backward_steps)
    )
    _check_arguments(scene, dim, steps, backward_steps, pairs)
    if progress is None:
        progress = sys.stderr.isatty()
    # Counted without importing Taichi, so nothing of it is loaded while ours is measured.
    peer_installed = peer and importlib.util.find_spec("taichi") is not None
    label = f"bench sim {dim}D" if scene == "block" else "bench sim walker"
    # Ours: 4 phases; the peer: its compilation, the warm-up of both and one line per pair.
    phases = _Phases(label, 4 + (2 + 2 * pairs if peer_installed else 0), progress)
    phases.start("building the scene, compiling and warming up the forward kernels")
    ws = peer_scene = None
    if scene == "block":
        model, state, actuation, peer_scene = bench_scene(
            dim, max(steps, backward_steps), device=device
        )

        def contender(k: int | None) -> Contender:
            return block_contender(model, state, actuation, steps, backward_steps, k)
    else:
        ws = walker_scene(steps, device=device)
        model = ws.model

        def contender(k: int | None) -> Contender:
            return walker_contender(ws, steps, k)

    P = model.num_particles
    ours = contender(None)
    ours.forward()  # compile + warm up
    phases.start(f"forward: best of {repeats} runs of {steps} steps")
    fwd = _best(ours.forward, repeats)
    timed = max(1, repeats - 1)

    def timed_gradient(c: Contender) -> float:
        # The first call builds the engine's buffers and recorded launches (and compiles the
        # adjoints); the rest are timed.
        c.gradient()
        return _best(c.gradient, timed)

    phases.start(
        f"forward+backward, default checkpointing: compile, then best of {timed} runs of "
        f"{backward_steps} steps"
    )
    bwd = timed_gradient(ours)
    k_small = max(1, backward_steps // 10)
    phases.start(f"forward+backward, a checkpoint every {k_small} steps: best of {timed} runs")
    bwd_ckpt = timed_gradient(contender(k_small))
    result = {
        "benchmark": "sim",
        "scene": scene,
        "dim": dim,
        "particles": P,
        "grid": [model.res] * dim,
        "dt": model.dt,
        "steps": steps,
        "backward_steps": backward_steps,
        "checkpoint_every": ours.engine.segment_length,
        "forward_pps": P * steps / fwd,
        "backward_pps": P * backward_steps / bwd,
        "backward_checkpointed_pps": P * backward_steps / bwd_ckpt,
        "backward_checkpointed_every": k_small,
        "device": str(model.device),
        "machine": machine_info(),
        "versions": versions(),
    }
    if scene == "walker":
        result["scene_note"] = (
            "DiffTaichi's walker: its 2,976 particles, 128^2 grid and step count; ours in SI "
            f"units at dt {model.dt:g} s (softsense's stability bound for DiffTaichi's material "
            f"is below DiffTaichi's {DiffTaichi().dt:g} s, at which the peer runs); the work of "
            "a step does not depend on dt (softsense.bench.sim_bench.walker_scene)"
        )
    if peer:
        from . import taichi_peer

        if taichi_peer.available():
            phases.start("Taichi peer: building and compiling its kernels")
            peer_c, info = _peer_contender(scene, steps, backward_steps, peer_scene, ws)
            result["peer"] = f"taichi {info['taichi']} ({info['arch']}, {info['threads']} threads)"
            result["peer_run"] = info
            result["threads"] = {"ours": _ours_threads(model), "peer": info["threads"]}
            result["pairs"] = pairs
            result["pair_order"] = (
                "after an untimed warm-up of both: ours then the peer, for each forward pair, "
                "then for each forward+backward pair"
            )
            result.update(interleave(ours, peer_c, pairs, phases.start))
        else:
            result["peer"] = "taichi not installed (pip install 'softsense[bench]')"
    result["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    phases.finish()
    return result


def _ours_threads(model: Model) -> int | str:
    """Threads of ours: Warp's CPU kernels run on the calling thread (1); on CUDA, the GPU."""
    return 1 if wp.get_device(model.device).is_cpu else "cuda"
