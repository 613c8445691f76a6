"""The grid struct's building blocks shared by the reconstruction and the queries: the hull polygon,
the per-cell bicubic Hermite coefficients of the C1 grid spline, and the input checks."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial import ConvexHull

MIN_POINTS = 6


def _hull_polygon(st):
    try:
        hull = ConvexHull(st)
    except Exception as e:  # QhullError: degenerate input
        raise ValueError(f"reconstruct: degenerate control points ({e})") from None
    v = st[hull.vertices]  # counter-clockwise in 2D
    return v


def _sample_polygon(poly, h):
    """Points along a closed polygon (vertices included), spacing <= h, in order."""
    out = []
    m = len(poly)
    for k in range(m):
        a, b = poly[k], poly[(k + 1) % m]
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / h)))
        tau = np.arange(n) / n
        out.append(a + tau[:, None] * (b - a))
    return np.vstack(out)


def _node_derivatives(grid_s, grid_t, Z):
    zs = CubicSpline(grid_s, Z, axis=0)(grid_s, 1)
    zt = CubicSpline(grid_t, Z, axis=1)(grid_t, 1)
    zst = CubicSpline(grid_t, zs, axis=1)(grid_t, 1)
    return zs, zt, zst


_M = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [-3, 3, -2, -1], [2, -2, 1, 1]])


def _bicubic_coefficients(grid_s, grid_t, Z):
    """Per-cell bicubic Hermite coefficients A (nu-1, nv-1, 4, 4): z = sum A[k,l] a^k b^l.

    Node values and slopes come from the tensor-product cubic spline through the nodes; adjacent
    cells share them, so the surface is C1 across cell edges by construction."""
    hs = grid_s[1] - grid_s[0]
    ht = grid_t[1] - grid_t[0]
    zs, zt, zst = _node_derivatives(grid_s, grid_t, Z)
    fa, fb, fab = zs * hs, zt * ht, zst * hs * ht

    def corners(X):
        return X[:-1, :-1], X[:-1, 1:], X[1:, :-1], X[1:, 1:]

    f00, f01, f10, f11 = corners(Z)
    a00, a01, a10, a11 = corners(fa)
    b00, b01, b10, b11 = corners(fb)
    c00, c01, c10, c11 = corners(fab)
    F = np.stack(
        [
            np.stack([f00, f01, b00, b01], -1),
            np.stack([f10, f11, b10, b11], -1),
            np.stack([a00, a01, c00, c01], -1),
            np.stack([a10, a11, c10, c11], -1),
        ],
        -2,
    )  # (nu-1, nv-1, 4, 4)
    return np.ascontiguousarray(np.einsum("ij,abjk,lk->abil", _M, F, _M))


def _as_array(x, cols, name):
    a = np.asarray(x, dtype=float)
    if a.ndim == 1 and a.shape[0] == cols:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != cols:
        raise ValueError(f"{name} must have shape (n, {cols}), got {np.shape(x)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return a


def _as_point(p):
    try:
        a = np.asarray(p, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"closest_point: p must be a 3-vector of floats, got {p!r}") from None
    if a.size != 3 or a.ndim > 2:
        raise ValueError(f"closest_point: p must have shape (3,), got {a.shape}")
    return np.ascontiguousarray(a.reshape(3))
