"""Array argument checks shared by every stage: one vocabulary, one error (:class:`ShapeError`).

Each check converts its argument to float64 and raises a ShapeError that names the argument,
the expected shape and the shape it got.
"""

from __future__ import annotations

import numpy as np

from capture.errors import ShapeError

__all__ = ["as_float", "as_last", "as_matrix", "readonly"]


def as_float(a, name: str) -> np.ndarray:
    """``a`` as a float64 array, or ShapeError naming ``name`` when it is not numeric."""
    try:
        return np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ShapeError(f"{name}: expected a numeric array, got {type(a).__name__} ({e})") from None


def as_last(a, n: int, name: str) -> np.ndarray:
    """``a`` as float64 with shape ``(..., n)``, or ShapeError naming ``name``."""
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ShapeError(f"{name}: expected a numeric array of shape (..., {n}), got {type(a).__name__} ({e})") from None
    if arr.ndim < 1 or arr.shape[-1] != n:
        raise ShapeError(f"{name}: expected shape (..., {n}), got {arr.shape}")
    return arr


def as_matrix(a, name: str, rows: int = 3, cols: int = 3) -> np.ndarray:
    """``a`` as float64 with shape ``(..., rows, cols)``, or ShapeError naming ``name``."""
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ShapeError(
            f"{name}: expected a numeric array of shape (..., {rows}, {cols}), got {type(a).__name__} ({e})"
        ) from None
    if arr.ndim < 2 or arr.shape[-2:] != (rows, cols):
        raise ShapeError(f"{name}: expected shape (..., {rows}, {cols}), got {arr.shape}")
    return arr


def readonly(a, dtype=np.float64) -> np.ndarray:
    """A read-only copy of ``a`` as ``dtype`` (what the frozen core types store)."""
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out
