"""Force law (9) and the guidance / forbidden-region fixtures."""

import numpy as np
import pytest

from vf_drake.fixtures import (
    ForbiddenRegionFixture,
    GuidanceFixture,
    VirtualFixtures,
    force_derivative,
    force_magnitude,
)
from vf_drake.surface import ClosestPoint

PARAMS = [(4.0, 0.04), (2.0, 0.02), (6.0, 0.06), (1.0, 0.1)]


@pytest.mark.parametrize("f_max,d_f", PARAMS)
def test_force_law_landmarks(f_max, d_f):
    assert force_magnitude(0.0, f_max, d_f) == 0.0
    assert force_magnitude(d_f, f_max, d_f) == pytest.approx(f_max, rel=1e-12)
    h = 1e-9 * d_f
    slope = force_magnitude(h, f_max, d_f) / h
    assert slope == pytest.approx(4 * f_max / (3 * d_f), rel=1e-6)
    assert force_derivative(0.0, f_max, d_f) == pytest.approx(4 * f_max / (3 * d_f))
    assert force_magnitude(3.4 * d_f, f_max, d_f) == pytest.approx(0.1 * f_max, rel=0.01)
    d = np.linspace(0, 20 * d_f, 20001)
    f = force_magnitude(d, f_max, d_f)
    assert np.all(f <= f_max * (1 + 1e-12)) and np.all(f >= 0)
    assert np.argmax(f) == pytest.approx(np.searchsorted(d, d_f), abs=1)


def test_force_law_c1_and_derivative():
    d = np.linspace(0, 0.3, 3001)
    h = 1e-7
    num = (force_magnitude(d + h) - force_magnitude(d)) / h
    assert np.allclose(num, force_derivative(d), atol=1e-3)
    assert force_derivative(0.04) == pytest.approx(0.0, abs=1e-9)


def test_force_law_extremes_and_validation():
    assert force_magnitude(1e300) == 0.0
    assert np.isfinite(force_magnitude(np.array([0.0, 1e-300, 1e300]))).all()
    for bad in (dict(delta=-1e-3), dict(delta=np.nan), dict(delta=np.inf)):
        with pytest.raises(ValueError):
            force_magnitude(bad["delta"])
    for f_max, d_f in ((-1, 0.04), (4, 0), (4, -0.01), (np.nan, 0.04), (4, np.inf)):
        with pytest.raises(ValueError):
            force_magnitude(0.01, f_max, d_f)


def _cp(point, normal=(0, 0, 1), sd=0.0, inside=True):
    point = np.asarray(point, float)
    return ClosestPoint(point, abs(sd), sd, np.asarray(normal, float), inside,
                        np.zeros(4), np.zeros(2), False)


def test_guidance_direction_and_magnitude():
    g = GuidanceFixture()
    assert (g.f_max, g.d_f, g.damping) == (4.0, 0.04, 0.0)
    p = np.array([0.5, 0.0, 0.25])
    q = np.array([0.5, 0.0, 0.21])
    f = g.force(p, _cp(q, sd=0.04))
    assert np.allclose(f, [0, 0, -4.0])
    f2 = g.force(p, q)  # plain point form
    assert np.allclose(f, f2)
    # on the surface: finite, zero
    assert np.array_equal(g.force(q, _cp(q)), np.zeros(3))
    assert np.all(np.isfinite(g.force(q + 1e-13, q)))


def test_guidance_damping_and_bounds():
    g = GuidanceFixture(damping=20.0)
    p = np.array([0.0, 0.0, 0.02])
    q = np.zeros(3)
    f0 = GuidanceFixture().force(p, q)
    # moving toward the surface (v along u): damping opposes, the force gets smaller
    f = g.force(p, q, v_BT=[0, 0, -0.05])
    assert np.linalg.norm(f) < np.linalg.norm(f0)
    assert np.allclose(f, f0 + [0, 0, 20 * 0.05])
    # huge velocity: bounded by the limit
    f = g.force(p, q, v_BT=[0, 0, 1e6])
    assert np.linalg.norm(f) <= g.force_limit + 1e-12
    assert np.allclose(g.force(p, q, v_BT=None), f0)
    off = GuidanceFixture(guide_outside=False)
    assert np.array_equal(off.force(p, _cp(q, inside=False)), np.zeros(3))


def test_forbidden_region():
    fr = ForbiddenRegionFixture(stiffness=1000.0, f_max=3.0)
    q = np.zeros(3)
    assert np.array_equal(fr.force([0, 0, 0.01], _cp(q, sd=0.01)), np.zeros(3))
    assert np.array_equal(fr.force(q, _cp(q, sd=0.0)), np.zeros(3))
    f = fr.force([0, 0, -0.001], _cp(q, sd=-0.001))
    assert np.allclose(f, [0, 0, 1.0])
    f = fr.force([0, 0, -0.1], _cp(q, sd=-0.1))
    assert np.allclose(f, [0, 0, 3.0])
    with pytest.raises(ValueError):
        fr.force([0, 0, 0], q)  # needs a ClosestPoint


def test_virtual_fixtures_sum_and_default_off():
    vf = VirtualFixtures()
    assert vf.forbidden is None
    q = np.zeros(3)
    p = np.array([0, 0, -0.005])
    assert np.allclose(vf.force(p, _cp(q, sd=-0.005)), GuidanceFixture().force(p, q))
    vf2 = VirtualFixtures(forbidden=ForbiddenRegionFixture(stiffness=1e5, f_max=4.0))
    f = vf2.force(p, _cp(q, sd=-0.005))
    assert f[2] > 4.0 and np.linalg.norm(f) <= vf2.force_limit


@pytest.mark.parametrize(
    "kwargs",
    [dict(f_max=-1), dict(d_f=0), dict(damping=-0.1), dict(f_max=np.nan), dict(d_f=np.inf)],
)
def test_guidance_validation(kwargs):
    with pytest.raises(ValueError):
        GuidanceFixture(**kwargs)


def test_force_input_validation():
    g = GuidanceFixture()
    with pytest.raises(ValueError):
        g.force([0, 0], [0, 0, 0])
    with pytest.raises(ValueError):
        g.force([0, 0, np.nan], [0, 0, 0])
    with pytest.raises(ValueError):
        g.force([0, 0, 0], [0, 0, np.inf])
    with pytest.raises(ValueError):
        g.force([0, 0, 0], [0, 0, 1], v_BT=[1, 2])
    with pytest.raises(ValueError):
        ForbiddenRegionFixture(stiffness=-1)


# --- the slave-side forbidden region ------------------------------------------------------------


@pytest.fixture(scope="module")
def region():
    from vf_drake.fixtures import ForbiddenRegion
    from vf_drake.scenario import load_scenario
    from vf_drake.task import control_points
    from vf_drake.surface import reconstruct
    from vf_drake.trocar import TrocarConstraint

    s = load_scenario()
    return ForbiddenRegion(reconstruct(control_points(s)), TrocarConstraint(np.asarray(s.trocar.p_BC)),
                           max_penetration=0.002, workspace_radius=0.25)


@pytest.mark.parametrize("p", [[0.6, 0.0, 0.2], [0.6, 0.0, -2.0], [0.62, 0.05, 0.25], [0.58, -0.09, 0.1],
                               [0.54, 0.0, 0.20], [1.5, 0.0, 0.3], [0.5, 0.0, -1e6]])
def test_forbidden_region_retracts_along_the_axis_to_the_bound(region, p):
    p = np.asarray(p, dtype=float)
    q, moved = region.limit(p)
    assert moved
    c = region.trocar.p_BC
    u, v = (p - c) / np.linalg.norm(p - c), (q - c) / np.linalg.norm(q - c)
    np.testing.assert_allclose(u, v, atol=1e-12)  # on the same instrument axis (eq 1 kept)
    assert region.depth_below(q)[0] <= 0.002 + 1e-9
    assert np.linalg.norm(q - c) <= 0.25 + 1e-12
    # the deepest such point: a little further along the axis breaks a bound
    further = q + 1e-4 * u
    assert region.depth_below(further)[0] > 0.002 or np.linalg.norm(further - c) > 0.25


def test_forbidden_region_passes_allowed_references_unchanged(region):
    S = region.surface
    just_under = S.closest_point(np.array([0.58, 0.05, 0.35])).point - 0.001 * S.R_BP[:, 2]
    for p in ([0.6, 0.0, 0.30], just_under, [0.55, 0.0, 0.33]):  # 1 mm under: allowed
        p = np.asarray(p, dtype=float)
        q, moved = region.limit(p)
        assert not moved and np.array_equal(q, p)
    with pytest.raises(ValueError, match="p_BT"):
        region.limit([np.nan, 0, 0])
    with pytest.raises(ValueError, match="max_penetration"):
        type(region)(region.surface, region.trocar, max_penetration=-1.0)


def test_forbidden_region_depth_is_the_surface_height_inside_the_hull(region):
    S = region.surface
    cp = S.closest_point(np.array([0.6, 0.0, 0.35]))
    below = cp.point - 0.005 * S.R_BP[:, 2]  # 5 mm under the surface along the plane normal
    assert region.depth_below(below)[0] == pytest.approx(0.005, abs=1e-6)
