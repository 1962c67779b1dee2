"""Strain-sensor readings: diagonal Green strain and Green strain rate per particle.

A sensor sits on one particle and measures, along each material (rest-configuration) axis, the
stretch part of (Spielberg et al., Sec. III)

- the Green strain ``S = 1/2 (F^T F - I)`` (dimensionless), and
- its rate ``dS/dt = 1/2 F^T (C^T + C) F`` (1/s),

where ``F`` is the deformation gradient and ``C`` the APIC affine velocity, which in MLS-MPM is
the particle's velocity gradient (so ``dF/dt = C F`` and the rate follows by differentiating
``S``). Only the diagonals are kept: real stretch sensors measure stretch, not shear. Both
tensors live in material space, so the readings are invariant under rigid motions of the body.

Channel layout of one sensor (``2 * dim`` values, see `channel_names`)::

    [S_00, ..., S_{d-1,d-1}, dS_00, ..., dS_{d-1,d-1}]

i.e. ``["strain_xx", "strain_yy", "rate_xx", "rate_yy"]`` in 2D and
``["strain_xx", "strain_yy", "strain_zz", "rate_xx", "rate_yy", "rate_zz"]`` in 3D.

The Warp kernels (`strain_kernels`) run on CPU and CUDA and are differentiable: they read the
state's displacement gradient ``H = F - I`` (what `State` stores: ``state.H``; the strain is
``1/2 (H + H^T + H^T H)``, so a small strain keeps its digits in float32) and ``C`` and only
write the output array, so a ``wp.Tape`` (or a recorded adjoint
launch, see `sensor_launch_spec`) carries gradients from the readings back into a rollout.

No ``from __future__ import annotations`` here: Warp reads the kernel annotations at definition
time.
"""

import functools
from types import SimpleNamespace

import numpy as np
import warp as wp

from softsense.sim.solver import LaunchSpec
from softsense.sim.state import State
from softsense.sim.types import mat_type

_AXES = "xyz"


def _check_dim(dim: int) -> None:
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim}")


def channel_names(dim: int) -> list[str]:
    """Names of the ``2 * dim`` channels of one sensor, in storage order.

    ``strain_<aa>`` is the diagonal Green strain ``S_aa`` along material axis ``a``
    (dimensionless), ``rate_<aa>`` its time derivative ``dS_aa/dt`` (1/s). Strain channels come
    first, then rate channels, e.g. ``["strain_xx", "strain_yy", "rate_xx", "rate_yy"]`` in 2D.
    """
    _check_dim(dim)
    axes = _AXES[:dim]
    return [f"strain_{a}{a}" for a in axes] + [f"rate_{a}{a}" for a in axes]


def num_channels(dim: int) -> int:
    """Channels per sensor: ``2 * dim`` (strain diagonal, then strain-rate diagonal)."""
    _check_dim(dim)
    return 2 * dim


#: Channel names per dimension (the same lists `channel_names` returns, as tuples).
CHANNEL_NAMES = {2: tuple(channel_names(2)), 3: tuple(channel_names(3))}


# --------------------------------------------------------------------------------------------
# Warp kernels


@functools.cache
def strain_kernels(dim: int, scalar) -> SimpleNamespace:
    """The sensor kernels for ``dim`` (2 or 3) and ``scalar`` (``wp.float32``/``wp.float64``).

    ``readings_all(H, C, out)``: one thread per particle ``p``, ``out[p] = readings(H[p], C[p])``.
    ``readings_at(H, C, indices, out)``: one thread per sensor ``i``,
    ``out[i] = readings(H[indices[i]], C[indices[i]])``.
    ``H`` (the displacement gradient F - I, as `State` stores it), ``C`` are arrays of
    ``mat(dim, dim)``; ``out`` is a 2D array (N, 2 * dim) of ``scalar``. Both kernels are
    differentiable with respect to ``H`` (i.e. F) and ``C``.
    """
    _check_dim(dim)
    mat = mat_type(dim, scalar)

    @wp.func
    def strain_and_rate(H: mat, Cp: mat):
        """Green strain and its rate (full matrices) of one particle, from H = F - I."""
        # S = 1/2 (F^T F - I) written as 1/2 (H + H^T + H^T H): the same tensor, but small
        # strains do not come from the cancellation F^T F - I (which loses about half the
        # digits of a 1e-4 strain in float32).
        Fp = wp.identity(n=dim, dtype=scalar) + H
        Ht = wp.transpose(H)
        S = scalar(0.5) * (H + Ht + Ht * H)
        R = scalar(0.5) * (wp.transpose(Fp) * (wp.transpose(Cp) + Cp) * Fp)
        return S, R

    @wp.kernel(module="unique")
    def readings_all(
        H: wp.array(dtype=mat),
        C: wp.array(dtype=mat),
        out: wp.array2d(dtype=scalar),
    ):
        p = wp.tid()
        S, R = strain_and_rate(H[p], C[p])
        for a in range(dim):
            out[p, a] = S[a, a]
            out[p, dim + a] = R[a, a]

    @wp.kernel(module="unique")
    def readings_at(
        H: wp.array(dtype=mat),
        C: wp.array(dtype=mat),
        indices: wp.array(dtype=wp.int32),
        out: wp.array2d(dtype=scalar),
    ):
        i = wp.tid()
        p = indices[i]
        S, R = strain_and_rate(H[p], C[p])
        for a in range(dim):
            out[i, a] = S[a, a]
            out[i, dim + a] = R[a, a]

    return SimpleNamespace(readings_all=readings_all, readings_at=readings_at, mat=mat)


def _dim_and_scalar(H: wp.array) -> tuple[int, object]:
    """Spatial dimension and scalar type of an array of square matrices (the state's H)."""
    if getattr(H, "is_identity_plus_H", False):
        raise ValueError("the sensor kernels read the state's H = F - I (state.H), not state.F")
    shape = getattr(getattr(H, "dtype", None), "_shape_", None)
    if shape is None or len(shape) != 2 or shape[0] != shape[1] or shape[0] not in (2, 3):
        raise ValueError(
            f"H must be a Warp array of 2x2 or 3x3 matrices, got {getattr(H, 'dtype', type(H))}"
        )
    return int(shape[0]), H.dtype._wp_scalar_type_


def as_index_array(
    indices: np.ndarray | wp.array, num_particles: int, device: str | None = None
) -> wp.array:
    """Sensor particle indices as a Warp int32 array on ``device``.

    NumPy input (any integer dtype, shape (N,)) is range-checked against ``num_particles``;
    a Warp array must already be 1-D int32 and is returned as is (its values are not read back
    from the device; out-of-range entries are the caller's responsibility). Convert once and
    reuse the result inside long or taped loops, so no array is allocated per step.

    Raises:
        ValueError: wrong shape/dtype, or an index outside ``[0, num_particles)``.
    """
    if isinstance(indices, wp.array):
        if indices.dtype != wp.int32 or indices.ndim != 1:
            raise ValueError(
                f"indices must be a 1-D int32 array, got ndim={indices.ndim}, dtype={indices.dtype}"
            )
        return indices
    idx = np.asarray(indices)
    if idx.ndim != 1:
        raise ValueError(f"indices must have shape (N,), got shape {idx.shape}")
    if idx.size and not np.issubdtype(idx.dtype, np.integer):
        raise ValueError(f"indices must be integers, got dtype {idx.dtype}")
    if idx.size and (idx.min() < 0 or idx.max() >= num_particles):
        bad = int(idx[(idx < 0) | (idx >= num_particles)][0])
        raise ValueError(f"sensor index {bad} is outside [0, {num_particles}) (the particles)")
    return wp.array(idx.astype(np.int32), dtype=wp.int32, device=device)


def sensor_launch_spec(
    H: wp.array, C: wp.array, out: wp.array, indices: wp.array | None = None
) -> LaunchSpec:
    """The kernel launch computing ``out`` from ``H`` (= F - I) and ``C``, as a `LaunchSpec`.

    For code that records its launches (``wp.launch(..., record_cmd=True)``, forward and
    ``adjoint=True``) the way `softsense.sim.adjoint` does; `launch_sensor_readings` launches it
    directly. Arguments as in `launch_sensor_readings`.
    """
    dim, scalar = _dim_and_scalar(H)
    if C.dtype != H.dtype or C.shape != H.shape:
        raise ValueError(
            f"C must match H (shape {H.shape}, dtype {H.dtype}), got shape {C.shape}, "
            f"dtype {C.dtype}"
        )
    n = H.shape[0] if indices is None else indices.shape[0]
    if out.ndim != 2 or tuple(out.shape) != (n, 2 * dim) or out.dtype != scalar:
        raise ValueError(
            f"out must be a 2-D array of shape ({n}, {2 * dim}) and dtype {scalar.__name__}, "
            f"got shape {tuple(out.shape)}, dtype {getattr(out.dtype, '__name__', out.dtype)}"
        )
    arrays = {"C": C, "out": out} if indices is None else {"C": C, "out": out, "indices": indices}
    for name, a in arrays.items():
        if a.device != H.device:
            raise ValueError(f"{name} is on device {a.device}, H on {H.device}: use one device")
    k = strain_kernels(dim, scalar)
    if indices is None:
        return LaunchSpec(k.readings_all, n, [H, C], [out])
    if indices.dtype != wp.int32 or indices.ndim != 1:
        raise ValueError("indices must be a 1-D int32 Warp array (see as_index_array)")
    return LaunchSpec(k.readings_at, n, [H, C, indices], [out])


def launch_sensor_readings(
    H: wp.array,
    C: wp.array,
    out: wp.array,
    indices: wp.array | None = None,
    record_cmd: bool = False,
):
    """Launch the sensor kernel: ``out[i] = readings(H[p_i], C[p_i])``.

    The low-level entry point for differentiable rollouts: it allocates nothing and copies
    nothing to the host, so it can be called inside ``with wp.Tape():`` between simulator steps
    (the tape then propagates ``out.grad`` into ``H.grad`` and ``C.grad``).

    Args:
        H: displacement gradients ``F - I``, shape (P,) of ``mat(d, d)`` (dimensionless): the
            state's stored ``state.H`` (``state.F``, a copy of I + H, is refused).
        C: affine velocities (velocity gradients), shape (P,) of ``mat(d, d)`` (1/s).
        out: receives the readings, 2-D array (N, 2 d) of the same scalar type: strain
            (dimensionless) then strain rate (1/s), see `channel_names`.
        indices: (N,) int32 Warp array of the sensor particles (see `as_index_array`);
            ``None`` means every particle (N = P).
        record_cmd: return the recorded ``wp.Launch`` instead of running it (for replay).

    Returns:
        The recorded launch when ``record_cmd`` is true, else ``None``.
    """
    launch = sensor_launch_spec(H, C, out, indices).launch(H.device, record_cmd)
    return launch if record_cmd else None


def sensor_readings(
    state: State,
    indices: np.ndarray | wp.array | None = None,
    out: wp.array | None = None,
    numpy: bool = False,
) -> wp.array | np.ndarray:
    """Strain-sensor readings of the particles ``indices`` of a simulator state.

    Args:
        state: the state; its ``H = F - I`` (dimensionless) and ``C`` (1/s) are read. With
            batched scenes the particles of scene ``s`` are ``s * P + k`` (see `ModelBuilder.finalize`).
        indices: sensor particles, (N,) integers (NumPy, range-checked) or an int32 Warp array;
            ``None`` reads every particle (N = P).
        out: optional 2-D Warp array (N, 2 d) of the state's precision to write into; when
            omitted one is allocated on the state's device, with ``requires_grad`` if ``H`` or
            ``C`` has it (so the call can sit inside a ``wp.Tape``).
        numpy: return a NumPy copy (on the host, the state's precision) instead of the Warp
            array; ``out``, when given, is still written.

    Returns:
        Array of shape (N, 2 d), channels ``[S_00 .. S_dd, dS_00 .. dS_dd]`` (strain
        dimensionless, rate in 1/s; see `channel_names`); with batched scenes the rows follow
        ``indices`` (the particles ``s * P + k``). A Warp array (``out`` when given), or a
        NumPy float32/float64 array with ``numpy=True``.
    """
    H, C = state.H, state.C
    dim, scalar = _dim_and_scalar(H)
    idx = None if indices is None else as_index_array(indices, H.shape[0], H.device)
    n = H.shape[0] if idx is None else idx.shape[0]
    # On the CPU ``.numpy()`` is a view: a caller's ``out`` is copied so that its next write
    # does not change the returned readings; a fresh one is nobody else's.
    copy = out is not None
    if out is None:
        out = wp.zeros(
            (n, 2 * dim),
            dtype=scalar,
            device=H.device,
            requires_grad=bool(H.requires_grad or C.requires_grad),
        )
    launch_sensor_readings(H, C, out, idx)
    if not numpy:
        return out
    return np.array(out.numpy()) if copy else out.numpy()


# --------------------------------------------------------------------------------------------
# NumPy reference


def sensor_readings_numpy(
    F: np.ndarray | None, C: np.ndarray, *, H: np.ndarray | None = None
) -> np.ndarray:
    """The same readings in NumPy, for stored frames and as a test reference.

    Args:
        F: deformation gradients, shape (..., P, d, d) with d = 2 or 3 (dimensionless);
            leading axes (e.g. time) are kept. ``None`` when ``H`` is given.
        C: affine velocities of the same shape (1/s).
        H: the displacement gradients ``F - I`` instead of ``F`` (e.g. ``state.H.numpy()``:
            in float32 a strain below ~1e-7 survives in H but not in F).

    Returns:
        Array of shape (..., P, 2 d): ``[S_00 .. S_dd, dS_00 .. dS_dd]``; float32 for float32
        input, float64 otherwise.
    """
    if (F is None) == (H is None):
        raise ValueError("give the deformation gradient as F or as H = F - I (one of them)")
    name = "F" if H is None else "H"
    G = np.asarray(F if H is None else H)
    C = np.asarray(C)
    if G.ndim < 2 or G.shape[-1] != G.shape[-2] or G.shape[-1] not in (2, 3):
        raise ValueError(f"{name} must have shape (..., d, d) with d = 2 or 3, got {G.shape}")
    if C.shape != G.shape:
        raise ValueError(f"C must have the shape of {name} {G.shape}, got {C.shape}")
    dtype = np.result_type(G.dtype, C.dtype, np.float32)
    G = G.astype(dtype, copy=False)
    C = C.astype(dtype, copy=False)
    eye = np.eye(G.shape[-1], dtype=dtype)
    # Diagonal of 1/2 (H + H^T + H^T H), H = F - I (see strain_kernels for why not F^T F - I):
    # S_aa = H_aa + 1/2 sum_k H_ka^2.
    F, H = (G, G - eye) if H is None else (G + eye, G)
    strain = np.einsum("...aa->...a", H) + dtype.type(0.5) * np.sum(H * H, axis=-2)
    # Diagonal of 1/2 F^T (C^T + C) F: 1/2 sum_kl F_ka (C + C^T)_kl F_la.
    D = C + np.swapaxes(C, -1, -2)
    rate = dtype.type(0.5) * np.einsum("...ka,...kl,...la->...a", F, D, F)
    return np.concatenate([strain, rate], axis=-1).astype(dtype, copy=False)


def sensor_readings_torch(F, C):
    """`sensor_readings_numpy` in PyTorch, differentiable with respect to ``F`` and ``C``
    (..., P, d, d) -> (..., P, 2 d): how a torch controller reads its sensors from the states
    the torch bridge (`softsense.sim.torch_bridge.simulate`) returns."""
    import torch

    d = F.shape[-1]
    H = F - torch.eye(d, dtype=F.dtype, device=F.device)
    strain = torch.diagonal(H, dim1=-2, dim2=-1) + 0.5 * (H * H).sum(dim=-2)
    D = C + C.transpose(-1, -2)
    rate = 0.5 * torch.einsum("...ka,...kl,...la->...a", F, D, F)
    return torch.cat([strain, rate], dim=-1)
