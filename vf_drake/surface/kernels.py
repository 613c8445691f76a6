"""Compiled (numba) kernels of the surface: bicubic evaluation and the closest-point search.

Every kernel has a plain-numpy reference version in ``vf_drake.surface.reference`` (tested equal
in tests/test_surface_kernels.py). See ``vf_drake.surface`` for the method.

They take named structures (numba compiles a NamedTuple of arrays and scalars to a struct):
``Grid`` (the grid spline: patch coefficients, first node and steps), ``Plane`` (the
reference-plane frame P in B), ``Hull`` (the hull polygon in the plane), ``Patch`` (all a query
needs: those three and the sparse table of per-cell bounds), ``Local`` (a query point in the
plane frame) and ``Box`` (the bounds of a Newton search). The entry kernels ``_warm`` and
``_cold`` also take a Patch in its plain form (``plain``): numba's dispatcher fingerprints a
plain tuple in C but a namedtuple in Python (about 2 us a call, half of a warm query).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

MAX_QUERY_DISTANCE = 1e9
"""[m] A query farther than this from the surface's plane origin (per coordinate) is refused with
ValueError: its squared distances would overflow float64 in the search."""

# The answer buffer of the search kernels (``Surface.closest_point_raw``): point (3), normal (3),
# distance, signed distance, s, t, status, inside, hint (4).
OUT_POINT, OUT_NORMAL, OUT_DISTANCE, OUT_SIGNED_DISTANCE = slice(0, 3), slice(3, 6), 6, 7
OUT_UV, OUT_STATUS, OUT_INSIDE, OUT_HINT = slice(8, 10), 10, 11, slice(12, 16)
OUT_SIZE = 16
# Its status: answered by the warm search, the global search is needed, answered by the global
# (cold) search, the query point is not finite.
STATUS_WARM, STATUS_GLOBAL_NEEDED, STATUS_COLD, STATUS_NOT_FINITE = 0.0, 1.0, 2.0, -1.0


class Grid(NamedTuple):
    """The C1 grid spline over the reference plane: in cell (i, j), with cell coordinates
    a = (s - s0) / ds - i and b = (t - t0) / dt - j in [0, 1], the height along the plane
    normal is z(s, t) = sum_kl A[i, j, k, l] a^k b^l [m]."""

    A: np.ndarray  # (nu - 1, nv - 1, 4, 4) patch coefficients
    s0: float  # the first node (s0, t0) [m]
    t0: float
    ds: float  # the node spacing along s and t [m]
    dt: float


class Plane(NamedTuple):
    """The reference-plane frame P in B: a point p_B = origin + R_BP (s, t, h)."""

    R_BP: np.ndarray  # (3, 3), columns u, v, n
    origin: np.ndarray  # (3,) [m]


class Hull(NamedTuple):
    """The convex hull of the control points in the plane (the surface ends at it)."""

    vertices: np.ndarray  # (M, 2) counter-clockwise [m]
    normals: np.ndarray  # (M, 2) unit outward normals of the edges vertices[k] -> vertices[k + 1]
    offsets: np.ndarray  # (M,): inside where normals[k] . (s, t) <= offsets[k]


class Patch(NamedTuple):
    """All a closest-point query needs."""

    grid: Grid
    plane: Plane
    hull: Hull
    bounds: np.ndarray  # the sparse table of per-cell [zmin, zmax, Hmax] (``_sparse_table``)


class Local(NamedTuple):
    """A query point in the plane frame P [m]."""

    s: float
    t: float
    h: float


class Box(NamedTuple):
    """The bounds [lo_s, hi_s] x [lo_t, hi_t] of a Newton search in the plane [m]."""

    lo_s: float
    hi_s: float
    lo_t: float
    hi_t: float


def plain(structure):
    """A named structure (Patch, HeightField, ...) as nested plain tuples, the fast form of the
    entry kernels' argument (see the module docstring); the kernels rebuild the named one."""
    if isinstance(structure, tuple):
        return tuple(plain(part) for part in structure)
    return structure


@numba.njit(cache=True)
def _named(patch):
    """The Patch of a Patch or of its plain form (``plain``)."""
    grid, plane, hull, bounds = patch
    return Patch(Grid(*grid), Plane(*plane), Hull(*hull), bounds)


# ---------------------------------------------------------------------------------------------
# Numba kernels: the hot path of the 1 kHz haptic loop (numpy's per-call overhead of ~1-2 us per
# operation would make a Newton iteration on bicubic patches take far more than 20 us).


@numba.njit(cache=True, fastmath=False)
def _eval(grid, s, t, out):
    """Height and its derivatives at (s, t): out = [z, zs, zt, zss, zst, ztt]; returns cell."""
    A = grid.A
    nu1 = A.shape[0]
    nv1 = A.shape[1]
    x = (s - grid.s0) / grid.ds
    y = (t - grid.t0) / grid.dt
    i = int(np.floor(x))
    j = int(np.floor(y))
    if i < 0:
        i = 0
    elif i > nu1 - 1:
        i = nu1 - 1
    if j < 0:
        j = 0
    elif j > nv1 - 1:
        j = nv1 - 1
    a = x - i
    b = y - j
    c = A[i, j]
    # r_k(b) = sum_l c[k, l] b^l and its derivatives, k = 0..3 (power of a)
    r0 = c[0, 0] + b * (c[0, 1] + b * (c[0, 2] + b * c[0, 3]))
    r1 = c[1, 0] + b * (c[1, 1] + b * (c[1, 2] + b * c[1, 3]))
    r2 = c[2, 0] + b * (c[2, 1] + b * (c[2, 2] + b * c[2, 3]))
    r3 = c[3, 0] + b * (c[3, 1] + b * (c[3, 2] + b * c[3, 3]))
    d0 = c[0, 1] + b * (2.0 * c[0, 2] + 3.0 * b * c[0, 3])
    d1 = c[1, 1] + b * (2.0 * c[1, 2] + 3.0 * b * c[1, 3])
    d2 = c[2, 1] + b * (2.0 * c[2, 2] + 3.0 * b * c[2, 3])
    d3 = c[3, 1] + b * (2.0 * c[3, 2] + 3.0 * b * c[3, 3])
    e0 = 2.0 * c[0, 2] + 6.0 * b * c[0, 3]
    e1 = 2.0 * c[1, 2] + 6.0 * b * c[1, 3]
    e2 = 2.0 * c[2, 2] + 6.0 * b * c[2, 3]
    e3 = 2.0 * c[3, 2] + 6.0 * b * c[3, 3]
    z = r0 + a * (r1 + a * (r2 + a * r3))
    za = r1 + a * (2.0 * r2 + 3.0 * a * r3)
    zaa = 2.0 * r2 + 6.0 * a * r3
    zb = d0 + a * (d1 + a * (d2 + a * d3))
    zab = d1 + a * (2.0 * d2 + 3.0 * a * d3)
    zbb = e0 + a * (e1 + a * (e2 + a * e3))
    ih = 1.0 / grid.ds
    ik = 1.0 / grid.dt
    out[0] = z
    out[1] = za * ih
    out[2] = zb * ik
    out[3] = zaa * ih * ih
    out[4] = zab * ih * ik
    out[5] = zbb * ik * ik
    return i, j


@numba.njit(cache=True)
def _eval_batch(grid, st, deriv):
    n = st.shape[0]
    res = np.empty((n, 3 if deriv else 1))
    buf = np.empty(6)
    for k in range(n):
        _eval(grid, st[k, 0], st[k, 1], buf)
        res[k, 0] = buf[0]
        if deriv:
            res[k, 1] = buf[1]
            res[k, 2] = buf[2]
    return res


@numba.njit(cache=True)
def _cell_bounds(grid, cells):
    """Per cell meeting the hull (mask `cells`): [zmin, zmax, Hmax], the height range and an
    upper bound of the spectral norm of the height Hessian (5x5 samples a cell, 10 % margin);
    [inf, -inf, 0] for the other cells."""
    buf = np.empty(6)
    A = grid.A
    out = np.empty((A.shape[0], A.shape[1], 3))
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            hmax = 0.0
            zmin = np.inf
            zmax = -np.inf
            if cells[i, j]:
                for a in range(5):
                    for b in range(5):
                        s = grid.s0 + (i + 0.25 * a) * grid.ds
                        t = grid.t0 + (j + 0.25 * b) * grid.dt
                        _eval(grid, s, t, buf)
                        m = 0.5 * (buf[3] + buf[5])
                        r = np.sqrt(0.25 * (buf[3] - buf[5]) ** 2 + buf[4] ** 2)
                        hmax = max(hmax, abs(m) + r)
                        zmin = min(zmin, buf[0])
                        zmax = max(zmax, buf[0])
            out[i, j, 0] = zmin
            out[i, j, 1] = zmax
            out[i, j, 2] = 1.1 * hmax
    return out


def _sparse_table(cb):
    """tab[L, i, j] = [min zmin, max zmax, max H] over cells [i, i + 2^L) x [j, j + 2^L)."""
    n1, n2 = cb.shape[:2]
    levels = [cb]
    L = 1
    while (1 << L) <= max(n1, n2):
        prev = levels[-1]
        h = 1 << (L - 1)
        ii = np.minimum(np.arange(n1) + h, n1 - 1)
        jj = np.minimum(np.arange(n2) + h, n2 - 1)
        quads = (prev, prev[ii], prev[:, jj], prev[ii][:, jj])
        nxt = np.empty_like(prev)
        nxt[..., 0] = np.minimum.reduce([q[..., 0] for q in quads])
        nxt[..., 1] = np.maximum.reduce([q[..., 1] for q in quads])
        nxt[..., 2] = np.maximum.reduce([q[..., 2] for q in quads])
        levels.append(nxt)
        L += 1
    return np.ascontiguousarray(np.stack(levels))


@numba.njit(cache=True)
def _certified(grid, bounds, q, d):
    """Whether the answer at distance d from the query point q (Local) is certainly the global one.

    Any closer surface point projects into the disc of radius d around (q.s, q.t). If
    F = |p - S|^2 is convex over that disc (inside the hull), the local minimum found (or the
    KKT point on the boundary) is the global minimum; F's Hessian is 2 (I + grad z grad z^T +
    (z - h_p) Hess z), positive definite where |z - h_p| * |Hess z| < 1. The height range and
    curvature over the square around the disc come from the sparse table `bounds` of per-cell
    bounds.
    """
    n1 = bounds.shape[1]
    n2 = bounds.shape[2]
    i0 = min(max(int(np.floor((q.s - d - grid.s0) / grid.ds)), 0), n1 - 1)
    i1 = min(max(int(np.floor((q.s + d - grid.s0) / grid.ds)), 0), n1 - 1)
    j0 = min(max(int(np.floor((q.t - d - grid.t0) / grid.dt)), 0), n2 - 1)
    j1 = min(max(int(np.floor((q.t + d - grid.t0) / grid.dt)), 0), n2 - 1)
    w = min(i1 - i0 + 1, j1 - j0 + 1)
    L = 0
    while (2 << L) <= w:
        L += 1
    step = 1 << L
    zmin = np.inf
    zmax = -np.inf
    H = 0.0
    bi = i0
    while True:
        ii = min(bi, i1 - step + 1)
        bj = j0
        while True:
            jj = min(bj, j1 - step + 1)
            zmin = min(zmin, bounds[L, ii, jj, 0])
            zmax = max(zmax, bounds[L, ii, jj, 1])
            H = max(H, bounds[L, ii, jj, 2])
            if jj >= j1 - step + 1:
                break
            bj += step
        if ii >= i1 - step + 1:
            break
        bi += step
    if zmin > zmax:
        return True
    return max(abs(q.h - zmin), abs(q.h - zmax)) * H < 0.9


@numba.njit(cache=True)
def _cost(grid, q, s, t, buf):
    """F = |p - S(s, t)|^2 for the query point q (Local); buf gets the height's derivatives."""
    _eval(grid, s, t, buf)
    ds = s - q.s
    dt = t - q.t
    dh = buf[0] - q.h
    return ds * ds + dt * dt + dh * dh


@numba.njit(cache=True)
def _newton(grid, q, s, t, box, buf):
    """Minimise F = |p - S(s,t)|^2 over the box (projected Newton) from (s, t).

    Returns (s, t, F, iterations). Newton with a Gauss-Newton fallback where the Hessian is not
    positive definite, and a backtracking line search on the projected step.
    """
    lo_s, hi_s, lo_t, hi_t = box
    F = _cost(grid, q, s, t, buf)
    it = 0
    for it in range(40):
        ds = s - q.s
        dt = t - q.t
        dh = buf[0] - q.h
        zs = buf[1]
        zt = buf[2]
        gs = ds + dh * zs
        gt = dt + dh * zt
        h00 = 1.0 + zs * zs + dh * buf[3]
        h01 = zs * zt + dh * buf[4]
        h11 = 1.0 + zt * zt + dh * buf[5]
        det = h00 * h11 - h01 * h01
        if h00 <= 1e-3 or det <= 1e-6:
            h00 = 1.0 + zs * zs
            h01 = zs * zt
            h11 = 1.0 + zt * zt
            det = h00 * h11 - h01 * h01
        step_s = -(h11 * gs - h01 * gt) / det
        step_t = -(h00 * gt - h01 * gs) / det
        # Active-set projection: drop the component that pushes into an active box face.
        if (s <= lo_s and step_s < 0.0) or (s >= hi_s and step_s > 0.0):
            step_s = 0.0
            step_t = -gt / h11
        if (t <= lo_t and step_t < 0.0) or (t >= hi_t and step_t > 0.0):
            step_t = 0.0
            if not ((s <= lo_s and gs > 0.0) or (s >= hi_s and gs < 0.0)):
                step_s = -gs / h00
            else:
                step_s = 0.0
        lam = 1.0
        improved = False
        ns = s
        nt = t
        nF = F
        for _ in range(30):
            ns = min(max(s + lam * step_s, lo_s), hi_s)
            nt = min(max(t + lam * step_t, lo_t), hi_t)
            nF = _cost(grid, q, ns, nt, buf)
            if nF <= F:
                improved = True
                break
            lam *= 0.5
        moved = abs(ns - s) + abs(nt - t)
        if not improved:
            _cost(grid, q, s, t, buf)  # restore buf at the current point
            break
        s = ns
        t = nt
        F = nF
        if moved < 1e-13:
            break
    return s, t, F, it


@numba.njit(cache=True)
def _in_hull(hull, s, t, tol):
    """Whether the plane point (s, t) is within tol of the hull."""
    hn = hull.normals
    hc = hull.offsets
    for k in range(hn.shape[0]):
        if hn[k, 0] * s + hn[k, 1] * t - hc[k] > tol:
            return False
    return True


@numba.njit(cache=True)
def _boundary(grid, hull, q, best_F, buf):
    """Closest point on the hull boundary curve S(edge) with F below best_F; (s, t, F) or F=inf."""
    hv = hull.vertices
    m = hv.shape[0]
    bs = 0.0
    bt = 0.0
    bF = np.inf
    for k in range(m):
        vs = hv[k, 0]
        vt = hv[k, 1]
        es = hv[(k + 1) % m, 0] - vs
        et = hv[(k + 1) % m, 1] - vt
        L2 = es * es + et * et
        tau = ((q.s - vs) * es + (q.t - vt) * et) / L2
        tau = min(max(tau, 0.0), 1.0)
        # lower bound: the in-plane distance to the straight edge
        qs = vs + tau * es - q.s
        qt = vt + tau * et - q.t
        lb = qs * qs + qt * qt
        if lb >= best_F or lb >= bF:
            continue
        F = _cost(grid, q, vs + tau * es, vt + tau * et, buf)
        for _ in range(30):
            s = vs + tau * es
            t = vt + tau * et
            dh = buf[0] - q.h
            zs = buf[1]
            zt = buf[2]
            d1 = (s - q.s) * es + (t - q.t) * et + dh * (zs * es + zt * et)
            zd = zs * es + zt * et
            d2 = L2 + zd * zd + dh * (buf[3] * es * es + 2.0 * buf[4] * es * et + buf[5] * et * et)
            if d2 <= 1e-3 * L2:
                d2 = L2 + zd * zd
            step = -d1 / d2
            if (tau <= 0.0 and step < 0.0) or (tau >= 1.0 and step > 0.0):
                break
            lam = 1.0
            ok = False
            ntau = tau
            nF = F
            for _ in range(30):
                ntau = min(max(tau + lam * step, 0.0), 1.0)
                nF = _cost(grid, q, vs + ntau * es, vt + ntau * et, buf)
                if nF <= F:
                    ok = True
                    break
                lam *= 0.5
            if not ok:
                break
            moved = abs(ntau - tau) * np.sqrt(L2)
            tau = ntau
            F = nF
            if moved < 1e-13:
                break
        if F < bF:
            bF = F
            bs = vs + tau * es
            bt = vt + tau * et
    return bs, bt, bF


@numba.njit(cache=True)
def _finish(grid, plane, s, t, p, status, inside, out, buf):
    """Fill out = [point(3), normal(3), distance, signed, s, t, status, inside, hint(4)] (B) for
    the surface point at (s, t) and the query point p (3,) in B."""
    _eval(grid, s, t, buf)
    z = buf[0]
    nl0 = -buf[1]
    nl1 = -buf[2]
    nn = np.sqrt(nl0 * nl0 + nl1 * nl1 + 1.0)
    nl0 /= nn
    nl1 /= nn
    nl2 = 1.0 / nn
    R = plane.R_BP
    o = plane.origin
    d2 = 0.0
    dot = 0.0
    for r in range(3):
        pr = o[r] + R[r, 0] * s + R[r, 1] * t + R[r, 2] * z
        nr = R[r, 0] * nl0 + R[r, 1] * nl1 + R[r, 2] * nl2
        out[r] = pr
        out[3 + r] = nr
        d = p[r] - pr
        d2 += d * d
        dot += d * nr
    dist = np.sqrt(d2)
    out[OUT_DISTANCE] = dist
    out[OUT_SIGNED_DISTANCE] = dist if dot >= 0.0 else -dist
    out[8] = s
    out[9] = t
    out[OUT_STATUS] = status
    out[OUT_INSIDE] = 1.0 if inside else 0.0
    # the hint [i, j, a, b] of this answer
    A = grid.A
    x = (s - grid.s0) / grid.ds
    y = (t - grid.t0) / grid.dt
    i = min(max(int(np.floor(x)), 0), A.shape[0] - 1)
    j = min(max(int(np.floor(y)), 0), A.shape[1] - 1)
    out[12] = i
    out[13] = j
    out[14] = min(max(x - i, 0.0), 1.0)
    out[15] = min(max(y - j, 0.0), 1.0)


@numba.njit(cache=True)
def _to_local(plane, p):
    """The point p (3,) in B in the plane frame (Local)."""
    R = plane.R_BP
    o = plane.origin
    ps = 0.0
    pt = 0.0
    ph = 0.0
    for r in range(3):
        d = p[r] - o[r]
        ps += R[r, 0] * d
        pt += R[r, 1] * d
        ph += R[r, 2] * d
    return Local(ps, pt, ph)


@numba.njit(cache=True)
def _complete(patch, p, q, s, t, F, status, out, buf):
    """Given an interior Newton result (s, t, F) for the query point p (3,) in B (q in the plane
    frame), apply the hull and fill out."""
    grid, plane, hull = patch.grid, patch.plane, patch.hull
    if _in_hull(hull, s, t, 1e-12):
        bs, bt, bF = _boundary(grid, hull, q, F, buf)
        if bF < F:
            _finish(grid, plane, bs, bt, p, status, False, out, buf)
        else:
            _finish(grid, plane, s, t, p, status, True, out, buf)
    else:
        bs, bt, bF = _boundary(grid, hull, q, np.inf, buf)
        _finish(grid, plane, bs, bt, p, status, False, out, buf)


@numba.njit(cache=True)
def _warm(patch, p, hint, window, out):
    """Warm-started query of p (3,) in B from the hint [i, j, a, b], within `window` cells of it.
    out[OUT_STATUS]: STATUS_WARM done locally, STATUS_GLOBAL_NEEDED, or STATUS_NOT_FINITE (p not
    finite). `patch`: a Patch or its plain form.

    The local answer is kept only when `_certified` proves it global (from the patch's sparse
    table of per-cell height and curvature bounds)."""
    patch = _named(patch)
    grid, plane, hull = patch.grid, patch.plane, patch.hull
    buf = np.empty(6)
    o = plane.origin
    for r in range(3):
        if not np.isfinite(p[r]):
            out[OUT_STATUS] = STATUS_NOT_FINITE
            return
        if abs(p[r] - o[r]) > MAX_QUERY_DISTANCE:  # refused (ValueError) by the global search
            out[OUT_STATUS] = STATUS_GLOBAL_NEEDED
            return
    nu1 = grid.A.shape[0]
    nv1 = grid.A.shape[1]
    hi = hint[0]
    hj = hint[1]
    ha = hint[2]
    hb = hint[3]
    if not (np.isfinite(hi) and np.isfinite(hj) and np.isfinite(ha) and np.isfinite(hb)):
        out[OUT_STATUS] = STATUS_GLOBAL_NEEDED
        return
    i = int(hi)
    j = int(hj)
    if i != hi or j != hj or i < 0 or j < 0 or i >= nu1 or j >= nv1:
        out[OUT_STATUS] = STATUS_GLOBAL_NEEDED
        return
    if ha < 0.0 or ha > 1.0 or hb < 0.0 or hb > 1.0:
        out[OUT_STATUS] = STATUS_GLOBAL_NEEDED
        return
    q = _to_local(plane, p)
    s = grid.s0 + (i + ha) * grid.ds
    t = grid.t0 + (j + hb) * grid.dt
    s0 = s
    t0 = t
    i0 = max(i - window, 0)
    i1 = min(i + window + 1, nu1)
    j0 = max(j - window, 0)
    j1 = min(j + window + 1, nv1)
    box = Box(grid.s0 + i0 * grid.ds, grid.s0 + i1 * grid.ds, grid.t0 + j0 * grid.dt, grid.t0 + j1 * grid.dt)
    s, t, F, _ = _newton(grid, q, s, t, box, buf)
    # Ending on an edge of the window that is not the grid's edge: the answer may lie beyond it.
    eps = 1e-12
    at_edge = (
        (i0 > 0 and s <= box.lo_s + eps)
        or (i1 < nu1 and s >= box.hi_s - eps)
        or (j0 > 0 and t <= box.lo_t + eps)
        or (j1 < nv1 and t >= box.hi_t - eps)
    )
    if _in_hull(hull, s, t, 1e-12):
        if at_edge:
            out[OUT_STATUS] = STATUS_GLOBAL_NEEDED
            return
        _complete(patch, p, q, s, t, F, STATUS_WARM, out, buf)
        if not _certified(grid, patch.bounds, q, out[OUT_DISTANCE]):
            out[OUT_STATUS] = STATUS_GLOBAL_NEEDED
        return
    # The descent left the hull: the answer is on the hull boundary if it satisfies there the
    # optimality (KKT) conditions of the constrained problem; otherwise search globally.
    if at_edge and not _in_hull(hull, s0, t0, 1e-9):
        out[OUT_STATUS] = STATUS_GLOBAL_NEEDED
        return
    bs, bt, bF = _boundary(grid, hull, q, np.inf, buf)
    if not _kkt(grid, hull, q, bs, bt, buf):
        out[OUT_STATUS] = STATUS_GLOBAL_NEEDED
        return
    _finish(grid, plane, bs, bt, p, STATUS_WARM, False, out, buf)
    if not _certified(grid, patch.bounds, q, out[OUT_DISTANCE]):
        out[OUT_STATUS] = STATUS_GLOBAL_NEEDED


@numba.njit(cache=True)
def _kkt(grid, hull, q, s, t, buf):
    """Whether the boundary point (s, t) is a KKT point of min F over the hull for the query
    point q (Local): -grad F lies in the cone of the outward normals of the active edges (one
    edge, or two at a vertex)."""
    _eval(grid, s, t, buf)
    dh = buf[0] - q.h
    Gs = (s - q.s) + dh * buf[1]
    Gt = (t - q.t) + dh * buf[2]
    hn = hull.normals
    hc = hull.offsets
    k1 = -1
    k2 = -1
    for k in range(hn.shape[0]):
        if abs(hn[k, 0] * s + hn[k, 1] * t - hc[k]) <= 1e-10:
            if k1 < 0:
                k1 = k
            elif k2 < 0:
                k2 = k
    tol = 1e-12
    if k1 < 0:
        return False
    if k2 < 0:
        # -G = mu n + (tangential ~ 0, minimised along the edge): mu = -G.n >= 0
        return -(Gs * hn[k1, 0] + Gt * hn[k1, 1]) >= -tol
    # -G = mu1 n1 + mu2 n2 with mu1, mu2 >= 0
    a = hn[k1, 0]
    b = hn[k2, 0]
    c = hn[k1, 1]
    d = hn[k2, 1]
    det = a * d - b * c
    if abs(det) < 1e-14:
        return False
    mu1 = (-Gs * d + Gt * b) / det
    mu2 = (-Gt * a + Gs * c) / det
    return mu1 >= -tol and mu2 >= -tol


@numba.njit(cache=True)
def _cold(patch, p, starts, out):
    """Global query of p (3,) in B from several (s, t) starts (the k nearest grid nodes).
    `patch`: a Patch or its plain form."""
    patch = _named(patch)
    grid = patch.grid
    buf = np.empty(6)
    q = _to_local(patch.plane, p)
    box = Box(grid.s0, grid.s0 + grid.A.shape[0] * grid.ds, grid.t0, grid.t0 + grid.A.shape[1] * grid.dt)
    bs = 0.0
    bt = 0.0
    bF = np.inf
    found = False
    os_ = 0.0
    ot = 0.0
    for k in range(starts.shape[0]):
        s, t, F, _ = _newton(grid, q, starts[k, 0], starts[k, 1], box, buf)
        if _in_hull(patch.hull, s, t, 1e-12):
            if F < bF:
                bF = F
                bs = s
                bt = t
                found = True
        else:
            os_ = s
            ot = t
    if found:
        _complete(patch, p, q, bs, bt, bF, STATUS_COLD, out, buf)
    else:
        _complete(patch, p, q, os_, ot, np.inf, STATUS_COLD, out, buf)
