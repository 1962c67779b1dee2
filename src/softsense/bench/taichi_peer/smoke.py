"""A stand-alone smoke run of the Taichi peer (``python -m softsense.bench.taichi_peer``): two
block scenes, 200 steps forward and forward + backward, with the drop of the centre of mass
against free fall."""

import numpy as np

from .runtime import available
from .timing import run_peer


def block_scene(
    steps: int, res: int, lo: tuple[float, ...], counts: tuple[int, ...], split_axis: int
) -> dict:
    """A block of ``counts`` particles per axis at dx/2 spacing from corner ``lo`` (m) on a
    ``res``^d grid, in the scene format of `run_peer`: 4 actuator groups split at the block's
    centre along axis 0 and ``split_axis``, driven by phase-shifted 5 Hz sines over ``steps``
    steps of 1e-4 s; fibers along y, E = 5e4 Pa, nu = 0.3, 1000 kg/m^3, friction 0.5."""
    dim = len(counts)
    dx = 1.0 / res
    spacing = dx / 2
    idx = np.meshgrid(*(np.arange(c) for c in counts), indexing="ij")
    x = np.stack([lo[a] + (idx[a].ravel() + 0.5) * spacing for a in range(dim)], axis=1).astype(
        np.float32
    )
    n = x.shape[0]
    vol = np.full(n, spacing**dim, dtype=np.float32)
    centre = x.mean(axis=0)
    k = split_axis
    group = ((x[:, 0] > centre[0]).astype(np.int32) + 2 * (x[:, k] > centre[k])).astype(np.int32)
    t = np.arange(steps, dtype=np.float32)[:, None] * 1e-4
    phase = np.arange(4, dtype=np.float32)[None, :] * (np.pi / 2)
    actuation = (0.5 * np.sin(2 * np.pi * 5.0 * t + phase)).astype(np.float32)
    up = [0.0, 1.0] + [0.0] * (dim - 2)
    return {
        "dim": dim,
        "res": res,
        "dx": dx,
        "dt": 1e-4,
        "gravity": np.array([0.0, -9.8] + [0.0] * (dim - 2), dtype=np.float32),
        "bound": 3,
        "ground_height": 3 * dx,
        "friction": 0.5,
        "x": x,
        "v": np.zeros_like(x),
        "mass": (1000.0 * vol).astype(np.float32),
        "vol": vol,
        "E": np.full(n, 5e4, dtype=np.float32),
        "nu": np.full(n, 0.3, dtype=np.float32),
        "group": group,
        "fiber": np.tile(np.array(up, dtype=np.float32), (n, 1)),
        "fixed": np.zeros(n, dtype=np.int32),
        "actuation": actuation,
        "actuation_strength": 2e4,
    }


def block_scene_2d(steps: int) -> dict:
    """80 x 80 block (6400 particles) on a 128^2 grid, 4 actuator groups by quadrant."""
    return block_scene(steps, res=128, lo=(0.34, 0.05), counts=(80, 80), split_axis=1)


def box_scene_3d(steps: int) -> dict:
    """~30000-particle box (32 x 30 x 32 at dx/2 spacing) on a 64^3 grid, 4 groups."""
    return block_scene(steps, res=64, lo=(0.25, 0.10, 0.25), counts=(32, 30, 32), split_axis=2)


def main(n_steps: int = 200) -> None:
    """Run both scenes and print their speed and centre-of-mass drop."""
    if not available():
        raise SystemExit("taichi is not installed")
    for name, build in (("2D block", block_scene_2d), ("3D box", box_scene_3d)):
        sc = build(n_steps)
        out = run_peer(sc, steps=n_steps, backward=True, repeats=3)
        fx_ = out["final_x"]
        drop = float(sc["x"][:, 1].mean() - fx_[:, 1].mean())
        free_fall = 0.5 * 9.8 * (n_steps * sc["dt"]) ** 2
        # Symplectic Euler free fall after n steps: g dt^2 n (n + 1) / 2.
        discrete = 0.5 * 9.8 * sc["dt"] ** 2 * n_steps * (n_steps + 1)
        print(
            f"{name}: P={sc['x'].shape[0]} steps={n_steps} "
            f"forward_pps={out['forward_pps']:.3e} backward_pps={out['backward_pps']:.3e} "
            f"finite={bool(np.isfinite(fx_).all())} com_drop={drop:.3e} m "
            f"(free fall g t^2/2 = {free_fall:.3e} m, discrete {discrete:.4e} m) "
            f"taichi {out['taichi_version']}"
        )
