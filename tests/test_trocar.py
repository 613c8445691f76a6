"""Tests of vf_drake.trocar: eq (1), its reference axis, insertion checks and the master mapping."""

import math

import numpy as np
import pytest

from vf_drake.trocar import MasterMapping, TrocarConstraint, limit_step, rcm_error, rotation_between, rot_z

P_BC = np.array([0.50, 0.0, 0.40])


def circle_under_trocar(n=720, radius=0.04, depth=0.12):
    th = np.linspace(0.0, 2 * math.pi, n)
    return P_BC + np.stack([0.075 + radius * np.cos(th), radius * np.sin(th), -depth * np.ones(n)], axis=1)


def test_axis_passes_through_trocar():
    tc = TrocarConstraint(P_BC)
    rng = np.random.default_rng(0)
    for _ in range(2000):
        p = P_BC + np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), -rng.uniform(0.08, 0.2)])
        tp = tc.tip_pose(p, rng.uniform(-3, 3))
        assert tp.ok
        X = tp.X_BT
        np.testing.assert_allclose(X[:3, 3], p, atol=0)
        # The instrument axis z7 through the tip passes through the trocar.
        assert rcm_error(X[:3, 3] - 0.6 * X[:3, 2], X[:3, 3], P_BC) <= 1e-12
        R = X[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


def test_eq1_with_z0_reference_is_the_paper():
    """With n = z0, R = R_a(alpha) R_z(psi), alpha = atan2(|z0 x z7|, z0.z7), a = z0 x z7 / |.|."""
    tc = TrocarConstraint(P_BC, reference_axis=(0.0, 0.0, 1.0))
    p = P_BC + np.array([0.03, -0.02, 0.1])  # above the trocar: z7 within the cone of +z0
    tp = tc.tip_pose(p, 0.4)
    z7 = (p - P_BC) / np.linalg.norm(p - P_BC)
    z0 = np.array([0.0, 0.0, 1.0])
    cross = np.cross(z0, z7)
    alpha = math.atan2(np.linalg.norm(cross), z0 @ z7)
    a = cross / np.linalg.norm(cross)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    R_a = np.eye(3) + math.sin(alpha) * K + (1 - math.cos(alpha)) * K @ K
    np.testing.assert_allclose(tp.X_BT[:3, :3], R_a @ rot_z(0.4), atol=1e-14)


def test_orientation_continuous_along_a_circle():
    tc = TrocarConstraint(P_BC)
    R = np.array([tc.tip_pose(p, 0.2).X_BT[:3, :3] for p in circle_under_trocar()])
    step = np.linalg.norm(np.diff(R, axis=0), axis=(1, 2))
    # 720 samples of a 4 cm circle at 12 cm depth: smooth, no flip anywhere.
    assert step.max() < 0.01
    assert step.max() / np.median(step) < 1.5


def test_default_axis_smooth_where_paper_eq1_degenerates():
    """Straight down is z7 = -z0, where eq (1) with z0 is undefined; the default axis is smooth there."""
    tc = TrocarConstraint(P_BC)
    tp = tc.tip_pose(P_BC + np.array([0.0, 0.0, -0.1]), 0.0)
    assert tp.ok and np.allclose(tp.X_BT[:3, 2], [0, 0, -1])
    with pytest.raises(ValueError, match="opposite"):
        rotation_between(np.array([0, 0, 1.0]), np.array([0, 0, -1.0]))


def test_roll_is_recovered():
    tc = TrocarConstraint(P_BC)
    for psi in np.linspace(-3.0, 3.0, 13):
        tp = tc.tip_pose(P_BC + np.array([0.05, 0.02, -0.1]), psi)
        assert tc.roll(tp.X_BT[:3, :3]) == pytest.approx(psi, abs=1e-12)


def test_insertion_checks():
    tc = TrocarConstraint(P_BC, min_depth=0.02)
    shallow = tc.tip_pose(P_BC + np.array([0.0, 0.0, -0.01]), 0.0)
    assert not shallow.ok and "too close" in shallow.reason and shallow.X_BT is None
    outside = tc.tip_pose(P_BC + np.array([0.0, 0.0, 0.05]), 0.0)
    assert not outside.ok and "wrong side" in outside.reason
    sideways = tc.tip_pose(P_BC + np.array([0.3, 0.0, -0.03]), 0.0)
    assert not sideways.ok and "cone" in sideways.reason


def test_invalid_inputs():
    with pytest.raises(ValueError):
        TrocarConstraint([0.5, 0.0])
    with pytest.raises(ValueError):
        TrocarConstraint(P_BC, reference_axis=(0, 0, 0))
    with pytest.raises(ValueError):
        TrocarConstraint(P_BC, min_depth=-1)
    tc = TrocarConstraint(P_BC)
    with pytest.raises(ValueError):
        tc.tip_pose([np.nan, 0, 0], 0.0)
    with pytest.raises(ValueError):
        tc.tip_pose(P_BC, float("inf"))
    with pytest.raises(ValueError):
        MasterMapping(scale=0.0)
    with pytest.raises(ValueError):
        MasterMapping(R_BM=np.diag([1.0, 1.0, 2.0]))


def test_master_mapping_scale_registration_and_clutch():
    R_BM = rotation_between(np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
    m = MasterMapping(scale=0.5, R_BM=R_BM, p_offset=np.array([0.5, 0.0, 0.3]))
    np.testing.assert_allclose(m.to_slave([0.02, 0, 0]), [0.5, 0.01, 0.3], atol=1e-15)
    np.testing.assert_allclose(m.force_to_master([0, 2.0, 0], force_scale=0.5), [1.0, 0, 0], atol=1e-15)
    # Clutch: the master moves 3 cm while the slave holds; re-registering leaves no jump.
    held = m.to_slave([0.0, 0.0, 0.0])
    moved = np.array([0.03, 0.0, 0.0])
    m2 = m.with_offset(m.reregister(held, moved))
    np.testing.assert_allclose(m2.to_slave(moved), held, atol=1e-15)


def test_limit_step():
    p = limit_step([0, 0, 0], [1.0, 0, 0], 0.001)
    np.testing.assert_allclose(p, [0.001, 0, 0])
    np.testing.assert_allclose(limit_step([0, 0, 0], [0.0005, 0, 0], 0.001), [0.0005, 0, 0])


def test_frame_rcm_error_is_rcm_error_of_the_tip_frame():
    from vf_drake.kinematics import LwrKinematics
    from vf_drake.trocar import frame_rcm_error

    kin, rng = LwrKinematics(), np.random.default_rng(3)
    p_BC = np.array([0.5, 0.0, 0.4])
    for _ in range(20):
        q = rng.uniform(-1.0, 1.0, 7)
        tf = kin.tip_frame(q, np.empty(15))
        assert frame_rcm_error(tf, p_BC) == pytest.approx(rcm_error(tf[3:6], tf[:3], p_BC), abs=1e-12)
    assert frame_rcm_error(np.full(15, np.nan), p_BC) == np.inf
