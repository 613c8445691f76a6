"""Redundancy resolution: closed-form joint functions, joint-limit and singular intervals against dense
scans, optima against dense scans, continuity and safety along trocar-constrained paths, baselines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vf_drake.bench.redundancy import TROCAR, start_configuration, trocar_path
from vf_drake.kinematics import REASONS, IkSolution, IkStatus, LwrKinematics
from vf_drake.redundancy.kernels import ANTICIPATE, ESCAPE_SHARE
from vf_drake.redundancy import (
    COSTS,
    NelderMeadResolver,
    ScipyResolver,
    JointLimitsCost,
    JointVelocityCost,
    MinSpaceCost,
    ObstaclesCost,
    PseudoInverseIK,
    RedundancyResolver,
    cost_function,
    solve_nelder_mead,
)

KIN = LwrKinematics()
KIN_WIDE = LwrKinematics(q_min=np.full(7, -math.pi), q_max=np.full(7, math.pi))  # every branch "within limits"
N_DENSE = 100_000
ETAS = np.linspace(-math.pi, math.pi, N_DENSE, endpoint=False)
STEP = 2 * math.pi / N_DENSE
OBSTACLES = np.array([[0.30, 0.30, 0.75], [0.20, -0.30, 0.70]])
DT = 1.0 / 250.0
TROCAR_TIPS = [(0.58, 0.03, 0.30), (0.625, 0.15, 0.28), (0.55, -0.10, 0.30), (0.60, 0.0, 0.30)]


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def make_resolver(name, **kw):
    params = {"obstacles": OBSTACLES} if name == "obstacles" else {}
    return RedundancyResolver(KIN, name, **params, **kw)


def to_branch(Q, q_ref):
    """Joint vectors Q (n, 7) of any branch mapped to the branch (signs of q2, q4, q6) of q_ref,
    by the equivalences of the kinematics docstring, independently of the resolver's closed form."""
    Q = np.array(Q, dtype=float)
    target = np.where(np.asarray(q_ref)[[1, 3, 5]] >= 0, 1.0, -1.0)
    for k, (i, j, l) in enumerate(((0, 1, 2), (2, 3, 4), (4, 5, 6))):
        flip = np.sign(Q[:, j]) * target[k] < 0
        Q[flip, i] += np.pi
        Q[flip, j] *= -1
        Q[flip, l] += np.pi
    return wrap(Q)


def dense(X, q_ref):
    """Joint vectors of the branch of q_ref and elbow positions on the dense arm-angle grid."""
    Q, ok, _ = KIN_WIDE.inverse_batch(X, ETAS)
    assert ok.all()
    return to_branch(Q, q_ref), KIN.elbow_circle(X).point(ETAS)


def in_intervals(etas, intervals):
    m = np.zeros(len(etas), dtype=bool)
    for lo, hi in intervals:
        m |= (etas >= lo) & (etas <= hi)
    return m


def near_boundary(etas, intervals, tol=1e-6):
    m = np.zeros(len(etas), dtype=bool)
    for lo, hi in intervals:
        m |= (np.abs(etas - lo) < tol) | (np.abs(etas - hi) < tol)
    return m


def limits_mask(Q):
    return np.all((Q >= KIN.q_min) & (Q <= KIN.q_max), axis=1)


def random_configs(n, seed, scale=0.95):
    rng = np.random.default_rng(seed)
    return rng.uniform(scale * KIN.q_min, scale * KIN.q_max, size=(n, 7))


def trocar_poses():
    poses = [trocar_path(2, center=np.array(c) - [0.03, 0, 0], radius=0.03)[0] for c in TROCAR_TIPS]
    return poses


def configs_for(X, n=2):
    """n configurations of different branches for pose X (from the kinematics at a few arm angles)."""
    out = []
    for eta in np.linspace(-3.0, 3.0, 25):
        for q_near in (np.zeros(7), np.array([0, -1, 0, -1, 0, -1, 0.0]), np.array([0, 1, 0, 1, 0, 1, 0.0])):
            s = KIN.inverse(X, eta, q_near)
            if s.ok and all(np.any(np.sign(s.q[[1, 3, 5]]) != np.sign(o[[1, 3, 5]])) for o in out):
                out.append(s.q)
    return out[:n]


# ------------------------------------------------------------------------------------------------


def test_closed_form_joint_functions_reproduce_every_branch():
    res = RedundancyResolver(KIN)
    for q in random_configs(40, 1):
        X = KIN.forward(q)
        eta = KIN.arm_angle(q)
        q_cf = res.joints(X, [eta], q)[0]
        assert np.abs(wrap(q_cf - q)).max() < 1e-9
        # and every arm angle of that branch has the tip pose X exactly
        for qq in res.joints(X, np.linspace(-3, 3, 7), q):
            assert np.abs(KIN.forward(qq) - X).max() < 1e-12
            assert np.all(np.sign(qq[[1, 3, 5]]) == np.sign(q[[1, 3, 5]]))


@pytest.mark.parametrize("source", ["random", "trocar"])
def test_joint_limit_intervals_match_dense_scan(source):
    res = RedundancyResolver(KIN)
    cases = []
    if source == "random":
        cases = [(KIN.forward(q), q) for q in random_configs(8, 2)]
    else:
        for X in trocar_poses():
            cases += [(X, q) for q in configs_for(X, 2)]
    n_intervals = 0
    for X, q in cases:
        Q, _ = dense(X, q)
        mask = limits_mask(Q)
        iv = res.feasible_intervals(X, q)
        n_intervals += len(iv)
        got = in_intervals(ETAS, iv)
        bad = (got != mask) & ~near_boundary(ETAS, iv)
        assert not bad.any(), (iv, ETAS[bad][:5])
        for lo, hi in iv:  # exact boundaries: a joint is at its limit there
            for e in (lo, hi):
                if abs(abs(e) - math.pi) > 1e-9:
                    qe = res.joints(X, [e], q)[0]
                    margin = np.minimum(qe - KIN.q_min, KIN.q_max - qe)
                    assert margin.min() > -1e-12 and margin.min() < 1e-8
    assert n_intervals > len(cases)  # the cases do have gaps


def singular_cases():
    q = np.array([0.3, 0.05, -0.4, -1.4, 0.8, 1.1, 0.2])  # |q2| < eps: inside the shoulder zone
    q6 = np.array([0.3, -0.8, -0.4, -1.4, 0.8, 0.03, 0.2])  # |q6| < eps: inside the wrist zone
    qz = np.array([0.3, 0.0, -0.4, -1.4, 0.8, 1.1, 0.2])  # q2 = 0: the circle through eq (10)'s elbow
    out = [(KIN.forward(v), v) for v in (q, q6, qz)]
    X = trocar_poses()[1]
    out.append((X, configs_for(X, 1)[0]))
    return out


def test_excluded_intervals_match_where_q2_or_q6_reach_eps():
    res = RedundancyResolver(KIN)
    eps = res.eps_theta
    for X, q in singular_cases():
        Q, _ = dense(X, q)
        mask = (np.abs(Q[:, 1]) < eps) | (np.abs(Q[:, 5]) < eps)
        assert mask.any()
        exact = res.excluded_intervals(X, q, exact=True)
        bad = (in_intervals(ETAS, exact) != mask) & ~near_boundary(ETAS, exact)
        assert not bad.any()
        for lo, hi in exact:  # |q2| or |q6| = eps at the ends
            for e in (lo, hi):
                if abs(abs(e) - math.pi) > 1e-9:
                    qe = res.joints(X, [e], q)[0]
                    assert min(abs(abs(qe[1]) - eps), abs(abs(qe[5]) - eps)) < 1e-8
        # the zones the search avoids contain the exact ones
        used = res.excluded_intervals(X, q)
        assert np.all(in_intervals(ETAS, used)[mask])


def test_linearised_exclusion_is_not_conservative_and_exact_width():
    res = RedundancyResolver(KIN)
    X, q = singular_cases()[2]  # q2 = 0
    s = res.singularities(X)
    assert s.near_2 and s.min_abs_q2 < 1e-7
    (lo, hi), = [iv for iv in res.excluded_intervals(X, q, exact=True) if iv[0] <= s.eta_2 <= iv[1]]
    exact_half = 2 * math.asin(KIN.d3 / s.rho * math.sin(res.eps_theta / 2))
    assert 0.5 * (hi - lo) == pytest.approx(exact_half, abs=1e-9)
    assert s.half_width_15 < exact_half  # eq (15) alone would let |q2| < eps_theta through
    paper = RedundancyResolver(KIN, exclusion="paper")
    (plo, phi), = [iv for iv in paper.excluded_intervals(X, q) if iv[0] <= s.eta_2 <= iv[1]]
    assert 0.5 * (phi - plo) == pytest.approx(s.half_width_15, abs=1e-9)


def _check_optimum(res, X, q_prev, mask, continuous):
    sol = res.solve(X, q_prev, continuous=continuous)
    assert sol.ok, sol.reason
    Q, E = dense(X, q_prev)
    c = res.cost.from_arrays(Q, E, q_prev)
    c[~mask] = np.inf
    k = int(np.argmin(c))
    assert np.isfinite(c[k])
    c_sol = res.cost.from_arrays(sol.q[None], KIN.elbow_circle(X).point(sol.eta)[None], q_prev)[0]
    scale = max(1.0, abs(c[k]))
    assert c_sol <= c[k] + 1e-9 * scale  # at least as good as the best of 10^5 arm angles
    if abs(wrap(sol.eta - ETAS[k])) > 2 * STEP and abs(c_sol - c[k]) > 1e-9 * scale:
        # a tie between two minima (e.g. both edges of a symmetric zone): the grid near sol.eta is
        # as good as the grid's best up to the grid's resolution there
        j = np.nonzero(np.abs(wrap(ETAS - sol.eta)) <= 2 * STEP)[0]
        near = c[j][np.isfinite(c[j])]
        assert near.size
        var = np.abs(np.diff(res.cost.from_arrays(*dense_at(X, q_prev, ETAS[j]), q_prev))).max()
        assert near.min() <= c[k] + var + 1e-9 * scale
    return sol


def dense_at(X, q_ref, etas):
    Q, ok, _ = KIN_WIDE.inverse_batch(X, etas)
    return to_branch(Q, q_ref), KIN.elbow_circle(X).point(etas)


@pytest.mark.parametrize("name", list(COSTS))
def test_global_optimum_matches_dense_scan(name):
    # ramp off: the search set is exactly limits minus {|q2|, |q6| < eps}, built here independently
    res = make_resolver(name, eps_approach=0.1)
    for X in trocar_poses():
        for q in configs_for(X, 2):
            Q, _ = dense(X, q)
            mask = limits_mask(Q) & (np.abs(Q[:, 1]) >= res.eps_theta) & (np.abs(Q[:, 5]) >= res.eps_theta)
            _check_optimum(res, X, q, mask, continuous=False)
    # default ramp: the same with the resolver's (wider) zones
    res = make_resolver(name)
    for X, q in singular_cases()[:2] + [(X, configs_for(X, 1)[0])]:
        Q, _ = dense(X, q)
        mask = limits_mask(Q) & ~in_intervals(ETAS, res.excluded_intervals(X, q))
        if mask.any():
            _check_optimum(res, X, q, mask, continuous=False)


@pytest.mark.parametrize("name", list(COSTS))
def test_continuous_optimum_matches_dense_scan_of_its_window(name):
    """The optimum of the window, or (costs but 5) the step toward it at ESCAPE_SHARE of the window
    when the tip's motion alone asks for less: the rate cap, checked against the dense scan."""
    res = make_resolver(name)
    poses = trocar_path(60, center=(0.58, -0.02, 0.30), radius=0.02)
    q = start_configuration(res, poses[0])
    dq = KIN.qd_max * DT
    capped = 0
    for i, X in enumerate(poses[1:]):
        if i % 15 == 0:
            Q, _ = dense(X, q)
            share = np.max(np.abs(wrap(Q - q)) / dq, axis=1)
            mask = limits_mask(Q) & ~in_intervals(ETAS, res.excluded_intervals(X, q)) & (share <= 1.0)
            eta_prev = KIN.arm_angle(q)
            limit = max(ESCAPE_SHARE, np.max(np.abs(wrap(res.joints(X, [eta_prev], q)[0] - q)) / dq))
            c = res.cost.from_arrays(Q, KIN.elbow_circle(X).point(ETAS), q)
            c[~mask] = np.inf
            k = int(np.argmin(c))
            if name == "joint_velocity" or share[k] <= limit:
                sol = _check_optimum(res, X, q, mask, continuous=True)
            else:  # capped: on the way from eta_prev to the optimum, at the share limit, and better
                sol = res.solve(X, q)
                assert sol.ok
                s_sol = np.max(np.abs(wrap(sol.q - q)) / dq)
                assert s_sol == pytest.approx(limit, abs=1e-6)
                assert abs(wrap(sol.eta - eta_prev)) < abs(wrap(ETAS[k] - eta_prev))
                assert np.sign(wrap(sol.eta - eta_prev)) == np.sign(wrap(ETAS[k] - eta_prev))
                c_prev = res.cost.evaluate([eta_prev, sol.eta], X, q)
                assert c_prev[1] < c_prev[0]
                capped += 1
        else:
            sol = res.solve(X, q)
        q = sol.q
    assert (capped == 0) == (name == "joint_velocity")  # the start (cost 6's optimum) is left capped


PATHS = {
    "nominal": dict(center=(0.575, 0.0, 0.30), radius=0.03, psi_amplitude=0.3),
    "side": dict(center=(0.56, -0.10, 0.31), radius=0.02, psi_amplitude=0.5, tilt=(0.3, 0.0)),
    "near_shoulder_singularity": dict(center=(0.625, 0.12, 0.29), radius=0.03, psi_amplitude=0.2),
    # the circle closes in on the shoulder-singular elbow under min_space's optimum: the soft zone is
    # born there and, without the anticipation zone (on by default), grows faster than the elbow can leave it
    "shoulder_zone_birth": dict(center=(0.5782, -0.1152, 0.3435), radius=0.0411, phase=3.85, psi_amplitude=0.459),
}


@pytest.mark.parametrize("path", list(PATHS))
@pytest.mark.parametrize("name", list(COSTS))
def test_paths_exact_within_limits_margins_continuous(name, path):
    res = make_resolver(name)
    poses = trocar_path(500, **PATHS[path])
    q0 = start_configuration(res, poses[0])
    Q, etas, ok = res.solve_path(poses, q0)
    assert ok.all()
    assert max(np.abs(KIN.forward(q) - X).max() for q, X in zip(Q, poses)) <= 1e-10
    assert np.all(Q >= KIN.q_min) and np.all(Q <= KIN.q_max)
    assert np.abs(Q[:, 1]).min() >= res.eps_theta and np.abs(Q[:, 5]).min() >= res.eps_theta
    assert np.abs(Q[:, 3]).min() >= res.eps_theta
    steps = np.abs(np.diff(np.vstack([q0, Q]), axis=0))
    assert np.all(steps <= KIN.qd_max * DT * (1 + 1e-9))
    assert len({tuple(np.sign(q[[1, 3, 5]])) for q in np.vstack([q0, Q])}) == 1  # one branch
    assert np.abs(wrap(np.diff(etas))).max() < 0.05
    assert np.allclose(etas, [KIN.arm_angle(q) for q in Q], atol=1e-9)
    # never across a limit or the hard zone: on the way from the previous arm angle to the new one
    # (in the new pose), the blocked arm angles, if any, are those next to the previous one
    prev = np.concatenate([[KIN.arm_angle(q0)], etas[:-1]])
    for X, e0, e1, qp in zip(poses[::5], prev[::5], etas[::5], np.vstack([q0, Q[:-1]])[::5]):
        way = e0 + np.linspace(0.0, 1.0, 21) * wrap(e1 - e0)
        Qw = res.joints(X, way, qp)
        good = np.all((Qw >= KIN.q_min) & (Qw <= KIN.q_max), axis=1)
        good &= (np.abs(Qw[:, 1]) >= res.eps_theta) & (np.abs(Qw[:, 5]) >= res.eps_theta)
        assert good[-1]
        assert np.all(good[np.argmax(good):])  # once admissible, admissible up to the solution


def test_min_space_rides_the_shoulder_zone_on_its_side():
    res = make_resolver("min_space")
    poses = trocar_path(500, **PATHS["near_shoulder_singularity"])
    q0 = start_configuration(res, poses[0])
    Q, etas, ok = res.solve_path(poses, q0)
    assert ok.all()
    sides = []
    for X, e in zip(poses, etas):
        s = res.singularities(X)
        if s.min_abs_q2 < res.eps_theta:  # the exact zone exists: the elbow is on one side of it
            sides.append(np.sign(wrap(e - s.eta_2)))
    assert len(sides) > 20 and len(set(sides)) == 1
    # and it does go close to the vertical (the cost's pull): onto the soft zone's edge, never into
    # it (the anticipation zone keeps it away from the birth point of the soft zone)
    assert res.eps_approach - 1e-9 <= np.abs(Q[:, 1]).min() < res.eps_approach + 1e-3


def test_without_anticipation_min_space_dead_ends_where_joint_velocity_follows():
    """The regression of the anticipation zone (on by default): at the 250 Hz period, with
    eps_anticipate = eps_approach (off) min_space rides the birth point of the soft zone, is caught
    by the hard zone and fails; joint_velocity follows the same path, and by default so does min_space."""
    poses = trocar_path(500, **PATHS["shoulder_zone_birth"])
    assert make_resolver("min_space").eps_anticipate == pytest.approx(ANTICIPATE)  # 1.5 eps_approach
    off = make_resolver("min_space", eps_anticipate=0.2)
    assert off.eps_anticipate == off.eps_approach
    Q, _, ok = off.solve_path(poses, start_configuration(off, poses[0]), recover=False)
    i = int(np.argmin(ok))
    assert i > 0 and not ok[i:].any()  # one failure, then held for ever
    assert off.solve(poses[i], Q[i - 1]).code == IkStatus.VELOCITY
    for res in (make_resolver("joint_velocity"), make_resolver("joint_velocity", eps_anticipate=0.2),
                make_resolver("min_space")):
        assert res.solve_path(poses, start_configuration(res, poses[0]), recover=False)[2].all()


def test_recovers_after_a_hold_within_the_limits_and_the_trocar():
    """q_previous held for 100 ticks while the tip moved on: approach() (and solve_path) step toward
    the target within the velocity limits, keeping the trocar, and catch up; solve() alone holds."""
    res = make_resolver("min_space")
    poses = trocar_path(260)
    q = start_configuration(res, poses[0])
    assert res.solve(poses[100], q).code in (IkStatus.VELOCITY, IkStatus.Q4_VELOCITY)
    p_BC = np.array(TROCAR)
    oks = []
    for X in poses[100:]:
        sol = res.approach(X, q)
        assert np.all(np.abs(sol.q - q) <= KIN.qd_max * DT * (1 + 1e-9)) and KIN.within_limits(sol.q)
        X_q = KIN.forward(sol.q)
        assert np.linalg.norm(np.cross(p_BC - X_q[:3, 3], X_q[:3, 2])) < 1e-9  # on the trocar's axis
        assert sol.ok == (np.abs(X_q - X).max() < 1e-9)
        oks.append(sol.ok)
        q = sol.q
    first = oks.index(True)
    assert 0 < first < 60 and all(oks[first:])
    _, _, ok = res.solve_path(poses[100:], start_configuration(res, poses[0]))
    assert ok[first:].all() and not ok[:first].any()
    _, _, held = res.solve_path(poses[100:], start_configuration(res, poses[0]), recover=False)
    assert not held.any()  # without recovery q_previous never moves again


def test_out_of_limit_q_previous_has_its_own_code():
    res = make_resolver("min_space")
    poses = trocar_path(3)
    q0 = start_configuration(res, poses[0])
    bad = q0.copy()
    bad[1] = KIN.q_max[1] + 0.01
    sol = res.solve(poses[0], bad)
    assert not sol.ok and sol.code == IkStatus.Q_PREVIOUS_OUTSIDE_LIMITS and "outside the joint limits" in sol.reason
    assert np.array_equal(sol.q, bad) and sol.q is not bad  # a copy of the input, the documented hold value
    assert not res.solve(poses[0], bad, continuous=False).ok


def test_forced_limit_returns_not_ok_and_never_jumps():
    poses = trocar_path(400, center=(0.575, 0.0, 0.30), radius=0.03)
    res0 = make_resolver("joint_velocity")
    q0 = start_configuration(res0, poses[0])
    tight = LwrKinematics(q_min=np.maximum(KIN.q_min, q0 - 0.08), q_max=np.minimum(KIN.q_max, q0 + 0.08))
    res = RedundancyResolver(tight, "joint_velocity")
    Q, etas, ok = res.solve_path(poses, q0)
    assert not ok.all() and ok[:5].all()
    assert np.all(np.isfinite(Q))
    steps = np.abs(np.diff(np.vstack([q0, Q]), axis=0))
    assert np.all(steps <= KIN.qd_max * DT * (1 + 1e-9))  # held or continuous, never a jump
    assert np.all(Q >= tight.q_min) and np.all(Q <= tight.q_max)
    i = int(np.argmin(ok))
    sol = res.solve(poses[i], Q[i - 1])
    assert not sol.ok and sol.reason and np.array_equal(sol.q, Q[i - 1])


def test_teleport_and_unreachable_hold_q_previous():
    res = make_resolver("min_space")
    poses = trocar_path(3)
    q0 = start_configuration(res, poses[0])
    X = poses[0].copy()
    X[:3, 3] += [0.0, 0.05, 0.0]  # 5 cm in one tick (tip orientation kept: a bad request)
    sol = res.solve(X, q0)
    assert not sol.ok and "velocity" in sol.reason and np.array_equal(sol.q, q0)
    X[:3, 3] = [2.0, 0.0, 0.3]
    sol = res.solve(X, q0)
    assert not sol.ok and "unreachable" in sol.reason and np.array_equal(sol.q, q0)
    assert math.isfinite(sol.eta)
    sol = res.solve(poses[1], q0, continuous=False)
    assert sol.ok


def test_invalid_input_raises():
    res = make_resolver("min_space")
    X = trocar_path(2)[0]
    with pytest.raises(ValueError):
        res.solve(X * np.nan, np.zeros(7))
    with pytest.raises(ValueError):
        res.solve(X, np.zeros(6))
    with pytest.raises(ValueError):
        RedundancyResolver(KIN, "nope")
    with pytest.raises(ValueError):
        RedundancyResolver(KIN, "obstacles")
    with pytest.raises(ValueError):
        RedundancyResolver(KIN, eps_theta=0.0)
    with pytest.raises(ValueError):
        cost_function("min_space", KIN, elbow_target=[0, 0])


def test_cost_objects_evaluate_many_arm_angles():
    X = trocar_poses()[0]
    q = configs_for(X, 1)[0]
    etas = np.linspace(-1.0, 1.0, 50)
    Q = RedundancyResolver(KIN).joints(X, etas, q)
    E = KIN.elbow_circle(X).point(etas)
    for cost in (JointVelocityCost(KIN, dt=DT), JointLimitsCost(KIN), MinSpaceCost(KIN), ObstaclesCost(KIN, OBSTACLES)):
        assert np.allclose(cost.evaluate(etas, X, q), cost.from_arrays(Q, E, q), rtol=1e-12, atol=1e-12)
    e_hat = MinSpaceCost(KIN).elbow_target
    assert np.allclose(e_hat, [0, 0, KIN.d1 + KIN.d3])  # eq (10)'s elbow, on z0
    # eq (5) by hand
    v = (Q[3] - q) / DT
    assert JointVelocityCost(KIN).from_arrays(Q[3:4], E[3:4], q)[0] == pytest.approx(np.sum((v / KIN.qd_max) ** 2))


@pytest.mark.parametrize("name", list(COSTS))
def test_nelder_mead_reference_agrees(name):
    res = make_resolver(name)
    poses = trocar_path(40)
    q = start_configuration(res, poses[0])
    for X in poses[1:]:
        sol = res.solve(X, q)
        if X is poses[10] or X is poses[30]:
            nm = solve_nelder_mead(res, X, q)
            assert nm.ok
            c = res.cost.evaluate([sol.eta, nm.eta], X, q)
            assert c[0] <= c[1] + 1e-9 * max(1.0, abs(c[1]))
            assert abs(wrap(sol.eta - nm.eta)) < 1e-4
        q = sol.q


def test_pseudo_inverse_baseline_tracks_the_path():
    res = make_resolver("min_space")
    poses = trocar_path(300)
    q0 = start_configuration(res, poses[0])
    pinv = PseudoInverseIK(KIN, dt=DT, damping=1e-3)
    Q = pinv.run(q0, poses[1:])
    assert Q.shape == (299, 7)
    err = [np.linalg.norm(KIN.forward(q)[:3, 3] - X[:3, 3]) for q, X in zip(Q, poses[1:])]
    assert max(err) < 1e-4
    q = q0 + 0.01
    for _ in range(30):
        q = pinv.step(q, poses[0])
    assert np.abs(KIN.forward(q) - poses[0]).max() < 1e-8


def test_every_resolver_has_one_solve_interface_with_codes():
    """RedundancyResolver and the baselines: solve(X_BT, q_previous, continuous=True) -> IkSolution
    with an IkStatus code beside its reason; a failure holds a copy of q_previous."""
    res = make_resolver("min_space")
    poses = trocar_path(200)
    q0 = start_configuration(res, poses[0])
    far = poses[1].copy()
    far[:3, 3] = [2.0, 0.0, 0.3]
    resolvers = [res, NelderMeadResolver(res), ScipyResolver(res), PseudoInverseIK(KIN, dt=DT)]
    for r in resolvers:
        for continuous in (True, False):
            sol = r.solve(poses[1], q0, continuous=continuous)
            assert isinstance(sol, IkSolution) and sol.ok, (type(r).__name__, sol.reason)
            assert sol.code == IkStatus.OK and sol.reason == "" and np.isfinite(sol.q).all()
            assert np.abs(KIN.forward(sol.q) - poses[1]).max() < 1e-6
        bad = r.solve(far, q0)
        assert not bad.ok and bad.code != IkStatus.OK and bad.reason == REASONS[bad.code]
        assert np.array_equal(bad.q, q0) and bad.q is not q0
    assert res.solve(far, q0).code == IkStatus.TOO_FAR


@pytest.mark.parametrize("name", ["joint_velocity", "joint_limits", "obstacles"])
def test_compiled_refinement_matches_scipy_bounded_search(name):
    from vf_drake.redundancy import solve_scipy

    res = make_resolver(name)
    for X in trocar_poses()[:3]:
        q = configs_for(X, 1)[0]
        for continuous in (False, True):
            a = res.solve(X, q, continuous=continuous)
            b = solve_scipy(res, X, q, continuous=continuous)
            if not a.ok:
                continue
            c = res.cost.evaluate([a.eta, b.eta], X, q)
            assert c[0] <= c[1] + 1e-9 * max(1.0, abs(c[1]))


def test_singular_elbows_of_eqs_10_11_at_the_tip():
    res = RedundancyResolver(KIN)
    for j in (1, 5):  # q2 = 0 puts the elbow at eq (10)'s point, q6 = 0 at eq (11)'s (tip form)
        q = np.array([0.3, -0.7, -0.4, -1.4, 0.8, 1.1, 0.2])
        q[j] = 0.0
        X = KIN.forward(q)
        s = res.singularities(X)
        E = KIN.points(q).elbow
        if j == 1:
            assert s.test_13 < 1e-12 and s.min_abs_q2 < 1e-7 and s.near_2
            assert np.allclose(E, [0, 0, KIN.d1 + KIN.d3], atol=1e-12)
            assert abs(wrap(s.eta_2 - KIN.arm_angle(q))) < 1e-7
        else:
            assert s.test_14 < 1e-12 and s.min_abs_q6 < 1e-7 and s.near_6
            assert np.allclose(E, X[:3, 3] - (KIN.d5 + KIN.d7 + KIN.tool_length) * X[:3, 2], atol=1e-12)
            assert abs(wrap(s.eta_6 - KIN.arm_angle(q))) < 1e-7
        assert res.solve(X, q, continuous=False).ok  # away from the zone
        sol = res.solve(X, q)  # inside the hard zone: no admissible arm angle within one tick
        assert not sol.ok and np.array_equal(sol.q, q)


def test_paper_exclusion_mode_follows_a_path():
    res = make_resolver("joint_limits", exclusion="paper")
    poses = trocar_path(300, **PATHS["nominal"])
    q0 = start_configuration(res, poses[0])
    Q, etas, ok = res.solve_path(poses, q0)
    assert ok.all()
    assert np.all(np.abs(np.diff(np.vstack([q0, Q]), axis=0)) <= KIN.qd_max * DT * (1 + 1e-9))


def test_solve_path_start_global_and_unreachable_intervals():
    res = make_resolver("min_space")
    poses = trocar_path(50)
    seed = configs_for(poses[0], 1)[0]
    q_far = seed + np.array([0.3, 0.0, -0.3, 0.0, 0.2, 0.0, 0.2])  # same branch, far from poses[0]
    Q, etas, ok = res.solve_path(poses, q_far, recover=False)
    assert not ok.any() and np.allclose(Q, q_far)  # a continuous solve never jumps to the path
    Q, etas, ok = res.solve_path(poses, q_far)  # it steps toward it within the velocity limits
    assert not ok[0] and ok[-1] and np.all(np.abs(np.diff(np.vstack([q_far, Q]), axis=0)) <= KIN.qd_max * DT * (1 + 1e-9))
    Q, etas, ok = res.solve_path(poses, q_far, start_global=True)
    assert ok.all()
    X = poses[0].copy()
    X[:3, 3] = [2.0, 0.0, 0.3]
    assert res.feasible_intervals(X, seed) == [] and res.admissible_intervals(X, seed) == []


@pytest.mark.parametrize("name", ["min_space", "joint_velocity"])
def test_the_acceleration_window_bounds_every_step(name):
    """RedundancyResolver(acceleration_limits=...): a continuous solve given dq_previous keeps each
    joint's step within kinematics.step_window (stop=False: within a_max dt^2 of the previous step
    both ways; stop=True: the joint guard's window); without dq_previous it is the resolver without
    them, bit for bit (the benches' paths)."""
    from vf_drake.kinematics import step_window

    acc = np.full(7, 20.0)
    res, plain = make_resolver(name, acceleration_limits=acc), make_resolver(name)
    poses = trocar_path(120, center=(0.58, -0.02, 0.30), radius=0.02)
    q = start_configuration(res, poses[0])
    for X in poses[::7]:
        a, b = res.solve(X, q), plain.solve(X, q)
        assert a.ok == b.ok and np.array_equal(a.q, b.q)
    dq, solved = np.zeros(7), 0
    for X in poses[1:]:
        for stop in (False, True):
            sol = res.solve(X, q, dq_previous=dq, stop=stop)
            if sol.ok:
                break
        if not sol.ok:
            sol = res.approach(X, q, dq_previous=dq)
        w = step_window(dq, KIN.qd_max * DT, acc * DT * DT, stop, np.empty((2, 7)))
        step = sol.q - q
        assert np.all(step >= w[0] - 1e-12) and np.all(step <= w[1] + 1e-12)
        solved += sol.ok
        q, dq = sol.q, step
    assert solved >= 0.9 * (len(poses) - 1)
