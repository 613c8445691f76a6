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
    assert len(kernels) == 15 and kernels - set(ref.KERNEL_REFERENCES) == set()


def test_named_structures(surface):
    """The entry kernels take a Patch or its plain form (the fast one from Python) alike."""
    patch = surface.patch
    assert K._named(K.plain(patch)) == ref.named(K.plain(patch)) == patch  # namedtuple equality by fields
    assert isinstance(K._named(K.plain(patch)), K.Patch) and isinstance(K._named(patch).grid, K.Grid)
    p = surface.nodes[3, 4] + 0.01 * surface.R_BP[:, 2]
    a, b = np.empty(16), np.empty(16)
    K._warm(patch, p, np.array([3.0, 4.0, 0.5, 0.5]), 1, a)
    K._warm(K.plain(patch), p, np.array([3.0, 4.0, 0.5, 0.5]), 1, b)
    assert a[K.OUT_STATUS] == K.STATUS_WARM and np.array_equal(a, b)


def test_evaluation_and_bounds(surface):
    grid = surface.patch.grid
    rng = np.random.default_rng(0)
    lo, hi = surface.grid_s[[0, -1]], surface.grid_t[[0, -1]]
    st = np.column_stack([rng.uniform(lo[0] - 0.01, lo[1] + 0.01, 400), rng.uniform(hi[0] - 0.01, hi[1] + 0.01, 400)])
    e_ref = ref.evaluate(grid, st)
    buf = np.empty(6)
    for k in range(0, 400, 7):
        K._eval(grid, st[k, 0], st[k, 1], buf)
        assert np.allclose(buf, e_ref[k], rtol=1e-10, atol=1e-12)
    for deriv in (False, True):
        assert np.allclose(K._eval_batch(grid, st, deriv), ref.evaluate_batch(grid, st, deriv), rtol=1e-10, atol=1e-13)
    mask = np.zeros(grid.A.shape[:2], bool)
    mask[::3, ::4] = True
    cb, cr = K._cell_bounds(grid, mask), ref.cell_bounds(grid, mask)
    assert np.allclose(cb[mask], cr[mask], rtol=1e-9, atol=1e-12) and np.array_equal(cb[~mask], cr[~mask])
    p = surface.origin + [0.01, -0.02, 0.03]
    q = ref.to_local(surface.patch.plane, p)
    assert isinstance(K._to_local(surface.patch.plane, p), K.Local) and np.allclose(K._to_local(surface.patch.plane, p), q)
    costs = ref.cost(grid, q, st[:20])
    for k in range(20):
        assert K._cost(grid, q, st[k, 0], st[k, 1], buf) == pytest.approx(costs[k], rel=1e-10, abs=1e-16)
    hull = surface.patch.hull
    inside = ref.in_hull(hull, st, 1e-9)
    assert inside.any() and not inside.all()
    assert [K._in_hull(hull, s, t, 1e-9) for s, t in st] == list(inside)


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
    z = ref.evaluate(surface.patch.grid, st)[0, 0]
    q = K.Local(st[0], st[1], z + h)
    return q, surface.origin + surface.R_BP @ np.array(q)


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
    grid, hull, bounds = surface.patch.grid, surface.patch.hull, surface.patch.bounds
    q, _ = _query(surface, u, v, h)
    st0 = np.array(_query(surface, u0, v0, 0.0)[0][:2])
    buf = np.empty(6)
    n = np.array(grid.A.shape[:2])
    origin, step = np.array([grid.s0, grid.t0]), np.array([grid.ds, grid.dt])
    cell = np.floor((st0 - origin) / step)
    for lo_ij, hi_ij in (((0, 0), n), (np.clip(cell - window, 0, n), np.clip(cell + window + 1, 0, n))):
        lo, hi = origin + np.asarray(lo_ij) * step, origin + np.asarray(hi_ij) * step
        box = K.Box(lo[0], hi[0], lo[1], hi[1])
        x0 = np.clip(st0, lo, hi)
        s, t, F, _ = K._newton(grid, q, *x0, box, buf)
        sr, tr, Fr = ref.newton(grid, q, x0, box)
        assert np.allclose([s, t], [sr, tr], rtol=0, atol=1e-7) and F == pytest.approx(Fr, rel=1e-9, abs=1e-15)
    for best in (np.inf, F):
        bs, bt, bF = K._boundary(grid, hull, q, best, buf)
        rs, rt, rF = ref.boundary(grid, hull, q, best)
        assert bF == rF == np.inf or (np.allclose([bs, bt], [rs, rt], atol=1e-7) and bF == pytest.approx(rF, rel=1e-9))
    bs, bt, _ = K._boundary(grid, hull, q, np.inf, buf)
    assert K._kkt(grid, hull, q, bs, bt, buf) == ref.kkt(grid, hull, q, np.array([bs, bt]))
    for d in (0.0, 0.003, abs(h), 0.05, 0.3):
        assert K._certified(grid, bounds, q, d) == ref.certified(grid, bounds, q, d)


@settings(max_examples=30, deadline=None)
@given(u=_S, v=_S, h=_H, u0=_S, v0=_S, a=st_.floats(-0.2, 1.2), window=st_.integers(0, 3))
def test_warm_cold_complete_finish(surface, u, v, h, u0, v0, a, window):
    patch = surface.patch
    grid = patch.grid
    fast = K.plain(patch)
    q, p = _query(surface, u, v, h)
    n = np.array(grid.A.shape[:2])
    st = np.array(_query(surface, u0, v0, 0.0)[0][:2])
    ij = np.floor((st - [grid.s0, grid.t0]) / [grid.ds, grid.dt])
    out = np.empty(16)
    for hint in (np.array([*ij, a, 1.0 - a]), np.array([*ij, 0.5, 0.5]), np.array([*(n - 1), 1.0, 1.0]),
                 np.array([0.0, 0.0, 0.0, 0.0])):
        K._warm(fast, p, hint, window, out)
        _same(out, ref.warm(patch, p, hint, window))
    _, idx = surface._tree.query(p, k=surface.k_starts)
    starts = surface._starts_uv[idx]
    K._cold(fast, p, starts, out)
    _same(out, ref.cold(patch, p, starts))
    buf = np.empty(6)
    F = float(ref.cost(grid, q, st)[0])
    K._complete(patch, p, q, *st, F, 2.0, out, buf)
    _same(out, ref.complete(patch, p, st, F, 2.0))
    for inside in (True, False):
        K._finish(grid, patch.plane, *st, p, 0.0, inside, out, buf)
        _same(out, ref.finish(grid, patch.plane, st, p, 0.0, inside))


def test_search_edge_cases(surface):
    patch = surface.patch
    fast = K.plain(patch)
    grid, hull, R, o = patch.grid, patch.hull, surface.R_BP, surface.origin
    out = np.empty(16)
    corner = surface._from_local([surface.hull_uv[0, 0], surface.hull_uv[0, 1], 0.0])
    points = [surface.nodes[3, 4], corner, corner + 0.2 * R[:, 2], o + 10.0 * R[:, 0], o - 0.3 * R[:, 2],
              np.array([np.nan, 0.0, 0.0]), np.array([np.inf, np.nan, 0.0]), o + [2e9, np.nan, 0.0]]
    hints = [np.array([3.0, 4.0, 0.0, 0.0]), np.array([3.5, 4.0, 0.5, 0.5]), np.array([-1.0, 0.0, 0.5, 0.5]),
             np.array([0.0, 0.0, 1.5, 0.5]), np.array([np.nan, 0.0, 0.0, 0.0]), np.array([1e3, 0.0, 0.0, 0.0])]
    for p in points:
        for hint in hints:
            for window in (0, 2):
                K._warm(fast, p, hint, window, out)
                _same(out, ref.warm(patch, p, hint, window))
        if np.all(np.isfinite(p)):
            for starts in (surface._starts_uv[:1], surface._starts_uv[::7], np.array([[grid.s0, grid.t0]])):
                K._cold(fast, p, starts, out)
                _same(out, ref.cold(patch, p, starts))
    # on a vertex of the hull two edges are active: the KKT test of the cone of both normals
    buf = np.empty(6)
    for v in hull.vertices:
        for lift in (-0.05, 0.0, 0.05):
            for push in (0.0, 0.01, -0.01):
                q = K.Local(v[0] + push, v[1] - push, lift)
                assert K._kkt(grid, hull, q, *v, buf) == ref.kkt(grid, hull, q, v)
