"""Plain-numpy reference versions of the compiled kernels of ``vf_drake.surface.kernels``.

The bicubic evaluation is written as the polynomial it is, z(a, b) = sum_kl A[i, j, k, l] a^k b^l
in the cell (i, j) with cell coordinates (a, b) in [0, 1]^2, vectorised over query points.
tests/test_surface_kernels.py checks each against its kernel (``KERNEL_REFERENCES``).
"""

from __future__ import annotations

import numpy as np


def cells(A, g, st):
    """The cell (i, j) of plane points st (n, 2) (clamped to the grid) and their cell coordinates."""
    st = np.atleast_2d(np.asarray(st, dtype=float))
    x = (st[:, 0] - g[0]) / g[2]
    y = (st[:, 1] - g[1]) / g[3]
    i = np.clip(np.floor(x).astype(int), 0, A.shape[0] - 1)
    j = np.clip(np.floor(y).astype(int), 0, A.shape[1] - 1)
    return i, j, x - i, y - j


def evaluate(A, g, st) -> np.ndarray:
    """Reference of ``_eval``: (n, 6) [z, zs, zt, zss, zst, ztt] at plane points st (n, 2)."""
    i, j, a, b = cells(A, g, st)
    C = A[i, j]  # (n, 4, 4)
    k = np.arange(4.0)
    pa = a[:, None] ** k  # a^k
    pb = b[:, None] ** k
    da = np.where(k > 0, k * a[:, None] ** np.maximum(k - 1, 0), 0.0)  # d/da a^k
    db = np.where(k > 0, k * b[:, None] ** np.maximum(k - 1, 0), 0.0)
    dda = np.where(k > 1, k * (k - 1) * a[:, None] ** np.maximum(k - 2, 0), 0.0)
    ddb = np.where(k > 1, k * (k - 1) * b[:, None] ** np.maximum(k - 2, 0), 0.0)

    def form(u, v):
        return np.einsum("nk,nkl,nl->n", u, C, v)

    ih, ik = 1.0 / g[2], 1.0 / g[3]
    return np.column_stack([form(pa, pb), form(da, pb) * ih, form(pa, db) * ik, form(dda, pb) * ih * ih,
                            form(da, db) * ih * ik, form(pa, ddb) * ik * ik])


def evaluate_batch(A, g, st, deriv: bool) -> np.ndarray:
    """Reference of ``_eval_batch``: heights (n, 1), or with their slopes (n, 3)."""
    return evaluate(A, g, st)[:, :3 if deriv else 1]


def cell_bounds(A, g, mask) -> np.ndarray:
    """Reference of ``_cell_bounds``: [zmin, zmax, 1.1 max spectral norm of the Hessian] over 5x5
    samples of every cell in mask, [inf, -inf, 0] elsewhere."""
    out = np.empty(A.shape[:2] + (3,))
    out[...] = [np.inf, -np.inf, 0.0]
    u = np.arange(5) * 0.25
    for i, j in zip(*np.nonzero(mask)):
        s, t = np.meshgrid(g[0] + (i + u) * g[2], g[1] + (j + u) * g[3], indexing="ij")
        e = evaluate(A, g, np.column_stack([s.ravel(), t.ravel()]))
        H = np.stack([np.stack([e[:, 3], e[:, 4]], -1), np.stack([e[:, 4], e[:, 5]], -1)], -2)
        out[i, j] = [e[:, 0].min(), e[:, 0].max(), 1.1 * np.abs(np.linalg.eigvalsh(H)).max()]
    return out


def cost(A, g, p_local, st) -> np.ndarray:
    """Reference of ``_cost``: F = |p - S(s, t)|^2 in plane coordinates, p_local = (ps, pt, ph)."""
    st = np.atleast_2d(np.asarray(st, dtype=float))
    z = evaluate(A, g, st)[:, 0]
    return ((st - np.asarray(p_local[:2])) ** 2).sum(axis=1) + (z - p_local[2]) ** 2


def in_hull(hn, hc, st, tol) -> np.ndarray:
    """Reference of ``_in_hull``: whether plane points st (n, 2) are within tol of the hull."""
    return np.all(np.atleast_2d(st) @ np.asarray(hn).T - hc <= tol, axis=1)


def to_local(R, o, p) -> np.ndarray:
    """Reference of ``_to_local``: (s, t, h) of p in the plane frame (R = [u v n], origin o)."""
    return (np.asarray(p, dtype=float) - o) @ R


# kernel name -> its reference (tested equal in tests/test_surface_kernels.py)
KERNEL_REFERENCES = {
    "_eval": evaluate, "_eval_batch": evaluate_batch, "_cell_bounds": cell_bounds, "_cost": cost,
    "_in_hull": in_hull, "_to_local": to_local,
}
