"""The compiled kernels of vf_drake.surface.kernels against their plain-numpy reference versions."""

from __future__ import annotations

import numpy as np
import pytest

from vf_drake.surface import kernels as K
from vf_drake.surface import reconstruct, sample_patch
from vf_drake.surface import reference as ref

# The closest-point search kernels: their reference is the dense sampling of the same surface in
# tests/test_surface.py (the exact closest point, warm against cold), not a one-to-one port yet.
SEARCH = {"_certified", "_newton", "_boundary", "_finish", "_complete", "_warm", "_kkt", "_cold"}


@pytest.fixture(scope="module")
def surface():
    return reconstruct(sample_patch(n=20, seed=3))


def test_every_kernel_has_a_reference_or_is_a_search_kernel():
    kernels = {n for n, o in vars(K).items() if getattr(o, "py_func", None) and o.py_func.__module__ == K.__name__}
    assert kernels - set(ref.KERNEL_REFERENCES) - SEARCH == set()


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
