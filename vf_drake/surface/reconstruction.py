"""eABOS reconstruction of the surface from unordered control points (see ``vf_drake.surface``)."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CloughTocher2DInterpolator, CubicSpline
from scipy.spatial import cKDTree

from vf_drake.surface.closest import Surface
from vf_drake.surface.grid import MIN_POINTS, _as_array, _hull_polygon

def reconstruct(
    points,
    method: str = "eabos",
    resolution: int = 48,
    step: float | None = None,
    margin: int = 2,
    smoothing: float = 0.75,
    tension: float = 1.0,
    precision: float = 5e-5,
    max_iterations: int = 200,
    window: int = 3,
    k_starts: int = 6,
) -> Surface:
    """Reconstruct a C1 surface from unordered control points (N, 3) in B [m] (Sec. II-D).

    method: "eabos" (default; the paper's method, see the module docstring) or "clough_tocher"
      (scipy's C1 Clough-Tocher interpolant on the Delaunay triangulation of the points in the
      reference plane, sampled on the same grid, for comparison).
    resolution: number of grid cells along the longer side of the hull's bounding box (48 gives
      ~3 mm cells on a 15 cm patch); `step` [m] overrides it.
    margin: grid cells added around the hull's bounding box.
    smoothing: in [0, 1], the radius of the ABOS smoothing filter as a fraction of the largest
      data gap (0: no smoothing, nearest-point fill and tensioning only: a rougher surface).
    tension: in [0, 2], the number of tensioning sweeps per iteration as a multiple of the
      largest data gap in cells.
    precision: [m] the residual iterations stop when every control point is within it.
    window: half-width in cells of the warm-started search window; k_starts: number of nearest
      nodes the global search starts Newton from.
    """
    P = _as_array(points, 3, "points")
    if P.shape[0] < MIN_POINTS:
        raise ValueError(f"reconstruct: need at least {MIN_POINTS} control points, got {P.shape[0]}")
    for name, val, lo, hi in (
        ("smoothing", smoothing, 0.0, 1.0),
        ("tension", tension, 0.0, 2.0),
    ):
        if not np.isfinite(val) or not lo <= val <= hi:
            raise ValueError(f"reconstruct: {name} must be in [{lo}, {hi}], got {val}")
    if not (np.isfinite(precision) and precision > 0):
        raise ValueError(f"reconstruct: precision must be positive, got {precision}")
    if int(resolution) < 4:
        raise ValueError(f"reconstruct: resolution must be >= 4, got {resolution}")
    if step is not None and not (np.isfinite(step) and step > 0):
        raise ValueError(f"reconstruct: step must be positive, got {step}")
    if int(margin) < 1 or int(window) < 1 or int(k_starts) < 1:
        raise ValueError("reconstruct: margin, window and k_starts must be >= 1")
    method = str(method).lower().replace("-", "_")
    if method not in ("eabos", "clough_tocher"):
        raise ValueError(f"reconstruct: method must be 'eabos' or 'clough_tocher', got {method!r}")

    origin, R = _reference_plane(P)
    local = (P - origin) @ R
    st, h = local[:, :2], local[:, 2]
    lo, hi = st.min(axis=0), st.max(axis=0)
    ext = hi - lo
    if step is None:
        step = float(ext.max()) / int(resolution)
    if np.any(ext < 4 * step):
        raise ValueError("reconstruct: the control points span too small an area for the grid")
    nu = int(np.ceil(ext[0] / step)) + 1 + 2 * int(margin)
    nv = int(np.ceil(ext[1] / step)) + 1 + 2 * int(margin)
    if nu * nv > 4_000_000:
        raise ValueError(f"reconstruct: grid of {nu}x{nv} nodes is too large; increase step")
    c = 0.5 * (lo + hi)
    grid_s = c[0] + (np.arange(nu) - 0.5 * (nu - 1)) * step
    grid_t = c[1] + (np.arange(nv) - 0.5 * (nv - 1)) * step
    if method == "eabos":
        Z = _abos(st, h, grid_s, grid_t, smoothing, tension, precision, int(max_iterations))
        interpolant = None
    else:
        Z, interpolant = _clough_tocher_grid(st, h, grid_s, grid_t)
    surface = Surface(P.copy(), origin, R, grid_s, grid_t, Z, method, window, k_starts)
    surface.interpolant = interpolant
    return surface


def _reference_plane(P):
    """Least-squares plane: origin (centroid) and R = [u v n] with n toward +z of B."""
    origin = P.mean(axis=0)
    _, sv, Vt = np.linalg.svd(P - origin, full_matrices=False)
    if sv[0] <= 1e-9 or sv[1] <= 1e-6 * sv[0]:
        raise ValueError("reconstruct: control points are coincident or collinear")
    u, v, n = Vt[0], Vt[1], Vt[2]
    if n[2] < 0 or (n[2] == 0 and (n[0] < 0 or (n[0] == 0 and n[1] < 0))):
        n = -n
    v = np.cross(n, u)
    R = np.column_stack([u, v, n])
    return origin, R


def _box_filter(X, r):
    """Mean over a (2r+1)^2 window with edge replication (separable, cumulative sums)."""
    if r <= 0:
        return X
    for axis in (0, 1):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r + 1, r)
        C = np.cumsum(np.pad(X, pad, mode="edge"), axis=axis)
        n = X.shape[axis]
        hi = np.take(C, np.arange(2 * r + 1, 2 * r + 1 + n), axis=axis)
        lo = np.take(C, np.arange(0, n), axis=axis)
        X = (hi - lo) / (2 * r + 1)
    return X


def _abos(st, h, grid_s, grid_t, smoothing, tension, precision, max_iterations):
    """ABOS gridding of heights h at plane points st onto the grid (Dressler, ch. 2).

    Each iteration: nearest-point fill of the residuals DZ into DP (matrix NB); tensioning of DP
    (Jacobi membrane sweeps on the nodes that hold no point); smoothing of DP (box filter applied
    twice, radius smoothing * K halving over the first iterations down to smoothing * K / 2,
    K the largest data gap in cells; a floor that keeps the late corrections from raising
    bull's-eyes of curvature at the points); P += DP; the residuals are then measured on the
    C1 (tensor cubic spline) evaluation of P, z_k = Phi_k . P . Psi_k with the cardinal spline
    bases Phi (s) and Psi (t) at the points, since that evaluation is linear in P.
    """
    nu, nv = len(grid_s), len(grid_t)
    hs = grid_s[1] - grid_s[0]
    S, T = np.meshgrid(grid_s, grid_t, indexing="ij")
    nodes = np.column_stack([S.ravel(), T.ravel()])
    dist, NB = cKDTree(st).query(nodes)
    NB = NB.reshape(nu, nv)
    K = max(1, int(np.ceil(dist.max() / hs)))  # largest data gap, in cells
    ip = np.clip(np.rint((st[:, 0] - grid_s[0]) / hs).astype(int), 0, nu - 1)
    jp = np.clip(np.rint((st[:, 1] - grid_t[0]) / hs).astype(int), 0, nv - 1)
    held = np.zeros((nu, nv), bool)
    held[ip, jp] = True
    n_tension = int(round(tension * K))
    Phi = CubicSpline(grid_s, np.eye(nu), axis=0)(st[:, 0])  # (N, nu) cardinal bases
    Psi = CubicSpline(grid_t, np.eye(nv), axis=0)(st[:, 1])  # (N, nv)
    P = np.full((nu, nv), 0.0)
    Q = np.zeros((nu + 2, nv + 2))
    DZ = h.copy()
    for it in range(max_iterations):
        DP = DZ[NB]
        fixed = DP[held]
        for _ in range(n_tension):  # membrane sweeps, edge-replicated borders
            Q[1:-1, 1:-1] = DP
            Q[0, 1:-1] = DP[0]
            Q[-1, 1:-1] = DP[-1]
            Q[1:-1, 0] = DP[:, 0]
            Q[1:-1, -1] = DP[:, -1]
            DP = 0.25 * (Q[:-2, 1:-1] + Q[2:, 1:-1] + Q[1:-1, :-2] + Q[1:-1, 2:])
            DP[held] = fixed
        r = int(round(smoothing * K * max(0.5, 1.0 / (1 << min(it, 30)))))
        DP = _box_filter(_box_filter(DP, r), r)
        P = P + DP
        DZ = h - np.einsum("ki,ij,kj->k", Phi, P, Psi)
        if np.max(np.abs(DZ)) < precision:
            break
    return P


def _clough_tocher_grid(st, h, grid_s, grid_t):
    """Clough-Tocher C1 interpolant of the points (scipy, on their Delaunay triangulation) sampled
    at the grid nodes; outside the hull, where it is undefined, continued to first order from the
    nearest hull point (value and slope), so that the grid spline has no kink at the hull."""
    ct = CloughTocher2DInterpolator(st, h)
    S, T = np.meshgrid(grid_s, grid_t, indexing="ij")
    nodes = np.column_stack([S.ravel(), T.ravel()])
    poly = _hull_polygon(st)
    e = np.roll(poly, -1, axis=0) - poly
    nrm = np.column_stack([e[:, 1], -e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]
    off = np.einsum("ij,ij->i", nrm, poly)

    def ev(x):  # the interpolant inside the hull only (scipy's simplex search is slow outside)
        x = np.atleast_2d(x)
        inside = np.all(x @ nrm.T - off <= -1e-12, axis=1)
        out = np.full(len(x), np.nan)
        out[inside] = ct(x[inside])
        return out

    z = ev(nodes)
    bad = ~np.isfinite(z)
    if np.any(bad):
        centre = poly.mean(axis=0)
        x = nodes[bad]
        # nearest point of the hull polygon to each outside node
        best = np.full(len(x), np.inf)
        foot = np.zeros_like(x)
        for k in range(len(poly)):
            a, b = poly[k], poly[(k + 1) % len(poly)]
            e = b - a
            tau = np.clip(((x - a) @ e) / (e @ e), 0.0, 1.0)
            q = a + tau[:, None] * e
            d = np.sum((x - q) ** 2, axis=1)
            m = d < best
            best[m], foot[m] = d[m], q[m]
        h_fd = 1e-4 * float(np.ptp(st, axis=0).max())
        inner = foot + (centre - foot) * (3 * h_fd / np.linalg.norm(centre - foot, axis=1))[:, None]
        z0 = ev(inner)
        gs = (ev(inner + [h_fd, 0.0]) - ev(inner - [h_fd, 0.0])) / (2 * h_fd)
        gt = (ev(inner + [0.0, h_fd]) - ev(inner - [0.0, h_fd])) / (2 * h_fd)
        gs[~np.isfinite(gs)] = 0.0
        gt[~np.isfinite(gt)] = 0.0
        # first order, the slope clipped to 0.3 (thin boundary triangles give wild slopes)
        scale = np.minimum(1.0, 0.3 / np.maximum(np.hypot(gs, gt), 1e-12))
        ext = z0 + scale * (gs * (x[:, 0] - inner[:, 0]) + gt * (x[:, 1] - inner[:, 1]))
        ok = np.isfinite(ext)
        zb = z[bad]
        zb[ok] = ext[ok]
        z[bad] = zb
        still = ~np.isfinite(z)
        if np.any(still):
            good = ~still
            _, idx = cKDTree(nodes[good]).query(nodes[still])
            z[still] = z[good][idx]
    return z.reshape(S.shape), ct
