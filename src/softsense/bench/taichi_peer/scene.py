"""Scene setup of the Taichi peer: the scene dict checked and turned into float32 arrays and the
Python constants the kernels are compiled with (NumPy only; no Taichi here)."""

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PeerScene:
    """One scene, ready to be loaded into Taichi fields (P particles, d = dim, T steps, G groups).

    Constants (compiled into the kernels): ``dim``; ``res`` grid nodes per axis; ``dx`` (m) and
    ``inv_dx`` (1/m, ``1 / dx`` rounded as float32 arithmetic would); ``dt`` (s); ``bound`` wall
    thickness (nodes); ``low_wall`` (d,) wall thickness of each low face (0 on axis 1, whose
    floor is the ground plane); ``ground_height`` (m); ``sticky`` (infinite friction) and
    ``mu_f`` (Coulomb coefficient, 0 when sticky); ``act_strength`` (Pa); ``min_mass`` (kg, nodes
    lighter than this are empty); ``gravity`` (d,) m/s^2; ``tangent_mask`` (d,) 1 on the
    non-vertical axes.

    Arrays: ``x``, ``v``, ``fiber`` (P, d) float32 in m, m/s and unit vectors; ``mass`` (kg),
    ``vol`` (m^d), ``E`` (Pa), ``nu`` (P,) float32; ``group`` (P,) int32 (-1 passive);
    ``fixed`` (P,) int32 clamped flag; ``actuation`` (T, G) float32, dimensionless (one zero
    column when the scene has no groups).
    """

    dim: int
    res: int
    dx: float
    inv_dx: float
    dt: float
    bound: int
    low_wall: tuple[int, ...]
    ground_height: float
    sticky: bool
    mu_f: float
    act_strength: float
    min_mass: float
    gravity: tuple[float, ...]
    tangent_mask: tuple[float, ...]
    x: np.ndarray
    v: np.ndarray
    mass: np.ndarray
    vol: np.ndarray
    E: np.ndarray
    nu: np.ndarray
    group: np.ndarray
    fixed: np.ndarray
    fiber: np.ndarray
    actuation: np.ndarray

    @property
    def n_particles(self) -> int:
        """P, the number of particles."""
        return int(self.x.shape[0])

    @property
    def n_groups(self) -> int:
        """G, the number of actuation columns (at least 1)."""
        return int(self.actuation.shape[1])


def prepare_scene(scene: dict, n_act_steps: int) -> PeerScene:
    """Check ``scene`` (the dict documented in `run_peer`) and convert it for ``n_act_steps``
    simulated steps.

    Raises:
        ValueError: ``dim`` is not 2 or 3, the actuation has fewer than ``n_act_steps`` rows, or
            a group index exceeds the number of actuation columns.
    """
    dim = int(scene["dim"])
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    x = np.ascontiguousarray(scene["x"], dtype=np.float32).reshape(-1, dim)
    n = x.shape[0]
    act = np.ascontiguousarray(scene["actuation"], dtype=np.float32)
    if act.ndim == 1:  # (steps,): a single group
        act = act[:, None]
    elif act.ndim == 3:  # (steps, scenes = 1, G)
        act = act.reshape(act.shape[0], -1)
    if act.shape[0] < n_act_steps:
        raise ValueError(f"actuation has {act.shape[0]} steps, {n_act_steps} are simulated")
    act = act[:n_act_steps]
    n_groups = max(int(act.shape[1]), 1)
    if act.shape[1] == 0:
        act = np.zeros((n_act_steps, 1), dtype=np.float32)
    group = np.ascontiguousarray(scene["group"], dtype=np.int32).reshape(n)
    if group.max(initial=-1) >= n_groups:
        raise ValueError("group index exceeds the number of actuation columns")

    def vec(key: str) -> np.ndarray:
        return np.ascontiguousarray(scene[key], dtype=np.float32).reshape(n, dim)

    def scal(key: str) -> np.ndarray:
        return np.ascontiguousarray(scene[key], dtype=np.float32).reshape(n)

    friction = float(scene["friction"])
    dx = float(scene["dx"])
    bound = int(scene.get("bound", 3))
    sticky = math.isinf(friction)
    gravity = np.asarray(scene["gravity"], dtype=np.float64).reshape(dim)
    return PeerScene(
        dim=dim,
        res=int(scene["res"]),
        dx=dx,
        inv_dx=float(np.float32(1.0) / np.float32(dx)),
        dt=float(scene["dt"]),
        bound=bound,
        # Axis 1 (up) has no low wall: the floor is the ground plane with Coulomb friction (as in
        # softsense.sim; see the grid update).
        low_wall=tuple(0 if k == 1 else bound for k in range(dim)),
        ground_height=float(scene["ground_height"]),
        sticky=sticky,
        mu_f=0.0 if sticky else friction,
        act_strength=float(scene["actuation_strength"]),
        # Nodes lighter than this are empty (as in softsense.sim; docs/physics.md).
        min_mass=float(scene.get("min_node_mass", 1e-9 * float(np.min(scene["mass"])))),
        gravity=tuple(float(g) for g in gravity),
        # Keeps the tangential (non-vertical) velocity components at the ground.
        tangent_mask=tuple(0.0 if k == 1 else 1.0 for k in range(dim)),
        x=x,
        v=vec("v"),
        mass=scal("mass"),
        vol=scal("vol"),
        E=scal("E"),
        nu=scal("nu"),
        group=group,
        fixed=np.ascontiguousarray(scene["fixed"], dtype=np.int32).reshape(n),
        fiber=vec("fiber"),
        actuation=act,
    )
