"""Every compiled kernel of vf_drake.redundancy.kernels against its plain-numpy reference version
(vf_drake.redundancy.reference), on tip poses along trocar paths and near the singular zones."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vf_drake.kinematics import LwrKinematics
from vf_drake.redundancy import kernels as K
from vf_drake.redundancy import reference as ref
from vf_drake.redundancy.kernels import MAX_ROOTS, N_ZONES, ArcFlag, Margins

KIN = LwrKinematics()
RNG = np.random.default_rng(7)
MARGINS = Margins(0.1, 0.2, 0.3, KIN.d3 * 0.1, False)
ETAS = np.linspace(-math.pi, math.pi, 721)


def _cases():
    """(X, q_prev) pairs: random configurations of every branch, and some near q2 = 0 or q6 = 0."""
    out = []
    for _ in range(12):
        q = RNG.uniform(KIN.q_min * 0.9, KIN.q_max * 0.9)
        if abs(q[3]) < 0.3:
            q[3] = 0.8
        out.append(q)
    for j in (1, 5):
        for v in (0.05, -0.15, 0.25):
            q = np.array([0.3, 0.7, -0.4, 1.4, 0.5, -0.9, 0.2])
            q[j] = v
            out.append(q)
    return [(KIN.forward(q), q) for q in out]


CASES = _cases()


def _g(X, q):
    g = np.empty(K.G_SIZE)
    assert K._geometry(X, q, KIN._geom, KIN._ref, g) == 0
    return g


def test_every_kernel_has_a_reference():
    kernels = {name for name, obj in vars(K).items() if getattr(obj, "py_func", None) and obj.py_func.__module__ == K.__name__}
    missing = kernels - set(ref.KERNEL_REFERENCES) - NOT_YET
    assert not missing, f"kernels without a reference: {sorted(missing)}"


# The search kernels whose references are the resolver-level tests of tests/test_redundancy.py
# (dense scans of the admissible set, scipy's bounded search, Nelder-Mead), not a one-to-one port.
NOT_YET = {"_local_component", "_toward", "_resolve"}


@pytest.mark.parametrize("k", range(len(CASES)))
def test_geometry_joints_elbow(k):
    X, q = CASES[k]
    g = _g(X, q)
    status, b = ref.geometry(KIN, X, q)
    assert status == 0
    assert np.allclose(ref.branch_vector(b), g, atol=1e-12)
    assert np.allclose(ref.branch_vector(ref.branch_from_vector(g)), g)
    Q = np.empty((ETAS.size, 7))
    K._joints_many(g, ETAS, Q)
    assert np.allclose(ref.wrap(Q - ref.joints(b, ETAS)), 0.0, atol=1e-9)
    # the branch of q reproduces q at its own arm angle
    assert np.allclose(ref.wrap(ref.joints(b, KIN.arm_angle(q))[0] - q), 0.0, atol=1e-9)
    E = np.empty(3)
    for eta in ETAS[::60]:
        K._elbow(g, eta, E)
        assert np.allclose(E, ref.elbow(b, eta)[0], atol=1e-14)
        for row in range(10):
            assert K._lin(g, row, math.cos(eta), math.sin(eta)) == pytest.approx(
                ref.lin(b, row, math.cos(eta), math.sin(eta)), abs=1e-14)


@pytest.mark.parametrize("k", range(len(CASES)))
def test_roots_zones_flags_and_merge(k):
    X, q = CASES[k]
    g = _g(X, q)
    b = ref.branch_from_vector(g)
    roots = np.empty(MAX_ROOTS)
    for j in (0, 1, 2, 4, 5, 6):
        if j in ref.TANGENT:
            assert K._tangent_rows(j) == ref.tangent_rows(j)
        for L in (KIN.q_min[j], KIN.q_max[j], q[j] + 0.01):
            n = K._joint_roots(g, j, L, roots, 0)
            assert np.allclose(np.sort(roots[:n]), ref.joint_roots(b, j, L), atol=1e-12)
    for A, B, C in RNG.normal(size=(20, 3)):
        n = K._add_roots(A, B, C, roots, 0)
        assert np.allclose(np.sort(roots[:n]), ref.add_roots(A, B, C))
    for row in (2, 7):
        assert np.allclose(K._keepout(g, row, MARGINS), ref.keepout(b, row, MARGINS), atol=1e-12)
    for a, R, e in RNG.uniform([-1, 0, 0.01], [1, 1, 0.5], size=(20, 3)):
        assert K._exact_half_width(a, R, e) == ref.exact_half_width(a, R, e)
    dq = KIN.qd_max * 0.05
    zones = np.zeros(N_ZONES)
    n = K._critical(g, X, KIN.q_min, KIN.q_max, q, dq, MARGINS, KIN._geom, roots, zones)
    assert np.allclose(roots[:n], ref.critical(b, KIN.q_min, KIN.q_max, q, dq, MARGINS), atol=1e-12)
    assert np.allclose(zones, ref.zones(b, MARGINS))
    buf = np.empty(7)
    f_ref = ref.flags_at(b, ETAS, KIN.q_min, KIN.q_max, q, dq, zones)
    assert [K._flags_at(g, e, KIN.q_min, KIN.q_max, q, dq, zones, buf) for e in ETAS] == list(f_ref)
    flags = np.empty(MAX_ROOTS, dtype=np.int64)
    n = K._segments(g, X, KIN.q_min, KIN.q_max, q, dq, MARGINS, KIN._geom, roots, flags)
    f_ref = ref.classify(b, roots[:n], KIN.q_min, KIN.q_max, q, dq, zones)
    a, e = ref.arcs(roots[:n])
    wide = (e - a) > 1e-9  # on narrower arcs a joint is at a limit to rounding: either flag is right
    assert np.array_equal(flags[: max(n, 1)][wide], f_ref[wide])
    f_k = [K._classify(g, X, i, roots, n, KIN.q_min, KIN.q_max, q, dq, zones, MARGINS, KIN._geom, buf)
           for i in range(max(n, 1))]
    assert np.array_equal(np.array(f_k)[wide], f_ref[wide])
    lo, hi = np.empty(MAX_ROOTS), np.empty(MAX_ROOTS)
    for mask in (ArcFlag.LIMITS, ArcFlag.LIMITS | ArcFlag.SOFT, ArcFlag.LIMITS | ArcFlag.WINDOW | ArcFlag.HARD):
        m = K._merge(roots, flags, n, int(mask), lo, hi)
        assert np.allclose(sorted(zip(lo[:m], hi[:m])), ref.merge(roots[:n], flags[: max(n, 1)], int(mask)),
                           atol=1e-12)


@pytest.mark.parametrize("k", range(0, len(CASES), 3))
def test_costs_and_brent(k):
    X, q = CASES[k]
    g = _g(X, q)
    b = ref.branch_from_vector(g)
    params = {
        K.K_QUADRATIC: np.concatenate([1.0 / (KIN.q_max - KIN.q_min) ** 2, np.zeros(7)]),
        K.K_QUADRATIC_WRAPPED: np.concatenate([np.ones(7), q]),
        K.K_MIN_SPACE: np.array([0.0, 0.0, KIN.d1 + KIN.d3]),
        K.K_OBSTACLES: np.array([0.3, 0.3, 0.75, 0.2, -0.3, 0.7]),
    }
    qb, E = np.empty(7), np.empty(3)
    for kind, cp in params.items():
        out = np.empty(ETAS.size)
        K._costs_many(kind, g, cp, ETAS, out)
        assert np.allclose(out, ref.cost(kind, b, cp, ETAS), rtol=1e-10, atol=1e-14)
        assert K._cost(kind, 0.3, g, cp, qb, E) == pytest.approx(ref.cost(kind, b, cp, [0.3])[0], rel=1e-12)
        i = int(np.argmin(out))
        a, c = ETAS[max(i - 2, 0)], ETAS[min(i + 2, ETAS.size - 1)]
        x, fx = K._brent(kind, a, c, g, cp, qb, E, 1e-10)
        xr, fr = ref.brent(kind, a, c, b, cp, 1e-10)
        assert fx <= fr + 1e-12 * max(1.0, abs(fr)) and abs(x - xr) < 1e-5


def test_small_helpers():
    A, B = RNG.normal(size=(2, 3, 3))
    out = np.empty((3, 3))
    K._mm3(A, B, out)
    assert np.allclose(out, ref.mm3(A, B))
    K._mtm3(A, B, out)
    assert np.allclose(out, ref.mtm3(A, B))
    a = RNG.normal(size=12)
    b = a.copy()
    K._sort(b, 9)
    assert np.array_equal(b[:9], ref.sort(a, 9)) and np.array_equal(b[9:], a[9:])
    for eta, lo, hi in RNG.uniform([-7, -3, 0], [7, 3, 2], size=(50, 3)):
        assert K._angular_distance_to(eta, lo, lo + hi) == pytest.approx(float(ref.angular_distance_to(eta, lo, lo + hi)))
    for _ in range(20):
        R1, R2 = (KIN.forward(RNG.uniform(-2, 2, 7))[:3, :3] for _ in range(2))
        assert np.allclose(K._rotation_error(R1, R2), ref.rotation_error(R1, R2), atol=1e-9)


@pytest.mark.parametrize("k", range(0, len(CASES), 2))
def test_optimise_paper_exclusion_intervals_and_load(k):
    X, q = CASES[k]
    g = _g(X, q)
    b = ref.branch_from_vector(g)
    qb, E = np.empty(7), np.empty(3)
    params = {K.K_MIN_SPACE: np.array([0.0, 0.0, KIN.d1 + KIN.d3]), K.K_OBSTACLES: np.array([0.3, 0.3, 0.75]),
              K.K_QUADRATIC: np.concatenate([np.ones(7), np.zeros(7)])}
    for kind, cp in params.items():
        for a, c in ((-1.0, 0.5), (0.2, 2.9), (-math.pi, math.pi)):
            x, fx = K._optimise(kind, a, c, g, cp, 0.0, 48, 1e-10, qb, E)
            xr, fr = ref.optimise(kind, a, c, b, cp)
            assert a - 1e-12 <= x <= c + 1e-12 and fx <= fr + 1e-10 * max(1.0, abs(fr))
    for eta in ETAS[::40]:
        assert K._paper_excluded(g, eta, 0.1, 0.04, KIN._geom, X) == ref.paper_excluded(KIN, b, X, eta, 0.1, 0.04)
    lo, hi = np.empty(MAX_ROOTS), np.empty(MAX_ROOTS)
    for mask in (int(ArcFlag.LIMITS), int(ArcFlag.LIMITS | ArcFlag.SOFT), -int(ArcFlag.SOFT), -int(ArcFlag.HARD)):
        m = K._intervals(X, q, KIN.q_min, KIN.q_max, KIN._geom, KIN._ref, MARGINS, mask, lo, hi)
        assert np.allclose(sorted(zip(lo[:m], hi[:m])), ref.intervals(b, KIN.q_min, KIN.q_max, q, MARGINS, mask),
                           atol=1e-12)
    q_moved = q + RNG.normal(0.0, 0.01, 7)
    dq = KIN.qd_max / 250.0
    X_moved = KIN.forward(q_moved)
    assert np.allclose(K._anticipation(g, X, KIN.arm_angle(q), q_moved, dq, MARGINS, KIN._geom, KIN._ref,
                                       KIN._offsets, qb),
                       ref.anticipation(KIN, b, X_moved, KIN.arm_angle(q), q_moved, dq, MARGINS))


@pytest.mark.parametrize("k", range(len(CASES)))
def test_share_and_rate_cap(k):
    """The share of the velocity window at an arm angle, and the rate cap of the cost's step
    (the first arm angle from x0 toward x where the share reaches the limit)."""
    X, q = CASES[k]
    g = _g(X, q)
    b = ref.geometry(KIN, X, q)[1]
    q_prev = q + RNG.normal(0.0, 0.003, 7)
    q_prev[3] = q[3]  # joint 4 does not depend on the arm angle: its share would tie with the limit
    dq = KIN.qd_max / 250.0
    qb = np.empty(7)
    assert np.allclose([K._share(g, e, q_prev, dq, qb) for e in ETAS[::30]], ref.share(b, ETAS[::30], q_prev, dq),
                       rtol=1e-12, atol=1e-12)
    x0 = KIN.arm_angle(q)
    for step in (-0.05, -0.004, 0.001, 0.02):
        limit = max(0.2, ref.share(b, [x0], q_prev, dq)[0])
        x = K._rate_cap(g, x0, x0 + step, q_prev, dq, limit, qb)
        assert x == pytest.approx(ref.rate_cap(b, x0, x0 + step, q_prev, dq, limit), abs=1e-9)
        assert ref.share(b, [x], q_prev, dq)[0] <= limit + 1e-9


def test_nearest_in():
    for eta in np.linspace(-7.0, 7.0, 57):
        for a, b in ((-1.0, 0.5), (0.2, 2.9), (2.5, 4.0), (-math.pi, math.pi), (-4.0, -3.5)):
            x = K._nearest_in(eta, a, b)
            assert x == pytest.approx(ref.nearest_in(eta, a, b), abs=1e-12) and a <= x <= b

