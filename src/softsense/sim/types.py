"""Warp vector/matrix types per spatial dimension and scalar precision."""

from __future__ import annotations

import numpy as np
import warp as wp

#: Scalar precisions the simulator accepts, by name.
SCALARS = {"float32": wp.float32, "float64": wp.float64}


def scalar_type(precision: str):
    """Warp scalar type for ``"float32"`` or ``"float64"``."""
    try:
        return SCALARS[precision]
    except KeyError:
        raise ValueError(f"precision must be one of {sorted(SCALARS)}, got {precision!r}") from None


def vec_type(dim: int, scalar):
    """Warp vector type of length ``dim`` over ``scalar``."""
    return wp.types.vector(length=dim, dtype=scalar)


def mat_type(dim: int, scalar):
    """Warp ``dim x dim`` matrix type over ``scalar``."""
    return wp.types.matrix(shape=(dim, dim), dtype=scalar)


def numpy_dtype(scalar) -> np.dtype:
    """NumPy dtype matching a Warp scalar type."""
    return np.dtype(np.float64 if scalar == wp.float64 else np.float32)
