"""The compiled kernels of vf_drake.surface.kernels against their plain-numpy reference versions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st_

from vf_drake.surface import kernels as K
from vf_drake.surface import reconstruct, sample_patch
from vf_drake.surface import reference as ref

@pytest.fixture(scope="module")
def surface():
    return reconstruct(sample_patch(n=20, seed=3))


def test_every_kernel_has_a_reference():
    kernels = {n for n, o in vars(K).items() if getattr(o, "py_func", None) and o.py_func.__module__ == K.__name__}
    assert len(kernels) == 14 and kernels - set(ref.KERNEL_REFERENCES) == set()


def test_evaluation_and_bounds(surface):
    A, g = surface._A, surface._g
    rng = np.random.default_rng(0)
    lo, hi = surface.grid_s[[0, -1]], surface.grid_t[[0, -1]]
    st = np.column_stack([rng.uniform(lo[0] - 0.01, lo[1] + 0.01, 400), rng.uniform(hi[0] - 0.01, hi[1] + 0.01, 400)])
    e_ref = ref.evaluate(A, g, st)
    buf = np.empty(6)
    for k in range(0, 400, 7):
        K._eval(A, g, st[k, 0], st[k, 1], buf)
        assert np.allclose(buf, e_ref[k], rtol=1e-10, atol=1e-12)
    for deriv in (False, True):
        assert np.allclose(K._eval_batch(A, g, st, deriv), ref.evaluate_batch(A, g, st, deriv), rtol=1e-10, atol=1e-13)
    mask = np.zeros(A.shape[:2], bool)
    mask[::3, ::4] = True
    cb, cr = K._cell_bounds(A, g, mask), ref.cell_bounds(A, g, mask)
    assert np.allclose(cb[mask], cr[mask], rtol=1e-9, atol=1e-12) and np.array_equal(cb[~mask], cr[~mask])
    p = surface.origin + [0.01, -0.02, 0.03]
    pl = ref.to_local(surface.R_BP, surface.origin, p)
    assert np.allclose(K._to_local(surface.R_BP, surface.origin, p), pl)
    costs = ref.cost(A, g, pl, st[:20])
    for k in range(20):
        assert K._cost(A, g, *pl, st[k, 0], st[k, 1], buf) == pytest.approx(costs[k], rel=1e-10, abs=1e-16)
    inside = ref.in_hull(surface._hn, surface._hc, st, 1e-9)
    assert inside.any() and not inside.all()
    assert [K._in_hull(surface._hn, surface._hc, s, t, 1e-9) for s, t in st] == list(inside)


# -- the closest-point search ---------------------------------------------------------------------
# Query points drawn in the plane frame: (s, t) over the grid and a little beyond, h from under the
# surface to well above it (beyond the certified range of the warm search).
# Off the grid's edges by 1e-9 of its span: a point within rounding of an edge (u = -3.7e-12 was
# drawn) lies in either of two cells, and both answers are right, so the twins may differ there.
_S = st_.floats(-0.15, 1.15).filter(lambda x: min(abs(x), abs(x - 1.0)) > 1e-9)
_H = st_.floats(-0.04, 0.12)


def _query(surface, u, v, h):
    lo = np.array([surface.grid_s[0], surface.grid_t[0]])
    hi = np.array([surface.grid_s[-1], surface.grid_t[-1]])
    st = lo + np.array([u, v]) * (hi - lo)
    z = ref.evaluate(surface._A, surface._g, st)[0, 0]
    p_local = np.array([st[0], st[1], z + h])
    return p_local, surface.origin + surface.R_BP @ p_local


def _same(out, expected):
    """Equal answers: status, inside flag and distances to rounding; the point where it is found
    to 1e-7 m (a minimum of F is flat: rounding moves it by ~sqrt(eps) while F agrees to eps)."""
    assert out[K.OUT_STATUS] == expected[K.OUT_STATUS]
    if expected[K.OUT_STATUS] in (K.STATUS_WARM, K.STATUS_COLD):
        assert np.allclose(out[6:8], expected[6:8], rtol=1e-10, atol=1e-13) and out[11] == expected[11]
        assert np.allclose(out[:6], expected[:6], atol=1e-7) and np.allclose(out[8:10], expected[8:10], atol=1e-7)
        assert np.allclose(out[14:], expected[14:], atol=1e-4)  # cell coordinates: (1e-7 m) / step


@settings(max_examples=40, deadline=None)
@given(u=_S, v=_S, h=_H, u0=_S, v0=_S, window=st_.integers(1, 3))
def test_newton_boundary_kkt_certified(surface, u, v, h, u0, v0, window):
    A, g = surface._A, surface._g
    p_local, _ = _query(surface, u, v, h)
    st0, _ = _query(surface, u0, v0, 0.0)
    buf = np.empty(6)
    n = np.array(A.shape[:2])
    for lo_ij, hi_ij in (((0, 0), n), (np.clip(np.floor((st0[:2] - g[:2]) / g[2:]) - window, 0, n),
                                       np.clip(np.floor((st0[:2] - g[:2]) / g[2:]) + window + 1, 0, n))):
        lo, hi = g[:2] + np.asarray(lo_ij) * g[2:], g[:2] + np.asarray(hi_ij) * g[2:]
        x0 = np.clip(st0[:2], lo, hi)
        s, t, F, _ = K._newton(A, g, *p_local, *x0, lo[0], hi[0], lo[1], hi[1], buf)
        sr, tr, Fr = ref.newton(A, g, p_local, x0, lo, hi)
        assert np.allclose([s, t], [sr, tr], rtol=0, atol=1e-7) and F == pytest.approx(Fr, rel=1e-9, abs=1e-15)
    for best in (np.inf, F):
        bs, bt, bF = K._boundary(A, g, surface._hv, *p_local, best, buf)
        rs, rt, rF = ref.boundary(A, g, surface._hv, p_local, best)
        assert bF == rF == np.inf or (np.allclose([bs, bt], [rs, rt], atol=1e-7) and bF == pytest.approx(rF, rel=1e-9))
    bs, bt, _ = K._boundary(A, g, surface._hv, *p_local, np.inf, buf)
    assert K._kkt(A, g, surface._hn, surface._hc, *p_local, bs, bt, buf) == ref.kkt(
        A, g, surface._hn, surface._hc, p_local, np.array([bs, bt]))
    for d in (0.0, 0.003, abs(h), 0.05, 0.3):
        assert K._certified(surface._conv, g, *p_local, d) == ref.certified(surface._conv, g, p_local, d)


@settings(max_examples=30, deadline=None)
@given(u=_S, v=_S, h=_H, u0=_S, v0=_S, a=st_.floats(-0.2, 1.2), window=st_.integers(0, 3))
def test_warm_cold_complete_finish(surface, u, v, h, u0, v0, a, window):
    A, g, R, o = surface._A, surface._g, surface.R_BP, surface.origin
    hull = (surface._hv, surface._hn, surface._hc)
    p_local, p = _query(surface, u, v, h)
    n = np.array(A.shape[:2])
    ij = np.floor((_query(surface, u0, v0, 0.0)[0][:2] - g[:2]) / g[2:])
    out = np.empty(16)
    for hint in (np.array([*ij, a, 1.0 - a]), np.array([*ij, 0.5, 0.5]), np.array([*(n - 1), 1.0, 1.0]),
                 np.array([0.0, 0.0, 0.0, 0.0])):
        K._warm(A, g, R, o, *hull, surface._conv, p, hint, window, out)
        _same(out, ref.warm(A, g, R, o, *hull, surface._conv, p, hint, window))
    _, idx = surface._tree.query(p, k=surface.k_starts)
    starts = surface._starts_uv[idx]
    K._cold(A, g, R, o, *hull, p, starts, out)
    _same(out, ref.cold(A, g, R, o, *hull, p, starts))
    buf = np.empty(6)
    st = _query(surface, u0, v0, 0.0)[0][:2]
    F = float(ref.cost(A, g, p_local, st)[0])
    K._complete(A, g, R, o, *hull, p, *p_local, *st, F, 2.0, out, buf)
    _same(out, ref.complete(A, g, R, o, *hull, p, st, F, 2.0))
    for inside in (True, False):
        K._finish(A, g, R, o, *st, p, 0.0, inside, out, buf)
        _same(out, ref.finish(A, g, R, o, st, p, 0.0, inside))


def test_search_edge_cases(surface):
    A, g, R, o = surface._A, surface._g, surface.R_BP, surface.origin
    hull = (surface._hv, surface._hn, surface._hc)
    out = np.empty(16)
    corner = surface._from_local([surface.hull_uv[0, 0], surface.hull_uv[0, 1], 0.0])
    points = [surface.nodes[3, 4], corner, corner + 0.2 * R[:, 2], o + 10.0 * R[:, 0], o - 0.3 * R[:, 2],
              np.array([np.nan, 0.0, 0.0]), np.array([np.inf, np.nan, 0.0]), o + [2e9, np.nan, 0.0]]
    hints = [np.array([3.0, 4.0, 0.0, 0.0]), np.array([3.5, 4.0, 0.5, 0.5]), np.array([-1.0, 0.0, 0.5, 0.5]),
             np.array([0.0, 0.0, 1.5, 0.5]), np.array([np.nan, 0.0, 0.0, 0.0]), np.array([1e3, 0.0, 0.0, 0.0])]
    for p in points:
        for hint in hints:
            for window in (0, 2):
                K._warm(A, g, R, o, *hull, surface._conv, p, hint, window, out)
                _same(out, ref.warm(A, g, R, o, *hull, surface._conv, p, hint, window))
        if np.all(np.isfinite(p)):
            for starts in (surface._starts_uv[:1], surface._starts_uv[::7], g[None, :2]):  # g[:2]: a grid corner
                K._cold(A, g, R, o, *hull, p, starts, out)
                _same(out, ref.cold(A, g, R, o, *hull, p, starts))
    # on a vertex of the hull two edges are active: the KKT test of the cone of both normals
    buf = np.empty(6)
    for k in range(len(surface._hv)):
        v = surface._hv[k]
        for lift in (-0.05, 0.0, 0.05):
            for push in (0.0, 0.01, -0.01):
                pl = np.array([v[0] + push, v[1] - push, lift])
                assert K._kkt(A, g, surface._hn, surface._hc, *pl, *v, buf) == ref.kkt(
                    A, g, surface._hn, surface._hc, pl, v)
