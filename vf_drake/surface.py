"""Target-anatomy surface: eABOS reconstruction and warm-started closest point (paper Sec. II-D).

The virtual fixture of eq (9) needs, at the haptic rate, the point of the target anatomy closest
to the instrument tip. The anatomy is known from a few unordered control points (the paper used
33) and is reconstructed once, before the task, with the eABOS method of Lopez, Kwok, Payne et al.
(ICRA 2013), which builds on ABOS gridding (Approximation Based On Smoothing, M. Dressler, "Art of
Surface Interpolation", ch. 2).

Reconstruction (`reconstruct`, numpy/scipy only):

1. Reference plane P: the least-squares plane of the points (SVD of the centred points). Its frame
   has origin at the centroid, axes u, v in the plane (principal directions) and normal n = u x v,
   oriented toward +z of B (up, away from the patient). Heights h are measured along n.
2. ABOS gridding of the heights over a regular (s, t) grid of that plane that covers the convex
   hull of the points plus a margin: nearest-point fill of the residuals (matrix NB of the nearest
   point of every node), tensioning (membrane relaxation of the nodes that hold no point),
   smoothing (a linear smoothing filter whose radius shrinks from `smoothing` times the data's
   largest gap K to half of it over the first iterations), and residual iterations until every
   control point is met within `precision`.

What the "e" (extended) adds, as implemented here:

- the reference plane (plain ABOS grids z = f(x, y) in the data's own frame; here the patch may
  have any orientation in B, and the grid struct lives in the fitted plane);
- the convex hull of the points in that plane bounds the surface: queries are clipped to it, and
  a closest point never leaves it (outside the hull it lies on the boundary curve);
- a C1 evaluation of the grid: the tensor-product cubic spline through the nodes (C2 in fact),
  stored per cell as bicubic Hermite patches (node values and spline slopes shared by adjacent
  cells, hence C1 by construction), instead of ABOS's C0 bilinear patches; the residual
  iterations are measured on that C1 surface, so `precision` holds for the surface actually used;
- the smoothing radius keeps a floor (half its initial value) through the residual iterations, so
  late corrections do not raise bull's-eyes of curvature at the points: the surface is smoother
  (curvature close to the sampled shape's) and the warm search can be certified farther out;
- node normals, and a closest-point search that exploits "grid neighbours are surface neighbours":
  warm-started from the previous answer it looks only at a window of cells around it.

These are our reading of the method from the paper's Sec. II-D (reasons (i)-(iii) and the hull
rejection) and of ABOS; the ICRA 2013 text itself was not at hand.

Closest point (`Surface.closest_point`): the exact minimiser of |p - S(s, t)| over the hull, by a
Newton iteration on the bicubic patches (numba kernel: hot path of the 1 kHz haptic loop), from
the hint (warm) or from the k nearest grid nodes of a k-d tree (cold), then the hull boundary
curve if the foot point is outside the hull or the boundary may be nearer. The warm search keeps
to a window of (2 window + 1)^2 cells around the hint and hands over to the global search when
it ends on the window's edge, when its answer on the hull boundary fails the constrained
optimality (KKT) test, when the hint is invalid, and when its answer cannot be certified
global: any closer surface point projects into the disc of radius d (the distance found) around
the tip's projection, and if F = |p - S|^2 is convex there (|height offset| times the surface's
curvature below 0.9, from a sparse table of per-cell bounds) a local minimum is the global one.
For the default patch that holds up to 9-11 cm from the surface (over 2 d_F), so
warm and cold answers agree; a rough surface (e.g. the Clough-Tocher one, whose curvature is
concentrated at thin hull triangles) falls back to the global search more often.

Signed distance: positive on the side of the surface normal (the normal points toward +z of B,
up, away from the patient, for a patch seen from above), negative under the surface.

The hint (`ClosestPoint.hint`) is a float64 array of 4 entries [i, j, a, b]: the grid cell (i, j)
of the previous closest point and its patch parameters (a, b) in [0, 1]^2. It fits a Drake
discrete state vector; `NO_HINT` ([-1, -1, 0, 0]) or any invalid value means "search globally".
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy.interpolate import CloughTocher2DInterpolator, CubicSpline
from scipy.spatial import ConvexHull, Delaunay, cKDTree

__all__ = [
    "NO_HINT",
    "ClosestPoint",
    "Surface",
    "patch_height",
    "reconstruct",
    "sample_patch",
]

NO_HINT = np.array([-1.0, -1.0, 0.0, 0.0])
"""The hint of a first call: forces the global (k-d tree) search."""

MIN_POINTS = 6


# ---------------------------------------------------------------------------------------------
# Default control points: a smooth curved patch at kidney height below a trocar.


def patch_height(xy, size: float = 0.15, relief: float = 0.015) -> np.ndarray:
    """Height [m] of the default test patch at offsets `xy` (..., 2) [m] from its centre.

    A shallow bowl with a saddle component and a gentle bump: about `relief` metres of relief
    over a patch `size` metres across.
    """
    xy = np.asarray(xy, dtype=float)
    r = 0.5 * size
    x, y = xy[..., 0] / r, xy[..., 1] / r
    return relief * (
        0.55 * (x * x + y * y)
        + 0.25 * (x * x - y * y)
        + 0.15 * np.exp(-4.0 * ((x - 0.3) ** 2 + (y + 0.2) ** 2))
        + 0.1 * x
    )


def sample_patch(
    n: int = 33,
    seed: int = 0,
    center=(0.55, 0.0, 0.20),
    size: float = 0.15,
    relief: float = 0.015,
    noise: float = 0.0,
) -> np.ndarray:
    """`n` unordered control points (n, 3) in B [m] on the default curved patch.

    The points are spread over a disc of diameter `size` centred at `center` (a few of them on its
    rim so the hull is large), with a minimum spacing, and shuffled. `noise` adds Gaussian noise of
    that standard deviation [m] to the heights.
    """
    if n < MIN_POINTS:
        raise ValueError(f"sample_patch: need n >= {MIN_POINTS}, got {n}")
    rng = np.random.default_rng(seed)
    center = np.asarray(center, dtype=float).reshape(3)
    r = 0.5 * size
    n_rim = max(4, n // 4)
    ang = np.sort(rng.uniform(0, 2 * np.pi, n_rim)) + rng.uniform(0, 2 * np.pi)
    pts = [np.column_stack([r * np.cos(ang), r * np.sin(ang)])]
    spacing = 0.6 * r * np.sqrt(np.pi / n)
    inner = []
    while len(inner) < n - n_rim:
        q = rng.uniform(-r, r, 2)
        if q @ q > (0.92 * r) ** 2:
            continue
        cand = np.vstack([pts[0]] + ([np.array(inner)] if inner else []))
        if np.min(np.linalg.norm(cand - q, axis=1)) < spacing:
            spacing *= 0.995  # relax slowly if the disc is crowded
            continue
        inner.append(q)
    xy = np.vstack([pts[0], np.array(inner)])
    z = patch_height(xy, size, relief)
    if noise > 0:
        z = z + rng.normal(0.0, noise, z.shape)
    p = np.column_stack([xy, z]) + center
    return p[rng.permutation(n)]


# ---------------------------------------------------------------------------------------------
# Numba kernels: the hot path of the 1 kHz haptic loop (numpy's per-call overhead of ~1-2 us per
# operation would make a Newton iteration on bicubic patches take far more than 20 us).


@numba.njit(cache=True, fastmath=False)
def _eval(A, g, s, t, out):
    """Height and its derivatives at (s, t): out = [z, zs, zt, zss, zst, ztt]; returns cell."""
    nu1 = A.shape[0]
    nv1 = A.shape[1]
    x = (s - g[0]) / g[2]
    y = (t - g[1]) / g[3]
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
    ih = 1.0 / g[2]
    ik = 1.0 / g[3]
    out[0] = z
    out[1] = za * ih
    out[2] = zb * ik
    out[3] = zaa * ih * ih
    out[4] = zab * ih * ik
    out[5] = zbb * ik * ik
    return i, j


@numba.njit(cache=True)
def _eval_batch(A, g, st, deriv):
    n = st.shape[0]
    res = np.empty((n, 3 if deriv else 1))
    buf = np.empty(6)
    for k in range(n):
        _eval(A, g, st[k, 0], st[k, 1], buf)
        res[k, 0] = buf[0]
        if deriv:
            res[k, 1] = buf[1]
            res[k, 2] = buf[2]
    return res


@numba.njit(cache=True)
def _cell_bounds(A, g, cells):
    """Per cell meeting the hull (mask `cells`): [zmin, zmax, Hmax], the height range and an
    upper bound of the spectral norm of the height Hessian (5x5 samples a cell, 10 % margin);
    [inf, -inf, 0] for the other cells."""
    buf = np.empty(6)
    out = np.empty((A.shape[0], A.shape[1], 3))
    for i in range(A.shape[0]):
        for j in range(A.shape[1]):
            hmax = 0.0
            zmin = np.inf
            zmax = -np.inf
            if cells[i, j]:
                for a in range(5):
                    for b in range(5):
                        s = g[0] + (i + 0.25 * a) * g[2]
                        t = g[1] + (j + 0.25 * b) * g[3]
                        _eval(A, g, s, t, buf)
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
def _certified(tab, g, ps, pt, ph, d):
    """Whether the answer at distance d is certainly the global one.

    Any closer surface point projects into the disc of radius d around (ps, pt). If
    F = |p - S|^2 is convex over that disc (inside the hull), the local minimum found (or the
    KKT point on the boundary) is the global minimum; F's Hessian is 2 (I + grad z grad z^T +
    (z - h_p) Hess z), positive definite where |z - h_p| * |Hess z| < 1. The height range and
    curvature over the square around the disc come from a sparse table of per-cell bounds.
    """
    n1 = tab.shape[1]
    n2 = tab.shape[2]
    i0 = min(max(int(np.floor((ps - d - g[0]) / g[2])), 0), n1 - 1)
    i1 = min(max(int(np.floor((ps + d - g[0]) / g[2])), 0), n1 - 1)
    j0 = min(max(int(np.floor((pt - d - g[1]) / g[3])), 0), n2 - 1)
    j1 = min(max(int(np.floor((pt + d - g[1]) / g[3])), 0), n2 - 1)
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
            zmin = min(zmin, tab[L, ii, jj, 0])
            zmax = max(zmax, tab[L, ii, jj, 1])
            H = max(H, tab[L, ii, jj, 2])
            if jj >= j1 - step + 1:
                break
            bj += step
        if ii >= i1 - step + 1:
            break
        bi += step
    if zmin > zmax:
        return True
    return max(abs(ph - zmin), abs(ph - zmax)) * H < 0.9


@numba.njit(cache=True)
def _cost(A, g, ps, pt, ph, s, t, buf):
    _eval(A, g, s, t, buf)
    ds = s - ps
    dt = t - pt
    dh = buf[0] - ph
    return ds * ds + dt * dt + dh * dh


@numba.njit(cache=True)
def _newton(A, g, ps, pt, ph, s, t, lo_s, hi_s, lo_t, hi_t, buf):
    """Minimise F = |p - S(s,t)|^2 over the box [lo_s, hi_s] x [lo_t, hi_t] (projected Newton).

    Returns (s, t, F, iterations). Newton with a Gauss-Newton fallback where the Hessian is not
    positive definite, and a backtracking line search on the projected step.
    """
    F = _cost(A, g, ps, pt, ph, s, t, buf)
    it = 0
    for it in range(40):
        ds = s - ps
        dt = t - pt
        dh = buf[0] - ph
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
            nF = _cost(A, g, ps, pt, ph, ns, nt, buf)
            if nF <= F:
                improved = True
                break
            lam *= 0.5
        moved = abs(ns - s) + abs(nt - t)
        if not improved:
            _cost(A, g, ps, pt, ph, s, t, buf)  # restore buf at the current point
            break
        s = ns
        t = nt
        F = nF
        if moved < 1e-13:
            break
    return s, t, F, it


@numba.njit(cache=True)
def _in_hull(hn, hc, s, t, tol):
    for k in range(hn.shape[0]):
        if hn[k, 0] * s + hn[k, 1] * t - hc[k] > tol:
            return False
    return True


@numba.njit(cache=True)
def _boundary(A, g, hv, ps, pt, ph, best_F, buf):
    """Closest point on the hull boundary curve S(edge) with F below best_F; (s, t, F) or F=inf."""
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
        tau = ((ps - vs) * es + (pt - vt) * et) / L2
        tau = min(max(tau, 0.0), 1.0)
        # lower bound: the in-plane distance to the straight edge
        qs = vs + tau * es - ps
        qt = vt + tau * et - pt
        lb = qs * qs + qt * qt
        if lb >= best_F or lb >= bF:
            continue
        F = _cost(A, g, ps, pt, ph, vs + tau * es, vt + tau * et, buf)
        for _ in range(30):
            s = vs + tau * es
            t = vt + tau * et
            dh = buf[0] - ph
            zs = buf[1]
            zt = buf[2]
            d1 = (s - ps) * es + (t - pt) * et + dh * (zs * es + zt * et)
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
                nF = _cost(A, g, ps, pt, ph, vs + ntau * es, vt + ntau * et, buf)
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
def _finish(A, g, R, o, s, t, p, status, inside, out, buf):
    """Fill out = [point(3), normal(3), distance, signed, s, t, status, inside, hint(4)] (B)."""
    _eval(A, g, s, t, buf)
    z = buf[0]
    nl0 = -buf[1]
    nl1 = -buf[2]
    nn = np.sqrt(nl0 * nl0 + nl1 * nl1 + 1.0)
    nl0 /= nn
    nl1 /= nn
    nl2 = 1.0 / nn
    d2 = 0.0
    dot = 0.0
    for r in range(3):
        q = o[r] + R[r, 0] * s + R[r, 1] * t + R[r, 2] * z
        nr = R[r, 0] * nl0 + R[r, 1] * nl1 + R[r, 2] * nl2
        out[r] = q
        out[3 + r] = nr
        d = p[r] - q
        d2 += d * d
        dot += d * nr
    dist = np.sqrt(d2)
    out[6] = dist
    out[7] = dist if dot >= 0.0 else -dist
    out[8] = s
    out[9] = t
    out[10] = status
    out[11] = 1.0 if inside else 0.0
    # the hint [i, j, a, b] of this answer
    nu1 = A.shape[0]
    nv1 = A.shape[1]
    x = (s - g[0]) / g[2]
    y = (t - g[1]) / g[3]
    i = min(max(int(np.floor(x)), 0), nu1 - 1)
    j = min(max(int(np.floor(y)), 0), nv1 - 1)
    out[12] = i
    out[13] = j
    out[14] = min(max(x - i, 0.0), 1.0)
    out[15] = min(max(y - j, 0.0), 1.0)


@numba.njit(cache=True)
def _to_local(R, o, p):
    ps = 0.0
    pt = 0.0
    ph = 0.0
    for r in range(3):
        d = p[r] - o[r]
        ps += R[r, 0] * d
        pt += R[r, 1] * d
        ph += R[r, 2] * d
    return ps, pt, ph


@numba.njit(cache=True)
def _complete(A, g, R, o, hv, hn, hc, p, ps, pt, ph, s, t, F, status, out, buf):
    """Given an interior Newton result (s, t, F), apply the hull and fill out."""
    tol = 1e-12
    if _in_hull(hn, hc, s, t, tol):
        bs, bt, bF = _boundary(A, g, hv, ps, pt, ph, F, buf)
        if bF < F:
            _finish(A, g, R, o, bs, bt, p, status, False, out, buf)
        else:
            _finish(A, g, R, o, s, t, p, status, True, out, buf)
    else:
        bs, bt, bF = _boundary(A, g, hv, ps, pt, ph, np.inf, buf)
        _finish(A, g, R, o, bs, bt, p, status, False, out, buf)


@numba.njit(cache=True)
def _warm(A, g, R, o, hv, hn, hc, conv, p, hint, window, out):
    """Warm-started query. out[10] (status): 0 done locally, 1 needs the global search.

    The local answer is kept only when `_certified` proves it global (conv: the sparse table of
    per-cell height and curvature bounds)."""
    buf = np.empty(6)
    for r in range(3):
        if not np.isfinite(p[r]):
            out[10] = -1.0
            return
    nu1 = A.shape[0]
    nv1 = A.shape[1]
    hi = hint[0]
    hj = hint[1]
    ha = hint[2]
    hb = hint[3]
    if not (np.isfinite(hi) and np.isfinite(hj) and np.isfinite(ha) and np.isfinite(hb)):
        out[10] = 1.0
        return
    i = int(hi)
    j = int(hj)
    if i != hi or j != hj or i < 0 or j < 0 or i >= nu1 or j >= nv1:
        out[10] = 1.0
        return
    if ha < 0.0 or ha > 1.0 or hb < 0.0 or hb > 1.0:
        out[10] = 1.0
        return
    ps, pt, ph = _to_local(R, o, p)
    s = g[0] + (i + ha) * g[2]
    t = g[1] + (j + hb) * g[3]
    s0 = s
    t0 = t
    i0 = max(i - window, 0)
    i1 = min(i + window + 1, nu1)
    j0 = max(j - window, 0)
    j1 = min(j + window + 1, nv1)
    lo_s = g[0] + i0 * g[2]
    hi_s = g[0] + i1 * g[2]
    lo_t = g[1] + j0 * g[3]
    hi_t = g[1] + j1 * g[3]
    s, t, F, _ = _newton(A, g, ps, pt, ph, s, t, lo_s, hi_s, lo_t, hi_t, buf)
    # Ending on an edge of the window that is not the grid's edge: the answer may lie beyond it.
    eps = 1e-12
    at_edge = (
        (i0 > 0 and s <= lo_s + eps)
        or (i1 < nu1 and s >= hi_s - eps)
        or (j0 > 0 and t <= lo_t + eps)
        or (j1 < nv1 and t >= hi_t - eps)
    )
    if _in_hull(hn, hc, s, t, 1e-12):
        if at_edge:
            out[10] = 1.0
            return
        _complete(A, g, R, o, hv, hn, hc, p, ps, pt, ph, s, t, F, 0.0, out, buf)
        if not _certified(conv, g, ps, pt, ph, out[6]):
            out[10] = 1.0
        return
    # The descent left the hull: the answer is on the hull boundary if it satisfies there the
    # optimality (KKT) conditions of the constrained problem; otherwise search globally.
    if at_edge and not _in_hull(hn, hc, s0, t0, 1e-9):
        out[10] = 1.0
        return
    bs, bt, bF = _boundary(A, g, hv, ps, pt, ph, np.inf, buf)
    if not _kkt(A, g, hn, hc, ps, pt, ph, bs, bt, buf):
        out[10] = 1.0
        return
    _finish(A, g, R, o, bs, bt, p, 0.0, False, out, buf)
    if not _certified(conv, g, ps, pt, ph, out[6]):
        out[10] = 1.0


@numba.njit(cache=True)
def _kkt(A, g, hn, hc, ps, pt, ph, s, t, buf):
    """Whether the boundary point (s, t) is a KKT point of min F over the hull: -grad F lies in
    the cone of the outward normals of the active edges (one edge, or two at a vertex)."""
    _eval(A, g, s, t, buf)
    dh = buf[0] - ph
    Gs = (s - ps) + dh * buf[1]
    Gt = (t - pt) + dh * buf[2]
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
def _cold(A, g, R, o, hv, hn, hc, p, starts, out):
    """Global query from several (s, t) starts (the k nearest grid nodes)."""
    buf = np.empty(6)
    ps, pt, ph = _to_local(R, o, p)
    nu1 = A.shape[0]
    nv1 = A.shape[1]
    lo_s = g[0]
    hi_s = g[0] + nu1 * g[2]
    lo_t = g[1]
    hi_t = g[1] + nv1 * g[3]
    bs = 0.0
    bt = 0.0
    bF = np.inf
    found = False
    os_ = 0.0
    ot = 0.0
    for k in range(starts.shape[0]):
        s, t, F, _ = _newton(
            A, g, ps, pt, ph, starts[k, 0], starts[k, 1], lo_s, hi_s, lo_t, hi_t, buf
        )
        if _in_hull(hn, hc, s, t, 1e-12):
            if F < bF:
                bF = F
                bs = s
                bt = t
                found = True
        else:
            os_ = s
            ot = t
    if found:
        _complete(A, g, R, o, hv, hn, hc, p, ps, pt, ph, bs, bt, bF, 2.0, out, buf)
    else:
        _complete(A, g, R, o, hv, hn, hc, p, ps, pt, ph, os_, ot, np.inf, 2.0, out, buf)


# ---------------------------------------------------------------------------------------------


@dataclass(slots=True)
class ClosestPoint:
    """Closest point on the surface to a query point p (all in B, metres).

    point: (3,) closest point; distance: |p - point| >= 0; signed_distance: +distance on the side
    of the normal (up), -distance under the surface; normal: (3,) unit surface normal at point
    (toward +z of B); inside: True when the closest point is inside the hull (the foot of the
    perpendicular from p), False when it lies on the hull boundary (p beyond the patch);
    hint: (4,) [i, j, a, b] for the next call; uv: (2,) plane coordinates (s, t) of point;
    global_search: True when the k-d tree search was used (first call, invalid hint, or the local
    search ended on its window's edge).
    """

    point: np.ndarray
    distance: float
    signed_distance: float
    normal: np.ndarray
    inside: bool
    hint: np.ndarray
    uv: np.ndarray
    global_search: bool


class Surface:
    """A reconstructed C1 surface stored as a 2D grid struct over its reference plane.

    Attributes (all in B, metres, unless said otherwise):
      control_points (N, 3); method ("eabos" or "clough_tocher");
      origin (3,), R_BP (3, 3) (columns u, v, n), X_BP (4, 4): the reference-plane frame P;
      grid_s (nu,), grid_t (nv,): node coordinates in the plane; heights (nu, nv) along n;
      nodes (nu, nv, 3) and normals (nu, nv, 3): grid nodes and unit normals in B;
      node_inside (nu, nv) bool: nodes inside the hull;
      hull_uv (M, 2) and hull_B (M, 3): hull polygon (counter-clockwise) in the plane and in B;
      residuals (N,): control-point heights minus surface heights;
      interpolant: for method "clough_tocher", scipy's CloughTocher2DInterpolator of the heights
        over plane coordinates (the grid struct holds its samples at the nodes, evaluated with
        the same C1 bicubic spline as eABOS so that both share the closest-point search); None
        for eABOS.
    """

    def __init__(self, points, origin, R_BP, grid_s, grid_t, heights, method, window, k_starts):
        self.control_points = points
        self.method = method
        self.origin = origin
        self.R_BP = R_BP
        X = np.eye(4)
        X[:3, :3] = R_BP
        X[:3, 3] = origin
        self.X_BP = X
        self.grid_s = grid_s
        self.grid_t = grid_t
        self.heights = heights
        self.step = (float(grid_s[1] - grid_s[0]), float(grid_t[1] - grid_t[0]))
        self._g = np.array([grid_s[0], grid_t[0], self.step[0], self.step[1]])
        self._A = _bicubic_coefficients(grid_s, grid_t, heights)
        local = self._to_local(points)
        self.hull_uv = _hull_polygon(local[:, :2])
        self._hv = np.ascontiguousarray(self.hull_uv)
        e = np.roll(self._hv, -1, axis=0) - self._hv
        nrm = np.column_stack([e[:, 1], -e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None]
        self._hn = np.ascontiguousarray(nrm)
        self._hc = np.einsum("ij,ij->i", nrm, self._hv)
        self.hull_B = self._from_local(
            np.column_stack([self.hull_uv, np.zeros(len(self.hull_uv))])
        )
        S, T = np.meshgrid(grid_s, grid_t, indexing="ij")
        cc = np.column_stack([(S[:-1, :-1] + 0.5 * self.step[0]).ravel(),
                              (T[:-1, :-1] + 0.5 * self.step[1]).ravel()])
        cells = self._inside_uv(cc, 0.75 * max(self.step)).reshape(S[:-1, :-1].shape)
        self._cell_bounds = _cell_bounds(self._A, self._g, cells)
        self._conv = _sparse_table(self._cell_bounds)
        self.window = int(window)
        self.k_starts = int(k_starts)
        st = np.column_stack([S.ravel(), T.ravel()])
        zd = self._eval(st, deriv=True)
        self.nodes = self._from_local(np.column_stack([st, zd[:, 0]])).reshape(S.shape + (3,))
        nl = np.column_stack([-zd[:, 1], -zd[:, 2], np.ones(len(st))])
        nl /= np.linalg.norm(nl, axis=1)[:, None]
        self.normals = (nl @ R_BP.T).reshape(S.shape + (3,))
        self.node_inside = self._inside_uv(st, 1e-12).reshape(S.shape)
        self.residuals = local[:, 2] - self._eval(local[:, :2])[:, 0]
        # k-d tree of the start candidates of the global search: nodes within one cell of the
        # hull, and samples of the hull boundary curve (every cell length).
        near = self._inside_uv(st, 1.5 * max(self.step))
        bnd = _sample_polygon(self.hull_uv, min(self.step))
        cand = np.vstack([st[near], bnd])
        self._starts_uv = cand
        self._starts_B = self._from_local(np.column_stack([cand, self._eval(cand)[:, 0]]))
        self._tree = cKDTree(self._starts_B)
        self._out = np.empty(16)  # result buffer of the kernels (copied into each ClosestPoint)
        # Compile (or load from numba's cache) the query kernels now, not in the haptic loop.
        cp = self.closest_point(self._starts_B[0] + 0.01 * R_BP[:, 2])
        self.closest_point(cp.point + 0.01 * R_BP[:, 2], cp.hint)

    # -- geometry helpers ------------------------------------------------------------------
    def _to_local(self, p):
        return (np.asarray(p, float) - self.origin) @ self.R_BP

    def _from_local(self, q):
        return np.asarray(q, float) @ self.R_BP.T + self.origin

    def _eval(self, st, deriv=False):
        st = np.ascontiguousarray(np.asarray(st, float).reshape(-1, 2))
        return _eval_batch(self._A, self._g, st, deriv)

    def _inside_uv(self, st, tol=1e-12):
        st = np.asarray(st, float).reshape(-1, 2)
        return np.all(st @ self._hn.T - self._hc <= tol, axis=1)

    # -- public API --------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """Grid size (nu, nv)."""
        return self.heights.shape

    def evaluate(self, uv) -> np.ndarray:
        """Surface points (n, 3) in B at plane coordinates uv (n, 2) inside the hull.

        Raises ValueError for coordinates outside the hull (the surface ends at the hull)."""
        uv = _as_array(uv, 2, "uv")
        if not np.all(self._inside_uv(uv, 1e-9)):
            raise ValueError("evaluate: plane coordinates outside the convex hull of the points")
        return self._from_local(np.column_stack([uv, self._eval(uv)[:, 0]]))

    def height(self, uv) -> np.ndarray:
        """Heights (n,) along the plane normal at plane coordinates uv (n, 2); NaN outside hull."""
        uv = _as_array(uv, 2, "uv")
        h = self._eval(uv)[:, 0]
        h[~self._inside_uv(uv, 1e-9)] = np.nan
        return h

    def gradient(self, uv) -> np.ndarray:
        """Height slopes (n, 2) [dh/ds, dh/dt] at plane coordinates uv (n, 2) (no hull check)."""
        uv = _as_array(uv, 2, "uv")
        return self._eval(uv, deriv=True)[:, 1:]

    def to_plane(self, p) -> np.ndarray:
        """Coordinates (n, 3) [s, t, h] of points p (n, 3) in the reference-plane frame P."""
        return self._to_local(_as_array(p, 3, "p"))

    def contains(self, p) -> np.ndarray | bool:
        """Whether the projections of p (3,) or (n, 3) on the reference plane lie in the hull."""
        arr = np.asarray(p, float)
        q = self._to_local(_as_array(p, 3, "p"))
        inside = self._inside_uv(q[:, :2])
        return bool(inside[0]) if arr.ndim == 1 else inside

    def mesh(self, boundary_step: float | None = None):
        """Triangle mesh of the part inside the hull: (vertices (n, 3), faces (m, 3)) in B.

        Vertices are the grid nodes inside the hull plus samples of the hull boundary; faces are
        counter-clockwise seen from the normal side (their normals point up)."""
        uv, faces, _ = self._mesh_uv(boundary_step)
        return self.evaluate_unchecked(uv), faces

    def evaluate_unchecked(self, uv) -> np.ndarray:
        """Points (n, 3) in B of the grid spline at uv (n, 2), also outside the hull (where the
        grid continues the surface; for drawing and tests, not part of the surface)."""
        uv = np.asarray(uv, float).reshape(-1, 2)
        return self._from_local(np.column_stack([uv, self._eval(uv)[:, 0]]))

    def _mesh_uv(self, boundary_step=None):
        h = min(self.step) if boundary_step is None else float(boundary_step)
        S, T = np.meshgrid(self.grid_s, self.grid_t, indexing="ij")
        st = np.column_stack([S.ravel(), T.ravel()])
        keep = self._inside_uv(st, -0.3 * h)
        bnd = _sample_polygon(self.hull_uv, h)
        uv = np.vstack([bnd, st[keep]])
        tri = Delaunay(uv).simplices
        a, b, c = uv[tri[:, 0]], uv[tri[:, 1]], uv[tri[:, 2]]
        area = 0.5 * ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
        tri = np.where((area < 0)[:, None], tri[:, [0, 2, 1]], tri)
        tri = tri[np.abs(area) > 1e-14 * h * h]
        return uv, tri, len(bnd)

    def closest_point(self, p, hint=None) -> ClosestPoint:
        """Exact closest point of the C1 surface (inside the hull) to p (3,) in B.

        With a valid `hint` (the previous answer's `cp.hint`, a (4,) float array [i, j, a, b])
        only a window of (2 * window + 1)^2 cells around the previous closest point is searched;
        the global search (k-d tree over the nodes, Newton from the k nearest) runs at the first
        call (hint None or NO_HINT), for an invalid hint, when the local search ends on its
        window's edge, and when its answer cannot be certified global (see the module
        docstring). Raises ValueError for p not a finite 3-vector.
        """
        p = np.asarray(p, dtype=float)
        if p.shape != (3,):
            p = _as_point(p)
        out, glob = self.closest_point_raw(p, hint)
        return self._result(out, glob)

    # Layout of closest_point_raw's buffer (the fields of ClosestPoint).
    RAW_POINT, RAW_NORMAL, RAW_DISTANCE, RAW_SIGNED_DISTANCE = slice(0, 3), slice(3, 6), 6, 7
    RAW_UV, RAW_INSIDE, RAW_HINT = slice(8, 10), 11, slice(12, 16)

    def closest_point_raw(self, p, hint=None):
        """`closest_point` for a float (3,) array p, as (buffer, global_search): the answer in the
        surface's own buffer (overwritten by the next query; fields at the RAW_* indices) instead
        of a ClosestPoint (the haptic-rate block's path). Raises ValueError for p not finite."""
        out = self._out
        glob = True
        if hint is not None:
            h = np.asarray(hint, dtype=float)
            if h.shape != (4,):
                h = NO_HINT
            _warm(self._A, self._g, self.R_BP, self.origin, self._hv, self._hn, self._hc,
                  self._conv, p, h, self.window, out)
            st = out[10]
            if st < 0:
                raise ValueError(f"closest_point: p must be finite, got {p}")
            glob = bool(st != 0.0)
        if glob:
            if not np.all(np.isfinite(p)):
                raise ValueError(f"closest_point: p must be finite, got {p}")
            _, idx = self._tree.query(p, k=self.k_starts)
            starts = self._starts_uv[np.atleast_1d(idx)]
            _cold(self._A, self._g, self.R_BP, self.origin, self._hv, self._hn, self._hc,
                  p, starts, out)
        return out, glob

    def _result(self, out, glob):
        return ClosestPoint(
            out[self.RAW_POINT].copy(),
            float(out[self.RAW_DISTANCE]),
            float(out[self.RAW_SIGNED_DISTANCE]),
            out[self.RAW_NORMAL].copy(),
            bool(out[self.RAW_INSIDE] != 0.0),
            out[self.RAW_HINT].copy(),
            out[self.RAW_UV].copy(),
            glob,
        )

    def signed_distance(self, p, hint=None) -> float:
        """Signed distance [m] of p to the surface: > 0 on the normal side (up), < 0 below."""
        return self.closest_point(p, hint).signed_distance

    def boundary_curve(self, step: float | None = None) -> np.ndarray:
        """Points (n, 3) in B of the surface's boundary curve (the hull lifted onto it), closed."""
        h = min(self.step) if step is None else float(step)
        uv = _sample_polygon(self.hull_uv, h)
        uv = np.vstack([uv, uv[:1]])
        return self.evaluate_unchecked(uv)

    def __repr__(self) -> str:
        return (
            f"Surface(method={self.method!r}, points={len(self.control_points)}, "
            f"grid={self.shape}, step={self.step[0] * 1e3:.2f}x{self.step[1] * 1e3:.2f} mm, "
            f"max residual={np.max(np.abs(self.residuals)) * 1e3:.3f} mm)"
        )


# ---------------------------------------------------------------------------------------------
# Reconstruction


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


# ---------------------------------------------------------------------------------------------
# Input validation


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
