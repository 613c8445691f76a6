"""Input validation shared by the core modules: malformed input raises ValueError saying what is wrong."""

from __future__ import annotations

import math

import numpy as np


def as_vector(x, n: int, name: str) -> np.ndarray:
    """x as a finite float64 vector of shape (n,), else ValueError."""
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    # math.isfinite over the values: a few times cheaper than np.isfinite(a).all() for the short
    # vectors of the hot paths (a 3-vector at the reference rate)
    if not all(map(math.isfinite, a.tolist())):
        raise ValueError(f"{name} must be finite, got {a}")
    return a


def as_rotation(R, name: str, tol: float = 1e-6) -> np.ndarray:
    """R as a proper orthonormal (3, 3) rotation matrix, else ValueError."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"{name} must be a finite (3, 3) rotation matrix")
    if np.abs(R.T @ R - np.eye(3)).max() > tol or np.linalg.det(R) < 0:
        raise ValueError(f"{name} is not a proper orthonormal rotation")
    return R
