"""A clamped cantilever scene shared by the clamp and float32 small-strain tests."""

from __future__ import annotations

from softsense.sim import ModelBuilder


def cantilever(
    dim: int,
    res: int,
    span: int,
    thick: int,
    face: int,
    E: float,
    nu: float,
    density: float,
    precision: str,
    clamp_nodes: str | None = None,
):
    """A cantilever along x on a ``res``-node grid (dx = 1/res m): a clamped block 3 cells long
    ending at grid line ``face``, then the free beam, ``span`` cells long and ``thick`` cells
    thick (4 cells deep in 3D), of Young's modulus ``E`` (Pa), Poisson ratio ``nu`` and
    ``density`` (kg/m^3). ``clamp_nodes`` None: the builder's default. Returns (model, state)."""
    kw = {} if clamp_nodes is None else {"clamp_nodes": clamp_nodes}
    b = ModelBuilder(dim=dim, res=res, **kw)
    dx = 1.0 / res
    y0 = res // 2 - thick // 2
    z = [(res // 2 - 2) * dx, (res // 2 + 2) * dx]
    lo = [(face - 3) * dx, y0 * dx] + z[:1] * (dim - 2)
    hi = [face * dx, (y0 + thick) * dx] + z[1:] * (dim - 2)
    b.add_box(lo, hi, E=E, nu=nu, density=density, fixed=True)
    lo[0], hi[0] = face * dx, (face + span) * dx
    b.add_box(lo, hi, E=E, nu=nu, density=density)
    return b.finalize(precision=precision, device="cpu")
