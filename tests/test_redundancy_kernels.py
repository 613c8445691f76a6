"""Every compiled kernel of vf_drake.redundancy.kernels against its plain-numpy reference version
(vf_drake.redundancy.reference), on tip poses along trocar paths, near the singular zones, and on
hypothesis-drawn configurations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vf_drake.kinematics import IkStatus, LwrKinematics, step_window
from vf_drake.redundancy import RedundancyResolver
from vf_drake.redundancy import kernels as K
from vf_drake.redundancy import reference as ref
from vf_drake.redundancy.kernels import (
    ADMISSIBLE,
    BLOCKED,
    MAX_ROOTS,
    ZONES_SHAPE,
    ArcFlag,
    Margins,
    Search,
    Window,
)

KIN = LwrKinematics()
RNG = np.random.default_rng(7)
MARGINS = Margins(0.1, 0.2, 0.3, KIN.d3 * 0.1, False)
PAPER = MARGINS._replace(paper=True)
ETAS = np.linspace(-math.pi, math.pi, 721)
DQ = KIN.qd_max * 0.05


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


def _branch(X, q):
    status, b = K._geometry(X, q, KIN._geom, KIN._ref)
    assert status == 0
    return b


def _window(q, dq=DQ):
    return Window(KIN.q_min, KIN.q_max, q, dq)


def _search(b, X, q, m=MARGINS, dq=DQ):
    """The Search of the kernels (zones from _critical) and the roots."""
    w = _window(q, dq)
    roots, zones = np.empty(MAX_ROOTS), np.zeros(ZONES_SHAPE)
    n = K._critical(b, X, w, m, KIN._geom, roots, zones)
    return Search(b, X, w, m, KIN._geom, zones, np.empty(7)), roots, n


def _same_branch(b, r):
    for name, v in b._asdict().items():
        assert np.allclose(getattr(r, name), v, atol=1e-12), name


def test_every_kernel_has_a_reference():
    kernels = {name for name, obj in vars(K).items() if getattr(obj, "py_func", None) and obj.py_func.__module__ == K.__name__}
    assert len(kernels) >= 33 and kernels - set(ref.KERNEL_REFERENCES) == set()


@pytest.mark.parametrize("k", range(len(CASES)))
def test_geometry_joints_elbow(k):
    X, q = CASES[k]
    b = _branch(X, q)
    status, r = ref.geometry(KIN, X, q)
    assert status == 0
    _same_branch(b, r)
    Q = np.empty((ETAS.size, 7))
    K._joints_many(b, ETAS, Q)
    assert np.allclose(ref.wrap(Q - ref.joints(r, ETAS)), 0.0, atol=1e-9)
    # the branch of q reproduces q at its own arm angle
    assert np.allclose(ref.wrap(ref.joints(r, KIN.arm_angle(q))[0] - q), 0.0, atol=1e-9)
    E, qb = np.empty(3), np.empty(7)
    for eta in ETAS[::60]:
        K._joints(b, eta, qb)
        assert np.allclose(ref.wrap(qb - ref.joints(r, eta)[0]), 0.0, atol=1e-9)
        K._elbow(b, eta, E)
        assert np.allclose(E, ref.elbow(r, eta)[0], atol=1e-14)
        for row in range(10):
            assert K._lin(b, row, math.cos(eta), math.sin(eta)) == pytest.approx(
                ref.lin(r, row, math.cos(eta), math.sin(eta)), abs=1e-14)
    for row in (K.R33, K.M33):
        assert K._max_cos(b, row) == pytest.approx(ref.max_cos(r, row), abs=1e-14)
    for which in (0, 1):
        P = K._singular_elbow(which, X, KIN._geom)
        assert np.array_equal(P, ref.singular_elbow(which, X, KIN._geom))
        assert K._circle_angle(b, P) == pytest.approx(ref.circle_angle(r, P), abs=1e-14)


def test_geometry_of_unreachable_and_stretched_poses():
    X = KIN.forward(np.zeros(7))  # stretched straight up
    far = X.copy()
    far[:3, 3] *= 3.0
    for pose in (X, far):
        status, b = K._geometry(pose, np.ones(7), KIN._geom, KIN._ref)
        status_r, r = ref.geometry(KIN, pose, np.ones(7))
        assert status == status_r != 0 and not b.coef.any()
        _same_branch(b, r)


@pytest.mark.parametrize("k", range(len(CASES)))
def test_roots_zones_flags_and_merge(k):
    X, q = CASES[k]
    b = _branch(X, q)
    roots = np.empty(MAX_ROOTS)
    for j in (0, 1, 2, 4, 5, 6):
        if j in ref.TANGENT:
            assert K._tangent_rows(j) == ref.tangent_rows(j)
        for L in (KIN.q_min[j], KIN.q_max[j], q[j] + 0.01):
            n = K._joint_roots(b, j, L, roots, 0)
            assert np.allclose(np.sort(roots[:n]), ref.joint_roots(b, j, L), atol=1e-12)
    for A, B, C in RNG.normal(size=(20, 3)):
        n = K._add_roots(A, B, C, roots, 0)
        assert np.allclose(np.sort(roots[:n]), ref.add_roots(A, B, C))
    for row in (K.R33, K.M33):
        assert np.allclose(K._keepout(b, row, MARGINS), ref.keepout(b, row, MARGINS), atol=1e-12)
    for a, R, e in RNG.uniform([-1, 0, 0.01], [1, 1, 0.5], size=(20, 3)):
        assert K._exact_half_width(a, R, e) == ref.exact_half_width(a, R, e)
    w = _window(q)
    for m in (MARGINS, PAPER):
        sr, roots, n = _search(b, X, q, m)
        assert np.allclose(roots[:n], ref.critical(b, X, w, m, KIN._geom), atol=1e-12)
        assert np.allclose(sr.zones, np.zeros(ZONES_SHAPE) if m.paper else ref.zones(b, m))
        rs = ref.search(b, X, w, m, KIN._geom)
        assert np.array_equal(rs.zones, sr.zones)
        buf = np.empty(7)
        f_ref = ref.flags_at(b, ETAS, w, sr.zones)
        assert [K._flags_at(b, e, w, sr.zones, buf) for e in ETAS] == list(f_ref)
        flags = np.empty(MAX_ROOTS, dtype=np.int64)
        n = K._segments(b, X, w, m, KIN._geom, roots, flags)
        f_ref = ref.classify(rs, roots[:n])
        a, e = ref.arcs(roots[:n])
        wide = (e - a) > 1e-9  # on narrower arcs a joint is at a limit to rounding: either flag is right
        assert np.array_equal(flags[: max(n, 1)][wide], f_ref[wide])
        f_k = [K._classify(sr, i, roots, n) for i in range(max(n, 1))]
        assert np.array_equal(np.array(f_k)[wide], f_ref[wide])
        lo, hi = np.empty(MAX_ROOTS), np.empty(MAX_ROOTS)
        for mask in (ArcFlag.LIMITS, ArcFlag.LIMITS | ArcFlag.SOFT, ArcFlag.LIMITS | ArcFlag.WINDOW | ArcFlag.HARD):
            mm = K._merge(roots, flags, n, int(mask), lo, hi)
            assert np.allclose(sorted(zip(lo[:mm], hi[:mm])), ref.merge(roots[:n], flags[: max(n, 1)], int(mask)),
                               atol=1e-12)


@pytest.mark.parametrize("k", range(0, len(CASES), 3))
def test_costs_and_brent(k):
    X, q = CASES[k]
    b = _branch(X, q)
    params = {
        K.K_QUADRATIC: np.concatenate([1.0 / (KIN.q_max - KIN.q_min) ** 2, np.zeros(7)]),
        K.K_QUADRATIC_WRAPPED: np.concatenate([np.ones(7), q]),
        K.K_MIN_SPACE: np.array([0.0, 0.0, KIN.d1 + KIN.d3]),
        K.K_OBSTACLES: np.array([0.3, 0.3, 0.75, 0.2, -0.3, 0.7]),
    }
    qb, E = np.empty(7), np.empty(3)
    for kind, cp in params.items():
        out = np.empty(ETAS.size)
        K._costs_many(kind, b, cp, ETAS, out)
        assert np.allclose(out, ref.cost(kind, b, cp, ETAS), rtol=1e-10, atol=1e-14)
        assert K._cost(kind, 0.3, b, cp, qb, E) == pytest.approx(ref.cost(kind, b, cp, [0.3])[0], rel=1e-12)
        i = int(np.argmin(out))
        a, c = ETAS[max(i - 2, 0)], ETAS[min(i + 2, ETAS.size - 1)]
        x, fx = K._brent(kind, a, c, b, cp, qb, E, 1e-10)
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
    config = RedundancyResolver(KIN)._config
    assert K._named(K.plain(config)) == ref.named(K.plain(config))  # namedtuple equality is by fields
    assert isinstance(K._named(K.plain(config)), K.Config)


@pytest.mark.parametrize("k", range(0, len(CASES), 2))
def test_optimise_paper_exclusion_intervals_and_anticipation(k):
    X, q = CASES[k]
    b = _branch(X, q)
    qb, E = np.empty(7), np.empty(3)
    params = {K.K_MIN_SPACE: np.array([0.0, 0.0, KIN.d1 + KIN.d3]), K.K_OBSTACLES: np.array([0.3, 0.3, 0.75]),
              K.K_QUADRATIC: np.concatenate([np.ones(7), np.zeros(7)])}
    for kind, cp in params.items():
        for a, c in ((-1.0, 0.5), (0.2, 2.9), (-math.pi, math.pi)):
            x, fx = K._optimise(K.CostSpec(kind, cp, 48, 1e-10), a, c, b, 0.0, qb, E)
            xr, fr = ref.optimise(kind, a, c, b, cp)
            assert a - 1e-12 <= x <= c + 1e-12 and fx <= fr + 1e-10 * max(1.0, abs(fr))
    for eta in ETAS[::40]:
        assert K._paper_excluded(b, eta, 0.1, 0.04, KIN._geom, X) == ref.paper_excluded(b, X, eta, 0.1, 0.04, KIN._geom)
    lo, hi = np.empty(MAX_ROOTS), np.empty(MAX_ROOTS)
    for exclusion in ("exact", "paper"):
        res = RedundancyResolver(KIN, exclusion=exclusion)
        for mask, complement in ((ArcFlag.LIMITS, False), (ArcFlag.LIMITS | ArcFlag.SOFT, False),
                                 (ArcFlag.SOFT, True), (ArcFlag.HARD, True)):
            m = K._intervals(X, q, res._plain, int(mask), complement, lo, hi)
            assert np.allclose(sorted(zip(lo[:m], hi[:m])), ref.intervals(X, q, res._config, int(mask), complement),
                               atol=1e-12)
    dq = KIN.qd_max / 250.0
    # the previous tip pose forward(q_moved): the zones of q2 and q6 closing in (|q2|, |q6| larger a
    # tick ago) or receding (smaller), and a random step
    toward_zero = 0.01 * np.sign(q) * (np.arange(7) % 4 == 1)
    for q_moved in (q + RNG.normal(0.0, 0.01, 7), q + toward_zero, q - toward_zero):
        w = Window(KIN.q_min, KIN.q_max, q_moved, dq)
        got = K._anticipation(b, KIN.arm_angle(q), w, MARGINS, K.Arm(KIN._geom, KIN._ref, KIN._offsets), qb)
        assert tuple(got) == pytest.approx(tuple(ref.anticipation(KIN, b, KIN.arm_angle(q), w, MARGINS)),
                                           rel=1e-12, abs=1e-15)


def _walks(sr, roots, n, eta_prev):
    """_local_component and _toward against their references for every pair of masks the resolver uses."""
    out = np.empty(2)
    for mask, block in ((ADMISSIBLE | K.F_CLEAR, BLOCKED), (ADMISSIBLE, BLOCKED), (K.F_LIMITS | K.F_WINDOW | K.F_HARD, BLOCKED),
                        (K.F_LIMITS | K.F_SOFT, BLOCKED), (K.F_LIMITS, K.F_LIMITS), (K.F_LIMITS | K.F_CLEAR, BLOCKED)):
        found = K._local_component(sr, roots, n, eta_prev, mask, block, out)
        expected = ref.local_component(sr, roots[:n], eta_prev, mask, block)
        assert bool(found) == (expected is not None), (mask, block)
        if found:
            assert np.allclose(out, expected, atol=1e-12)
            a, e = out
            t = K._toward(sr, roots, n, eta_prev, a, min(e, a + 0.05), mask)
            assert t == pytest.approx(ref.toward(sr, roots[:n], eta_prev, a, min(e, a + 0.05), mask), abs=1e-12)


@pytest.mark.parametrize("k", range(len(CASES)))
def test_local_component_and_toward(k):
    X, q = CASES[k]
    b = _branch(X, q)
    eta = KIN.arm_angle(q)
    for dq in (DQ, KIN.qd_max / 250.0, np.full(7, 4.0 * math.pi)):
        for m in (MARGINS, PAPER):
            sr, roots, n = _search(b, X, q, m, dq)
            for eta_prev in (eta, eta + 0.3, eta - 1.0, sr.zones[K.SOFT_ZONE, 0, K.CENTRE], -math.pi, math.pi):
                _walks(sr, roots, n, float(ref.wrap(eta_prev)))


def _same_solve(X, q, res, continuous, bounds=None):
    """The kernel and the reference on one solve; bounds: the velocity window's step bounds (2, 7)."""
    q_out = np.empty(7)
    window = () if bounds is None else (bounds,)  # None is the kernel's default (one compilation)
    status, eta, cost, mode = K._resolve(X, q, res._plain, continuous, q_out, *window)
    s_r, eta_r, cost_r, mode_r, q_r = ref.resolve(X, q, res._config, continuous, bounds=bounds)
    assert (status, mode) == (s_r, mode_r)
    if status == 0:
        # the kernel's scan + Brent (tol 1e-10) against the reference's dense scan + scipy: the same
        # optimum, or for a flat or multimodal cost one no worse
        assert cost <= cost_r + 1e-9 * max(1.0, abs(cost_r))
        _, b = ref.geometry(KIN, X, q)
        assert np.allclose(ref.wrap(q_out - ref.joints(b, eta)[0]), 0.0, atol=1e-12)
        if continuous and (mode != 0 or res.cost.name == "min_space"):  # one answer (a global solve may tie)
            # The same arm angle: the rate cap's crossing to 1e-13 rad in both; where the cost decides
            # (mode 1 without a way out) Brent's minimum of a smooth cost, which rounding locates to
            # ~sqrt(eps) (the kernel's tol 1e-10 against scipy's 1e-12: up to 2e-9 rad seen, equal costs).
            assert abs(ref.wrap(eta - eta_r)) < 1e-8 and np.allclose(q_out, q_r, rtol=0, atol=1e-8)
            assert abs(cost - cost_r) <= 1e-9 * max(1.0, abs(cost_r))  # steep costs: 1e-13 rad moves them 2e-11
    elif status < K.INVALID:  # invalid input: the wrapper raises ValueError, q_out is not used
        assert np.array_equal(q_out, q) and np.array_equal(q_r, q)
        assert eta == pytest.approx(eta_r, abs=1e-12)
    if status == 0 and bounds is not None and continuous:  # the step lies in the window
        step = ref.wrap(q_out - q)
        assert np.all(step >= bounds[0] - 1e-12) and np.all(step <= bounds[1] + 1e-12)
    return status


def _bounds(res, dq_previous, accel, stop):
    """The acceleration window (kinematics.step_window) of res about the previous step dq_previous
    [rad], accel = a_max dt^2 [rad], of kind stop (True: the joint guard's, False: both ways); the
    same as its reference's, bit for bit."""
    dq_previous, accel = np.asarray(dq_previous, dtype=float), np.asarray(accel, dtype=float) * np.ones(7)
    bounds = step_window(dq_previous, res._dq, accel, stop, np.empty((2, 7)))
    assert np.array_equal(bounds, ref.step_window(dq_previous, res._dq, accel, stop))
    return bounds


RESOLVERS = [RedundancyResolver(KIN, c, **p) for c, p in (("min_space", {}), ("joint_velocity", {}), ("joint_limits", {}),
                                                           ("obstacles", {"obstacles": [[0.3, 0.3, 0.75]]}))]
RESOLVERS += [RedundancyResolver(KIN, eps_anticipate=0.2), RedundancyResolver(KIN, exclusion="paper"),
              RedundancyResolver(KIN, "joint_velocity", eps_anticipate=0.2)]  # 0.2 = eps_approach: no anticipation


def test_resolve_along_a_path_into_the_singular_zone():
    """Along the bench's path whose soft zone is born under the elbow: every mode and failure."""
    from vf_drake.bench.redundancy import SINGULAR_PATH, start_configuration, trocar_path

    poses = trocar_path(120, **SINGULAR_PATH)
    statuses, modes = set(), set()
    for res in RESOLVERS[:1] + RESOLVERS[4:5] + RESOLVERS[1:2]:
        q = start_configuration(res, poses[0])
        for X in poses:
            statuses.add(_same_solve(X, q, res, True))
            _same_solve(X, q, res, False)
            q_out = np.empty(7)
            status, _, _, mode = K._resolve(X, q, res._plain, True, q_out)
            modes.add(mode)
            if status == 0:
                q = q_out
    assert 0 in statuses and modes >= {0, 1}


@pytest.mark.parametrize("stop", [True, False])
def test_resolve_along_a_path_in_the_acceleration_window(stop):
    """The same path followed in the acceleration window (a_max 20 rad/s^2) of each kind, the way the
    IK block follows it (``approach`` given the previous step): every tick's solve the same from both,
    and the resolver's own solve (dq_previous=, stop=) the reference's in the reference's window."""
    from vf_drake.bench.redundancy import SINGULAR_PATH, start_configuration, trocar_path

    poses = trocar_path(120, **SINGULAR_PATH)
    statuses = []
    for name in ("min_space", "joint_velocity"):
        res = RedundancyResolver(KIN, name, acceleration_limits=np.full(7, 20.0))
        q, dq = start_configuration(res, poses[0]), np.zeros(7)
        for X in poses[1:]:
            statuses.append(_same_solve(X, q, res, True, _bounds(res, dq, res._accel, stop)))
            direct = res.solve(X, q, dq_previous=dq, stop=stop)
            window = ref.step_window(dq, res._dq, res._accel, stop)
            s_r, _, _, _, q_r = ref.resolve(X, q, res._config, True, bounds=window)
            assert direct.code == s_r and np.allclose(direct.q, q_r, rtol=0, atol=1e-8)
            sol = res.approach(X, q, dq_previous=dq)
            dq, q = sol.q - q, sol.q
    assert statuses.count(0) >= 0.5 * len(statuses) and IkStatus.Q4_VELOCITY in statuses  # the start: a lag


@settings(max_examples=80, deadline=None)
@given(u=st.lists(st.one_of(st.floats(1e-3, 1.0 - 1e-3), st.sampled_from([0.0, 1.0])), min_size=7, max_size=7),
       step=st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7),
       scale=st.sampled_from([0.0, 0.5, 1.0, 3.0]), r=st.integers(0, len(RESOLVERS) - 1), continuous=st.booleans(),
       stop=st.sampled_from([None, True, False]),
       previous=st.lists(st.one_of(st.floats(-1.0, 1.0), st.sampled_from([-1.0, 0.0, 1.0])), min_size=7, max_size=7),
       accel=st.sampled_from([0.04, 0.3, 1.0]))
def test_resolve_on_random_configurations(u, step, scale, r, continuous, stop, previous, accel):
    """q_prev anywhere within the limits, some joints exactly on them, the target one tick of up to
    scale times the velocity window away: every status the kernel can give, the same from the reference.
    With stop True or False, in the acceleration window of that kind (accel: a_max dt^2 as a share
    of the velocity window, 0.04 the LWR's 20 rad/s^2) about a previous step of up to the velocity
    window, the target that far beyond q_prev plus the previous step."""
    res = RESOLVERS[r]
    q_prev = KIN.q_min + np.asarray(u) * (KIN.q_max - KIN.q_min)
    if stop is None:
        X, bounds = KIN.forward(q_prev + scale * np.asarray(step) * res._dq), None
    else:
        dq_prev = np.asarray(previous) * res._dq
        bounds = _bounds(res, dq_prev, accel * res._dq, stop)
        X = KIN.forward(q_prev + dq_prev + scale * np.asarray(step) * res._dq)
    _same_solve(X, q_prev, res, continuous, bounds)


# q_previous with joints exactly on their limits, at the tip pose of q_previous itself (found where the
# twins disagreed: joints of different equations reach their limits at eta_prev a few ulp apart, and
# the flags of the arc between were rounding noise).
ONLY_ETA_PREV = [  # the joints within their limits at eta_prev alone: no interval of arm angles
    np.array([KIN.q_max[0], KIN.q_max[1], KIN.q_min[2], 1.546447268145513, -2.59481358142303,
              -0.0669778287865257, -1.9945138345077764]),  # the kernel said VELOCITY
    np.array([-2.1326785087407605, KIN.q_max[1], KIN.q_min[2], KIN.q_max[3], 0.7720935452469373,
              -1.0678549596960811, 1.1931175040237347]),  # the reference said VELOCITY
]
AN_ARC_FROM_ETA_PREV = np.array([-0.7915076115378334, -0.2700874698150597, KIN.q_max[2], -0.5068444628990143,
                                 1.2448041167744197, KIN.q_min[5], -1.013080566630478])  # the reference said VELOCITY


def test_resolve_with_joints_exactly_on_their_limits():
    """Where the joints are within their (closed) limits at eta_prev alone, no interval of arm angles
    is admissible (they are shrunk by 1e-10 at blocked ends and arcs narrower than 1e-10 dropped), and
    the answer is LIMITS_EMPTY from both twins, continuous or global: not VELOCITY, since it is not the
    velocity window that excludes them (a global solve has none). Where an interval within the limits
    begins at eta_prev, both stay at its end, 1e-10 from eta_prev (OK). The same in the acceleration
    window of either kind about a zero previous step (it holds the zero step); about a previous step
    of half the velocity window (stop=False: a window without the zero step) the twins agree."""
    for res in RESOLVERS:
        accel = np.full(7, 20.0 * res.dt**2)
        moving = 0.5 * res._dq * np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0])
        for continuous in (True, False):
            for bounds in [None] + [_bounds(res, np.zeros(7), accel, stop) for stop in (True, False)]:
                for q in ONLY_ETA_PREV:
                    assert _same_solve(KIN.forward(q), q, res, continuous, bounds) == IkStatus.LIMITS_EMPTY
                q = AN_ARC_FROM_ETA_PREV
                assert _same_solve(KIN.forward(q), q, res, continuous, bounds) == 0
                window = () if bounds is None else (bounds,)
                status, eta, _, _ = K._resolve(KIN.forward(q), q, res._plain, continuous, np.empty(7), *window)
                if res.cost.name == "min_space":  # its optimum lies beyond the end at eta_prev
                    assert eta == pytest.approx(KIN.arm_angle(q) - 1e-10, abs=1e-15)
            for stop in (True, False):
                bounds = _bounds(res, moving, accel, stop)
                for q in ONLY_ETA_PREV + [AN_ARC_FROM_ETA_PREV]:
                    _same_solve(KIN.forward(q), q, res, continuous, bounds)
                    _same_solve(KIN.forward(q + moving), q, res, continuous, bounds)


def test_resolve_edge_cases():
    res = RESOLVERS[0]
    q = np.array([0.3, 0.7, -0.4, 1.4, 0.5, -0.9, 0.2])
    X = KIN.forward(q)
    bad_pose = X.copy()
    bad_pose[0, 0] = 2.0
    far = X.copy()
    far[:3, 3] *= 5.0
    outside = q.copy()
    outside[0] = KIN.q_max[0] + 0.1
    for Xc, qc in ((X, q), (X, np.full(7, np.nan)), (bad_pose, q), (far, q), (X, outside), (KIN.forward(np.zeros(7)), np.zeros(7)),
                   (KIN.forward(q * [1, 1, 1, -1, 1, 1, 1]), q), (KIN.forward(q + 0.05), q)):
        for continuous in (True, False):
            for bounds in (None, _bounds(res, np.zeros(7), 20.0 * res.dt**2, True)):
                _same_solve(Xc, qc, res, continuous, bounds)


@pytest.mark.parametrize("k", range(len(CASES)))
def test_share_and_rate_cap(k):
    """The share of the velocity window at an arm angle, and the rate cap of the cost's step
    (the first arm angle from x0 toward x where the share reaches the limit)."""
    X, q = CASES[k]
    g = _branch(X, q)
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
