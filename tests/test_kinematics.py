"""Tests of vf_drake.kinematics: forward kinematics, Jacobian, closed-form arm-angle IK (eqs 2-4)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vf_drake.kinematics import (
    D_BS, D_EW, D_SE, D_WF, Q_MAX, REASONS, IkStatus, LwrKinematics, brake_within_limits, scaled_step,
)

KIN = LwrKinematics()
RNG_SEED = 20131103


def random_q(rng, n, margin=0.0):
    return rng.uniform(-Q_MAX + margin, Q_MAX - margin, size=(n, 7))


def test_zero_configuration_is_stretched_up():
    X = KIN.forward(np.zeros(7))
    np.testing.assert_allclose(X[:3, :3], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(X[:3, 3], [0, 0, D_BS + D_SE + D_EW + D_WF + 0.6], atol=1e-15)
    pts = KIN.points(np.zeros(7))
    np.testing.assert_allclose(pts.shoulder, [0, 0, 0.3105])
    np.testing.assert_allclose(pts.elbow, [0, 0, 0.7105])
    np.testing.assert_allclose(pts.wrist, [0, 0, 1.1005])
    np.testing.assert_allclose(pts.flange, [0, 0, 1.1785])


def test_joint_axes_signs():
    # Joint 2 about -y: a positive q2 tilts the upper arm toward -x.
    assert KIN.points(np.array([0, 0.3, 0, 0, 0, 0, 0])).elbow[0] < 0
    # Joint 4 about +y: a positive q4 tilts the forearm toward +x.
    assert KIN.points(np.array([0, 0, 0, 0.3, 0, 0, 0])).wrist[0] > 0
    # Joint 6 about -y.
    assert KIN.points(np.array([0, 0, 0, 0, 0, 0.3, 0])).tip[0] < 0


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(RNG_SEED)
    for q in random_q(rng, 50):
        J = KIN.jacobian(q)
        h = 1e-7
        X0 = KIN.forward(q)
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            X1 = KIN.forward(q + dq)
            v = (X1[:3, 3] - X0[:3, 3]) / h
            dR = (X1[:3, :3] - X0[:3, :3]) / h @ X0[:3, :3].T
            w = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
            np.testing.assert_allclose(J[3:, i], v, atol=1e-5)
            np.testing.assert_allclose(J[:3, i], w, atol=1e-5)


def test_ik_round_trip_10000_poses():
    rng = np.random.default_rng(RNG_SEED)
    Q = random_q(rng, 10000)
    X = KIN.forward_batch(Q)
    etas = np.array([KIN.arm_angle(q) for q in Q])
    near = Q + rng.normal(0.0, 1e-3, Q.shape)
    q_ik, ok, status = KIN.inverse_batch(X, etas, near)
    assert ok.all(), f"{(~ok).sum()} failures, statuses {set(status[~ok])}"
    assert np.isfinite(q_ik).all()
    err = np.abs(KIN.forward_batch(q_ik) - X).max()
    assert err <= 1e-10
    # q_near near the sampled configuration recovers it.
    assert np.abs(q_ik - Q).max() < 1e-6
    # arm_angle(inverse(X, e).q) == e
    eta_back = np.array([KIN.arm_angle(q) for q in q_ik])
    assert np.abs(np.angle(np.exp(1j * (eta_back - etas)))).max() < 1e-9


def test_single_inverse_matches_batch_and_limits():
    rng = np.random.default_rng(1)
    for q in random_q(rng, 200):
        X = KIN.forward(q)
        for eta in np.linspace(-math.pi, math.pi, 9):
            sol = KIN.inverse(X, eta)
            qb, okb, _ = KIN.inverse_batch(X, eta)
            assert sol.ok == okb[0]
            np.testing.assert_array_equal(sol.q, qb[0])
            assert np.isfinite(sol.q).all()
            if sol.ok:
                assert KIN.within_limits(sol.q)
                assert np.abs(KIN.forward(sol.q) - X).max() <= 1e-10
                assert abs(math.remainder(KIN.arm_angle(sol.q) - eta, 2 * math.pi)) < 1e-9
                assert sol.reason == ""
            else:
                assert sol.reason


def test_ik_branch_nearest_q_near():
    """All eight branches of a pose are found, each when q_near is near it."""
    q = np.array([0.3, 0.5, -0.4, 1.0, 0.2, 0.6, 0.1])
    X = KIN.forward(q)
    eta = KIN.arm_angle(q)
    branches = []
    for b in range(8):
        qb = q.copy()
        if b & 1:
            qb[[0, 2]] += math.pi
            qb[1] *= -1
        if b & 2:
            qb[[2, 4]] += math.pi
            qb[3] *= -1
        if b & 4:
            qb[[4, 6]] += math.pi
            qb[5] *= -1
        qb = np.angle(np.exp(1j * qb))
        branches.append(qb)
        # Each branch has the same pose and arm angle.
        np.testing.assert_allclose(KIN.forward(qb), X, atol=1e-12)
        assert abs(math.remainder(KIN.arm_angle(qb) - eta, 2 * math.pi)) < 1e-9
    for qb in branches:
        if KIN.within_limits(qb):
            sol = KIN.inverse(X, eta, q_near=qb)
            assert sol.ok
            np.testing.assert_allclose(sol.q, qb, atol=1e-9)


def test_singular_shoulder_and_wrist_are_exact():
    """q2 = 0 (shoulder aligned) and q6 = 0 (wrist aligned) still give exact solutions."""
    for q in (np.array([0.4, 0.0, -0.3, 1.2, 0.5, 0.7, 0.2]), np.array([0.4, 0.6, -0.3, 1.2, 0.5, 0.0, 0.2])):
        X = KIN.forward(q)
        sol = KIN.inverse(X, KIN.arm_angle(q), q_near=q)
        assert sol.ok
        assert np.abs(KIN.forward(sol.q) - X).max() <= 1e-10
        np.testing.assert_allclose(sol.q, q, atol=1e-7)


def _pose(p, R=np.eye(3)):
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p
    return X


def test_unreachable_poses_report_reasons():
    down = np.diag([1.0, -1.0, -1.0])
    far = KIN.inverse(_pose([1.6, 0.0, 0.3], down), 0.0)
    assert not far.ok and "farther" in far.reason and np.isfinite(far.q).all()
    # Wrist at the shoulder: tip = S + (tool + d7) z7 with z7 down means the wrist is at S.
    near = KIN.inverse(_pose([0.0, 0.0, D_BS - 0.678], down), 0.0)
    assert not near.ok and "near" in near.reason and np.isfinite(near.q).all()
    # Stretched arm: the circle has zero radius.
    stretched = KIN.inverse(KIN.forward(np.zeros(7)), 0.0)
    assert not stretched.ok and "stretched" in stretched.reason
    # Reachable geometrically, but only outside the joint limits (q6 would be ~180 deg).
    up_and_back = _pose([0.0, 0.0, D_BS + D_SE + D_EW - D_WF - 0.6 - 0.05], np.eye(3))
    q, ok, status = KIN.inverse_batch(up_and_back, np.linspace(-3, 3, 31))
    assert not ok.any() and np.isfinite(q).all()


def test_failed_inverse_never_looks_like_a_pose():
    """ok=False: q is q_near held, or without q_near finite and beyond every joint's limit (never
    the zero configuration, the arm straight up); code is the IkStatus of the reason."""
    down = np.diag([1.0, -1.0, -1.0])
    far_X = _pose([1.6, 0.0, 0.3], down)
    far = KIN.inverse(far_X, 0.0)
    assert not far.ok and far.code == IkStatus.TOO_FAR and far.reason == REASONS[far.code]
    assert np.isfinite(far.q).all() and np.all(far.q > KIN.q_max) and not KIN.within_limits(far.q)
    q_near = np.array([0.1, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0])
    held = KIN.inverse(far_X, 0.0, q_near)
    assert not held.ok and np.array_equal(held.q, q_near) and held.q is not q_near
    q, ok, status = KIN.inverse_batch(np.stack([far_X, KIN.forward(q_near)]), [0.0, KIN.arm_angle(q_near)])
    assert list(ok) == [False, True] and np.all(q[0] > KIN.q_max) and np.allclose(q[1], q_near)
    good = KIN.inverse(KIN.forward(q_near), KIN.arm_angle(q_near), q_near)
    assert good.ok and good.code == IkStatus.OK == 0 and good.reason == ""


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.full((4, 4), np.nan), "NaN"),
        (np.eye(3), "shape"),
        (np.diag([1.0, 1.0, 2.0, 1.0]), "orthonormal"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "reflection"),
        (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1.0]]), "last row"),
    ],
)
def test_invalid_pose_raises(bad, message):
    with pytest.raises(ValueError, match=message):
        KIN.inverse(bad, 0.0)


def test_invalid_inputs_raise():
    X = KIN.forward(np.full(7, 0.3))
    with pytest.raises(ValueError):
        KIN.inverse(X, float("nan"))
    with pytest.raises(ValueError):
        KIN.inverse(X, 0.0, q_near=np.zeros(6))
    with pytest.raises(ValueError):
        KIN.forward(np.array([0, 0, 0, np.inf, 0, 0, 0]))
    with pytest.raises(ValueError):
        KIN.forward(np.zeros(6))
    with pytest.raises(ValueError):
        KIN.inverse_batch(np.stack([X, X]), np.zeros(3))
    with pytest.raises(ValueError):
        LwrKinematics(tool_length=-1.0)


def test_elbow_circle_eq_3():
    q = np.array([0.2, 0.7, 0.1, 1.1, -0.3, 0.5, 0.0])
    X = KIN.forward(q)
    c = KIN.elbow_circle(X)
    pts = KIN.points(q)
    dsw = np.linalg.norm(pts.wrist - pts.shoulder)
    k = (dsw**2 + D_SE**2 - D_EW**2) / (2 * dsw)
    assert c.radius == pytest.approx(math.sqrt(D_SE**2 - k**2), abs=1e-12)
    np.testing.assert_allclose(c.center, pts.shoulder + k * c.z_c, atol=1e-12)
    np.testing.assert_allclose(c.point(KIN.arm_angle(q)), pts.elbow, atol=1e-12)
    # Every point of the circle is d3 from S and d5 from W.
    E = c.point(np.linspace(-3, 3, 50))
    np.testing.assert_allclose(np.linalg.norm(E - pts.shoulder, axis=1), D_SE, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(E - pts.wrist, axis=1), D_EW, atol=1e-12)


def test_reference_vector_fallback_is_finite():
    """Wrist straight above the shoulder: the z0 reference is parallel to z_c; x0 takes over."""
    q = np.array([0.0, 0.5, 0.0, 0.0, 0.0, 0.3, 0.0])
    q[3] = q[1] + math.asin(D_SE * math.sin(q[1]) / D_EW)  # forearm brings W back above S
    pts = KIN.points(q)
    assert np.linalg.norm(np.cross(pts.wrist - pts.shoulder, [0, 0, 1])) < 1e-12
    X = KIN.forward(q)
    eta = KIN.arm_angle(q)
    sol = KIN.inverse(X, eta, q_near=q)
    assert sol.ok and np.isfinite(sol.q).all()
    assert np.abs(KIN.forward(sol.q) - X).max() <= 1e-10


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-2.9, 2.9), min_size=7, max_size=7), st.floats(-math.pi, math.pi))
def test_inverse_never_returns_nan(qs, eta):
    q = np.clip(np.array(qs), -Q_MAX, Q_MAX)
    sol = KIN.inverse(KIN.forward(q), eta)
    assert np.isfinite(sol.q).all()
    if sol.ok:
        assert np.abs(KIN.forward(sol.q) - KIN.forward(q)).max() <= 1e-10


def _ramp_to_a_stop(start, dq0, moving, lo, hi, accel, ticks=60):
    """A ramp as the station's interpolation runs it (RampPlanner): a target moving from `start`
    by dq0 per tick for `moving` ticks and then stopping at once; a target step reachable within
    the acceleration limit is taken whole (braked for the limits), otherwise scaled_step's ramp.
    Returns the commands and steps of `ticks` ticks."""
    q, dq, Q, S = start.copy(), dq0.copy(), [], [dq0.copy()]
    inf = np.full(q.size, np.inf)
    for k in range(ticks):
        target = start + min(k + 1, moving) * dq0
        e = target - q
        if np.all(np.abs(e - dq) <= accel):
            dq = e.copy()
            brake_within_limits(q, dq, lo, hi, accel)
        else:
            dq, _ = scaled_step(q, dq, target, lo, hi, inf, accel, np.inf, True)
        q = q + dq
        Q.append(q.copy())
        S.append(dq.copy())
    return np.array(Q), np.array(S)


def test_ramp_brakes_for_a_position_limit_all_joints_together():
    """A ramp following a target that moves at 0.26 rad/s (joint 4) toward its limit and stops at
    once 0.005 deg inside it (an IK hold next to the limit): the ramp's momentum alone carries it
    beyond; braked by brake_within_limits (in the whole step and in scaled_step's ramp) it stops
    within the limit, its steps shrink by at most a_max T^2, and the other joint, far from its
    limit, is braked by the same factor (the step keeps its direction, so the instrument keeps its
    trocar), then it settles on the target."""
    T, a = 0.004, 20.0
    accel = np.full(2, a * T * T)
    hi = np.array([np.radians(120.0), 3.0])
    lo = -hi
    dq0 = np.array([0.26, -0.13]) * T
    stop = np.array([hi[0] - np.radians(0.005), 0.0])
    start = stop - 20 * dq0
    free = np.full(2, np.inf)
    Q, _ = _ramp_to_a_stop(start, dq0, 20, -free, free, accel)
    assert Q[:, 0].max() > hi[0] + np.radians(0.05)  # what the braking prevents
    Q, S = _ramp_to_a_stop(start, dq0, 20, lo, hi, accel)
    assert Q[:, 0].max() <= hi[0]
    assert np.all(np.abs(np.diff(S, axis=0)) <= accel * (1 + 1e-9))
    moving = np.abs(S[:, 0]) > 1e-3 * abs(dq0[0])
    np.testing.assert_allclose(S[moving, 1] / S[moving, 0], dq0[1] / dq0[0], rtol=1e-5)
    np.testing.assert_allclose(Q[-1], stop, atol=1e-9)


def test_brake_within_limits():
    """Far from a limit the step is untouched; toward a near limit every joint is scaled by one
    factor to the braking step b(d) = A (sqrt(1 + 2 d / A) - 1); a joint on its limit is stopped
    alone; away from a limit (or back from beyond it) nothing is braked; without an acceleration
    limit the step is at most the distance left."""
    A = np.full(3, 1e-3)
    lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    step = np.array([0.01, -0.02, 0.005])
    s = step.copy()
    assert not brake_within_limits(np.zeros(3), s, lo, hi, A)
    np.testing.assert_array_equal(s, step)
    q = np.array([1.0 - 0.002, 0.0, 0.0])  # joint 0 2 mrad from its upper limit
    s = step.copy()
    assert brake_within_limits(q, s, lo, hi, A)
    b = 1e-3 * (math.sqrt(1.0 + 2.0 * 0.002 / 1e-3) - 1.0)
    np.testing.assert_allclose(s, step * b / step[0], rtol=1e-12)
    s = -step.copy()  # moving away from that limit: untouched
    assert not brake_within_limits(q, s, lo, hi, A)
    np.testing.assert_array_equal(s, -step)
    q = np.array([1.0, 0.0, 0.0])  # on the limit, pushing: that joint stopped, the others move on
    s = step.copy()
    assert brake_within_limits(q, s, lo, hi, A)
    np.testing.assert_array_equal(s, [0.0, step[1], step[2]])
    q = np.array([1.01, 0.0, 0.0])  # beyond it: it may move back only
    s = np.array([-0.005, 0.0, 0.0])
    assert not brake_within_limits(q, s, lo, hi, A)
    q = np.array([1.0 - 2e-4, 0.0, 0.0])  # a step landing on the limit that can stop at once
    s = np.array([hi[0] - q[0], 0.01, 0.0])
    assert not brake_within_limits(q, s, lo, hi, A)
    s = np.array([hi[0] - q[0] + 1e-12, 0.01, 0.0])  # over it by rounding: capped alone
    assert brake_within_limits(q, s, lo, hi, A)
    np.testing.assert_array_equal(s, [hi[0] - q[0], 0.01, 0.0])
    s = step.copy()
    brake_within_limits(np.array([0.995, 0.0, 0.0]), s, lo, hi, np.full(3, np.inf))
    np.testing.assert_allclose(s, step * 0.005 / step[0], rtol=1e-12)
