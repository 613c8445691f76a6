"""Plain-numpy reference versions of the compiled kernels of ``vf_drake.surface.kernels``.

The bicubic evaluation is written as the polynomial it is, z(a, b) = sum_kl A[i, j, k, l] a^k b^l
in the cell (i, j) with cell coordinates (a, b) in [0, 1]^2, vectorised over query points.
tests/test_surface_kernels.py checks each against its kernel (``KERNEL_REFERENCES``).
"""

from __future__ import annotations

import numpy as np

from vf_drake.surface.kernels import (
    OUT_DISTANCE,
    Box,
    Grid,
    Hull,
    Local,
    Patch,
    Plane,
    OUT_SIZE,
    OUT_STATUS,
    STATUS_COLD,
    STATUS_GLOBAL_NEEDED,
    STATUS_NOT_FINITE,
    STATUS_WARM,
)


def cells(grid: Grid, st):
    """The cell (i, j) of plane points st (n, 2) (clamped to the grid) and their cell coordinates."""
    st = np.atleast_2d(np.asarray(st, dtype=float))
    x = (st[:, 0] - grid.s0) / grid.ds
    y = (st[:, 1] - grid.t0) / grid.dt
    i = np.clip(np.floor(x).astype(int), 0, grid.A.shape[0] - 1)
    j = np.clip(np.floor(y).astype(int), 0, grid.A.shape[1] - 1)
    return i, j, x - i, y - j


def evaluate(grid: Grid, st) -> np.ndarray:
    """Reference of ``_eval``: (n, 6) [z, zs, zt, zss, zst, ztt] at plane points st (n, 2)."""
    i, j, a, b = cells(grid, st)
    C = grid.A[i, j]  # (n, 4, 4)
    k = np.arange(4.0)
    pa = a[:, None] ** k  # a^k
    pb = b[:, None] ** k
    da = np.where(k > 0, k * a[:, None] ** np.maximum(k - 1, 0), 0.0)  # d/da a^k
    db = np.where(k > 0, k * b[:, None] ** np.maximum(k - 1, 0), 0.0)
    dda = np.where(k > 1, k * (k - 1) * a[:, None] ** np.maximum(k - 2, 0), 0.0)
    ddb = np.where(k > 1, k * (k - 1) * b[:, None] ** np.maximum(k - 2, 0), 0.0)

    def form(u, v):
        return np.einsum("nk,nkl,nl->n", u, C, v)

    ih, ik = 1.0 / grid.ds, 1.0 / grid.dt
    return np.column_stack([form(pa, pb), form(da, pb) * ih, form(pa, db) * ik, form(dda, pb) * ih * ih,
                            form(da, db) * ih * ik, form(pa, ddb) * ik * ik])


def evaluate_batch(grid: Grid, st, deriv: bool) -> np.ndarray:
    """Reference of ``_eval_batch``: heights (n, 1), or with their slopes (n, 3)."""
    return evaluate(grid, st)[:, :3 if deriv else 1]


def cell_bounds(grid: Grid, mask) -> np.ndarray:
    """Reference of ``_cell_bounds``: [zmin, zmax, 1.1 max spectral norm of the Hessian] over 5x5
    samples of every cell in mask, [inf, -inf, 0] elsewhere."""
    out = np.empty(grid.A.shape[:2] + (3,))
    out[...] = [np.inf, -np.inf, 0.0]
    u = np.arange(5) * 0.25
    for i, j in zip(*np.nonzero(mask)):
        s, t = np.meshgrid(grid.s0 + (i + u) * grid.ds, grid.t0 + (j + u) * grid.dt, indexing="ij")
        e = evaluate(grid, np.column_stack([s.ravel(), t.ravel()]))
        H = np.stack([np.stack([e[:, 3], e[:, 4]], -1), np.stack([e[:, 4], e[:, 5]], -1)], -2)
        out[i, j] = [e[:, 0].min(), e[:, 0].max(), 1.1 * np.abs(np.linalg.eigvalsh(H)).max()]
    return out


def cost(grid: Grid, q: Local, st) -> np.ndarray:
    """Reference of ``_cost``: F = |p - S(s, t)|^2 at plane points st (n, 2) for the query point q
    in the plane frame."""
    st = np.atleast_2d(np.asarray(st, dtype=float))
    z = evaluate(grid, st)[:, 0]
    return ((st - np.array([q.s, q.t])) ** 2).sum(axis=1) + (z - q.h) ** 2


def in_hull(hull: Hull, st, tol) -> np.ndarray:
    """Reference of ``_in_hull``: whether plane points st (n, 2) are within tol of the hull."""
    return np.all(np.atleast_2d(st) @ hull.normals.T - hull.offsets <= tol, axis=1)


def to_local(plane: Plane, p) -> Local:
    """Reference of ``_to_local``: (s, t, h) of p in the plane frame (R_BP = [u v n])."""
    return Local(*((np.asarray(p, dtype=float) - plane.origin) @ plane.R_BP))


# -- the closest-point search -----------------------------------------------------------------
# F(s, t) = |p - S(s, t)|^2 with S(s, t) = (s, t, z(s, t)) in the plane frame; the half gradient
# and half Hessian of F are
#     G = (s - p_s, t - p_t) + (z - p_h) grad z,   H = I + grad z grad z^T + (z - p_h) Hess z,
# and H is positive definite where |z - p_h| |Hess z| < 1 (the convexity test of ``certified``).



def _model(grid: Grid, q: Local, x):
    """F, its half gradient G (2,) and half Hessian H (2, 2) at the plane point x = (s, t)."""
    z, zs, zt, zss, zst, ztt = evaluate(grid, x)[0]
    d = np.asarray(x, dtype=float) - [q.s, q.t]
    dh = z - q.h
    grad_z = np.array([zs, zt])
    H = np.eye(2) + np.outer(grad_z, grad_z) + dh * np.array([[zss, zst], [zst, ztt]])
    return d @ d + dh * dh, d + dh * grad_z, H, grad_z


def _det(H) -> float:
    return H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0]


def certified(grid: Grid, bounds, q: Local, d: float) -> bool:
    """Reference of ``_certified``: whether the answer at distance d is certainly global. Any closer
    surface point projects into the disc of radius d around (q.s, q.t); over the cells of the square
    around that disc the per-cell bounds ``bounds[0]`` (``cell_bounds``) give the height range and a
    curvature bound, and F is convex there if max |p_h - z| * max |Hess z| < 0.9 (cells outside the
    hull have no bounds: an empty range certifies)."""
    cb = bounds[0]
    i0, i1 = np.clip(np.floor((q.s + np.array([-d, d]) - grid.s0) / grid.ds).astype(int), 0, cb.shape[0] - 1)
    j0, j1 = np.clip(np.floor((q.t + np.array([-d, d]) - grid.t0) / grid.dt).astype(int), 0, cb.shape[1] - 1)
    block = cb[i0:i1 + 1, j0:j1 + 1].reshape(-1, 3)
    z_min, z_max, curvature = block[:, 0].min(), block[:, 1].max(), block[:, 2].max()
    if z_min > z_max:
        return True
    return bool(max(abs(q.h - z_min), abs(q.h - z_max)) * curvature < 0.9)


def newton(grid: Grid, q: Local, st0, box: Box, iterations: int = 40, halvings: int = 30):
    """Reference of ``_newton``: min F over the box from st0, projected Newton.

    Newton step -H^-1 G, with the Gauss-Newton matrix I + grad z grad z^T where H is not safely
    positive definite; a coordinate at a face of the box whose step pushes outward is frozen (the
    other one then steps -G_k / H_kk); backtracking halves the step until F does not increase.
    Returns (s, t, F)."""
    x = np.asarray(st0, dtype=float).copy()
    lo, hi = np.array([box.lo_s, box.lo_t]), np.array([box.hi_s, box.hi_t])
    F, G, H, grad_z = _model(grid, q, x)
    for _ in range(iterations):
        if H[0, 0] <= 1e-3 or _det(H) <= 1e-6:
            H = np.eye(2) + np.outer(grad_z, grad_z)
        step = -np.array([H[1, 1] * G[0] - H[0, 1] * G[1], H[0, 0] * G[1] - H[0, 1] * G[0]]) / _det(H)
        pushes_out = (x <= lo) & (step < 0.0) | (x >= hi) & (step > 0.0)
        if pushes_out[0]:
            step = np.array([0.0, -G[1] / H[1, 1]])
        if (x[1] <= lo[1] and step[1] < 0.0) or (x[1] >= hi[1] and step[1] > 0.0):
            s_held = (x[0] <= lo[0] and G[0] > 0.0) or (x[0] >= hi[0] and G[0] < 0.0)
            step = np.array([0.0 if s_held else -G[0] / H[0, 0], 0.0])
        for lam in 0.5 ** np.arange(halvings):
            x_new = np.clip(x + lam * step, lo, hi)
            F_new = float(cost(grid, q, x_new)[0])
            if F_new <= F:
                break
        else:
            break
        moved = np.abs(x_new - x).sum()
        x, F = x_new, F_new
        if moved < 1e-13:
            break
        F, G, H, grad_z = _model(grid, q, x)
    return float(x[0]), float(x[1]), float(F)


def boundary(grid: Grid, hull: Hull, q: Local, best_F: float, iterations: int = 30, halvings: int = 30):
    """Reference of ``_boundary``: the point of the hull boundary curve S(v_k + tau e_k), tau in
    [0, 1], nearest p with F below best_F, edge by edge: from the foot of p on the straight edge
    (whose in-plane distance is a lower bound of F on it: edges that cannot beat the best are
    skipped), Newton on F(tau) (derivatives e.G and e^T H e), backtracking. Returns (s, t, F), F
    inf if no edge beats best_F."""
    p2 = np.array([q.s, q.t])
    best = (0.0, 0.0, np.inf)
    for v, w in zip(hull.vertices, np.roll(hull.vertices, -1, axis=0)):
        e = w - v
        L2 = e @ e
        tau = min(max(((p2 - v) @ e) / L2, 0.0), 1.0)
        foot = v + tau * e - p2
        if foot @ foot >= min(best_F, best[2]):
            continue
        F, G, H, grad_z = _model(grid, q, v + tau * e)
        for _ in range(iterations):
            d1, d2 = e @ G, e @ H @ e
            if d2 <= 1e-3 * L2:  # Gauss-Newton
                d2 = L2 + (e @ grad_z) ** 2
            step = -d1 / d2
            if (tau <= 0.0 and step < 0.0) or (tau >= 1.0 and step > 0.0):
                break
            for lam in 0.5 ** np.arange(halvings):
                tau_new = min(max(tau + lam * step, 0.0), 1.0)
                F_new = float(cost(grid, q, v + tau_new * e)[0])
                if F_new <= F:
                    break
            else:
                break
            moved = abs(tau_new - tau) * np.sqrt(L2)
            tau, F = tau_new, F_new
            if moved < 1e-13:
                break
            F, G, H, grad_z = _model(grid, q, v + tau * e)
        if F < best[2]:
            best = (float(v[0] + tau * e[0]), float(v[1] + tau * e[1]), float(F))
    return best


def kkt(grid: Grid, hull: Hull, q: Local, st) -> bool:
    """Reference of ``_kkt``: whether the boundary point st is a KKT point of min F over the hull:
    -G is a non-negative combination of the outward normals of the active edges (one, or two at a
    vertex), to 1e-12."""
    _, G, _, _ = _model(grid, q, st)
    hn = hull.normals
    active = np.nonzero(np.abs(hn @ st - hull.offsets) <= 1e-10)[0][:2]
    if active.size == 0:
        return False
    if active.size == 1:
        return bool(-(G @ hn[active[0]]) >= -1e-12)
    N = np.column_stack([hn[active[0]], hn[active[1]]])
    if abs(_det(N)) < 1e-14:
        return False
    mu = np.array([-G[0] * N[1, 1] + G[1] * N[0, 1], -G[1] * N[0, 0] + G[0] * N[1, 0]]) / _det(N)
    return bool(np.all(mu >= -1e-12))


def finish(grid: Grid, plane: Plane, st, p, status: float, inside: bool) -> np.ndarray:
    """Reference of ``_finish``: the answer vector [point (3), normal (3), distance, signed distance,
    s, t, status, inside, hint (4)] in B for the surface point at st: point o + R (s, t, z), unit
    normal R (-z_s, -z_t, 1) / |.|, the distance signed by the side of the normal, the hint the cell
    of st and its cell coordinates clamped to [0, 1]."""
    z, zs, zt = evaluate(grid, st)[0, :3]
    point = plane.origin + plane.R_BP @ np.array([st[0], st[1], z])
    normal = plane.R_BP @ (np.array([-zs, -zt, 1.0]) / np.sqrt(zs * zs + zt * zt + 1.0))
    d = np.asarray(p, dtype=float) - point
    dist = np.sqrt(d @ d)
    i, j, a, b = cells(grid, st)
    return np.concatenate([point, normal, [dist, dist if d @ normal >= 0.0 else -dist, st[0], st[1], status,
                                           1.0 if inside else 0.0, i[0], j[0], min(max(a[0], 0.0), 1.0),
                                           min(max(b[0], 0.0), 1.0)]])


def complete(patch: Patch, p, st, F: float, status: float) -> np.ndarray:
    """Reference of ``_complete``: an interior minimum st (F) inside the hull stands unless the hull
    boundary curve is nearer; outside the hull the answer is on that curve."""
    grid, plane, hull = patch.grid, patch.plane, patch.hull
    q = to_local(plane, p)
    st = np.asarray(st, dtype=float)
    if in_hull(hull, st, 1e-12)[0]:
        bs, bt, bF = boundary(grid, hull, q, F)
        if bF < F:
            return finish(grid, plane, np.array([bs, bt]), p, status, False)
        return finish(grid, plane, st, p, status, True)
    bs, bt, _ = boundary(grid, hull, q, np.inf)
    return finish(grid, plane, np.array([bs, bt]), p, status, False)


def warm(patch: Patch, p, hint, window: int, max_distance: float = 1e9) -> np.ndarray:
    """Reference of ``_warm``: the warm-started query from hint [i, j, a, b]. Returns the answer
    vector of ``finish`` (status STATUS_WARM) or only its status (STATUS_GLOBAL_NEEDED,
    STATUS_NOT_FINITE) in a vector of NaN. Newton runs over the window of (2 window + 1)^2 cells
    around the hint's cell; the answer needs the global search if the hint is invalid, if Newton
    stops on a window edge that is not the grid's edge, if the foot point left the hull and the
    hull point found is not a KKT point, or if ``certified`` cannot prove it global."""
    patch = named(patch)
    grid, plane, hull = patch.grid, patch.plane, patch.hull
    out = np.full(OUT_SIZE, np.nan)
    p = np.asarray(p, dtype=float)
    for p_r, o_r in zip(p, plane.origin):  # coordinate by coordinate, as the kernel: the first fault decides
        if not np.isfinite(p_r):
            out[OUT_STATUS] = STATUS_NOT_FINITE
            return out
        if abs(p_r - o_r) > max_distance:  # refused (ValueError) by the global search
            out[OUT_STATUS] = STATUS_GLOBAL_NEEDED
            return out
    out[OUT_STATUS] = STATUS_GLOBAL_NEEDED
    n_cells = np.array(grid.A.shape[:2])
    hint = np.asarray(hint, dtype=float)
    if not np.all(np.isfinite(hint)):
        return out
    ij, ab = hint[:2], hint[2:]
    if np.any(ij != np.floor(ij)) or np.any(ij < 0) or np.any(ij >= n_cells) or np.any((ab < 0) | (ab > 1)):
        return out
    q = to_local(plane, p)
    origin, step = np.array([grid.s0, grid.t0]), np.array([grid.ds, grid.dt])
    ij = ij.astype(int)
    first, last = np.maximum(ij - window, 0), np.minimum(ij + window + 1, n_cells)
    lo, hi = origin + first * step, origin + last * step
    st0 = origin + (ij + ab) * step
    s, t, F = newton(grid, q, st0, Box(lo[0], hi[0], lo[1], hi[1]))
    st = np.array([s, t])
    at_edge = np.any((first > 0) & (st <= lo + 1e-12) | (last < n_cells) & (st >= hi - 1e-12))
    if in_hull(hull, st, 1e-12)[0]:
        if at_edge:
            return out
        answer = complete(patch, p, st, F, STATUS_WARM)
    else:
        if at_edge and not in_hull(hull, st0, 1e-9)[0]:
            return out
        bs, bt, _ = boundary(grid, hull, q, np.inf)
        if not kkt(grid, hull, q, np.array([bs, bt])):
            return out
        answer = finish(grid, plane, np.array([bs, bt]), p, STATUS_WARM, False)
    if not certified(grid, patch.bounds, q, answer[OUT_DISTANCE]):
        return out
    return answer


def cold(patch: Patch, p, starts) -> np.ndarray:
    """Reference of ``_cold``: the global query: Newton over the whole grid from every start (the
    k nearest candidates), the best minimum inside the hull completed by ``complete``; if none is
    inside, the hull boundary curve (status STATUS_COLD)."""
    patch = named(patch)
    grid = patch.grid
    q = to_local(patch.plane, p)
    whole = Box(grid.s0, grid.s0 + grid.A.shape[0] * grid.ds, grid.t0, grid.t0 + grid.A.shape[1] * grid.dt)
    best, outside = None, np.zeros(2)
    for st0 in np.asarray(starts, dtype=float):
        s, t, F = newton(grid, q, st0, whole)
        if in_hull(patch.hull, [s, t], 1e-12)[0]:
            if best is None or F < best[2]:
                best = (s, t, F)
        else:
            outside = np.array([s, t])
    if best is not None:
        return complete(patch, p, best[:2], best[2], STATUS_COLD)
    return complete(patch, p, outside, np.inf, STATUS_COLD)


def named(patch) -> Patch:
    """Reference of ``_named``: the Patch of a Patch or of its plain form."""
    grid, plane, hull, bounds = patch
    return Patch(Grid(*grid), Plane(*plane), Hull(*hull), bounds)


# kernel name -> its reference (tested equal in tests/test_surface_kernels.py)
KERNEL_REFERENCES = {
    "_eval": evaluate, "_eval_batch": evaluate_batch, "_cell_bounds": cell_bounds, "_cost": cost,
    "_in_hull": in_hull, "_to_local": to_local, "_certified": certified, "_newton": newton,
    "_boundary": boundary, "_kkt": kkt, "_finish": finish, "_complete": complete, "_warm": warm,
    "_cold": cold, "_named": named,
}


def depth_below(surface, P) -> np.ndarray:
    """Reference of ``vf_drake.surface.height.depth_below_kernel`` from the surface's public methods
    and shapely: the plane coordinates (``to_plane``), the hull test (``contains``), the nearest
    point of the hull's edge (shapely's project/interpolate on the hull ring ``hull_uv``) and the
    grid spline's height there (``evaluate_unchecked``)."""
    from shapely.geometry import LinearRing, Point

    P = np.asarray(P, dtype=float).reshape(-1, 3)
    local = surface.to_plane(P)
    st = local[:, :2].copy()
    ring = LinearRing(surface.hull_uv)
    for i in np.nonzero(~np.atleast_1d(surface.contains(P)))[0]:
        q = ring.interpolate(ring.project(Point(st[i])))
        st[i] = (q.x, q.y)
    heights = surface.to_plane(surface.evaluate_unchecked(st))[:, 2]
    return heights - local[:, 2]

