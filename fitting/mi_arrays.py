"""NumPy <-> Mitsuba array conversion for the vectorised (JIT) variants.

Whole arrays go to Mitsuba in one call; the scalar variant (Mitsuba's fallback without
libLLVM >= 16, see `brdf.mitsuba_runtime`) cannot do that, and `vectorized` says so.
"""

from __future__ import annotations

import numpy as np

from brdf.mitsuba_runtime import is_vectorized, mitsuba


def vectorized(what: str):
    """The Mitsuba module, provided its variant is vectorised; else a `RuntimeError` naming
    `what` needs it."""
    mi = mitsuba()
    if not is_vectorized():
        raise RuntimeError(
            f"{what} needs a vectorised Mitsuba variant (llvm_ad_rgb, which needs libLLVM >= 16),"
            f" but Mitsuba runs {mi.variant()!r}"
        )
    return mi


def vector3(arr: np.ndarray):
    """A Mitsuba `Vector3f` of an `(N, 3)` array."""
    mi = mitsuba()
    arr = np.asarray(arr, dtype=np.float32)
    return mi.Vector3f(*[mi.Float(np.ascontiguousarray(arr[:, i])) for i in range(3)])


def numpy3(value) -> np.ndarray:
    """An `(N, 3)` float64 array of a Mitsuba 3-vector or colour."""
    return np.array(value, dtype=np.float64).reshape(3, -1).T


def numpy1(value) -> np.ndarray:
    """An `(N,)` float64 array of a Mitsuba `Float` (or a mask, as float)."""
    return np.array(value, dtype=np.float64).reshape(-1)
