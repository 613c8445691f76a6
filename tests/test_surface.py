"""eABOS surface reconstruction and the warm-started closest point (Sec. II-D)."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from vf_drake.surface import NO_HINT, patch_height, reconstruct, sample_patch
from vf_drake.surface.samples import dense_samples


@pytest.fixture(scope="module")
def points():
    return sample_patch()


@pytest.fixture(scope="module")
def surface(points):
    return reconstruct(points)


def test_sample_patch_default():
    p = sample_patch()
    assert p.shape == (33, 3)
    assert np.array_equal(p, sample_patch())
    c = p.mean(axis=0)
    assert np.allclose(c[:2], [0.55, 0.0], atol=0.02)
    assert 0.12 < np.ptp(p[:, 0]) < 0.16 and 0.005 < np.ptp(p[:, 2]) < 0.03
    assert np.allclose(p[:, 2] - 0.20, patch_height(p[:, :2] - [0.55, 0.0]))


def test_passes_near_control_points(surface, points):
    assert np.max(np.abs(surface.residuals)) < 0.5e-3
    for p in points:
        cp = surface.closest_point(p)
        assert cp.distance < 0.5e-3


def test_surface_close_to_sampled_shape(surface):
    uv, _ = surface.mesh()
    true = 0.20 + patch_height(uv[:, :2] - [0.55, 0.0])
    # 33 points of a 15 cm patch: a few mm between them at most
    assert np.max(np.abs(uv[:, 2] - true)) < 3e-3


def test_grid_struct_and_visualiser_api(surface, points):
    nu, nv = surface.shape
    assert surface.nodes.shape == (nu, nv, 3) and surface.normals.shape == (nu, nv, 3)
    assert np.allclose(np.linalg.norm(surface.normals, axis=2), 1.0)
    assert np.all(surface.normals[..., 2] > 0)  # toward +z of B
    # grid neighbours are surface neighbours: adjacent nodes are about one step apart
    d = np.linalg.norm(np.diff(surface.nodes, axis=0), axis=2)
    assert np.all(d < 1.5 * surface.step[0])
    assert surface.node_inside.any() and not surface.node_inside.all()
    assert np.array_equal(surface.control_points, points)
    R = surface.R_BP
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(surface.X_BP[:3, :3], R) and R[2, 2] > 0
    assert surface.hull_B.shape[1] == 3 and len(surface.hull_uv) == len(surface.hull_B)
    V, F = surface.mesh()
    assert V.shape[1] == 3 and F.shape[1] == 3 and F.max() < len(V)
    assert np.all(np.isfinite(V))
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert np.all(n[:, 2] > 0)  # counter-clockwise seen from above
    uv = surface.to_plane(V)[:, :2]
    assert np.all(uv @ surface.patch.hull.normals.T - surface.patch.hull.offsets <= 1e-9)  # the mesh ends at the hull


def test_c1_across_cells(surface):
    """Value and gradient continuity across cell edges, checked numerically."""
    rng = np.random.default_rng(0)
    eps = 1e-9
    gs, gt = surface.grid_s, surface.grid_t
    jumps_z, jumps_g = [], []
    for axis, lines, other in ((0, gs[1:-1], gt), (1, gt[1:-1], gs)):
        for x in lines:
            y = rng.uniform(other[0], other[-1], 8)
            a = np.column_stack([np.full(8, x - eps), y])
            b = np.column_stack([np.full(8, x + eps), y])
            if axis == 1:
                a, b = a[:, ::-1], b[:, ::-1]
            za = surface._eval(a)[:, 0]
            zb = surface._eval(b)[:, 0]
            jumps_z.append(np.abs(za - zb))
            jumps_g.append(np.abs(surface.gradient(a) - surface.gradient(b)).max(axis=1))
    assert np.max(np.concatenate(jumps_z)) < 1e-9  # O(eps * slope)
    # gradient jump O(eps * curvature): continuous (a C0 bilinear grid would jump by ~1e-2)
    assert np.max(np.concatenate(jumps_g)) < 1e-6
    # and the gradient agrees with finite differences of the height
    uv = np.column_stack([rng.uniform(gs[2], gs[-3], 200), rng.uniform(gt[2], gt[-3], 200)])
    h = 1e-6
    fd = np.column_stack([
        (surface._eval(uv + [h, 0])[:, 0] - surface._eval(uv - [h, 0])[:, 0]) / (2 * h),
        (surface._eval(uv + [0, h])[:, 0] - surface._eval(uv - [0, h])[:, 0]) / (2 * h),
    ])
    assert np.allclose(fd, surface.gradient(uv), atol=1e-6)


def _patch(A, i, j, a, b):
    """Value and (a, b) derivatives of patch (i, j) at local (a, b)."""
    c = A[i, j]
    pa, pb = a ** np.arange(4), b ** np.arange(4)
    da = np.array([0, 1, 2 * a, 3 * a * a])
    db = np.array([0, 1, 2 * b, 3 * b * b])
    return np.array([pa @ c @ pb, da @ c @ pb, pa @ c @ db])


def test_c1_patches_share_edges(surface):
    """Adjacent bicubic patches agree in value and both slopes along their common edge."""
    A = surface.patch.grid.A
    n1, n2 = A.shape[:2]
    worst = 0.0
    for b in np.linspace(0, 1, 5):
        for i in range(1, n1):
            for j in range(n2):
                worst = max(worst, np.abs(_patch(A, i - 1, j, 1.0, b) - _patch(A, i, j, 0.0, b)).max())
                worst = max(worst, np.abs(_patch(A, j, i - 1, b, 1.0) - _patch(A, j, i, b, 0.0)).max()
                            if i < n2 and j < n1 else 0.0)
    assert worst < 1e-14


def test_hull_rejection(surface):
    far = surface.hull_uv.mean(axis=0) + 2 * (surface.hull_uv[0] - surface.hull_uv.mean(axis=0))
    with pytest.raises(ValueError, match="hull"):
        surface.evaluate(far[None])
    assert np.isnan(surface.height(far[None])[0])
    inside = surface.hull_uv.mean(axis=0)[None]
    assert np.isfinite(surface.height(inside)[0])
    p_out = surface._from_local(np.append(far, 0.01))
    assert not surface.contains(p_out)
    cp = surface.closest_point(p_out)
    assert not cp.inside
    # the closest point lies on the hull boundary
    margins = surface.uv_margin(cp.uv) if hasattr(surface, "uv_margin") else (
        cp.uv @ surface.patch.hull.normals.T - surface.patch.hull.offsets)
    assert np.max(margins) == pytest.approx(0.0, abs=1e-9)
    assert cp.distance > 0.05


def test_closest_point_matches_dense_brute_force(surface):
    """10,000 random queries against a dense sampling (0.15 mm) of the same surface."""
    ref = dense_samples(surface)  # every 0.15 mm: 2 um error at 3 mm
    tree = cKDTree(ref)
    rng = np.random.default_rng(1)
    n = 10_000
    lo, hi = surface.hull_uv.min(0), surface.hull_uv.max(0)
    uv = rng.uniform(lo - 0.02, hi + 0.02, (n, 2))
    h = surface._eval(uv)[:, 0] + rng.choice([-1.0, 1.0], n) * rng.uniform(0.003, 0.03, n)
    Q = surface._from_local(np.column_stack([uv, h]))
    d_ref, idx = tree.query(Q, workers=2)
    cps = [surface.closest_point(q) for q in Q]
    d = np.array([c.distance for c in cps])
    pts = np.array([c.point for c in cps])
    # exact minimum: never above the dense one, and within 0.01 mm of it
    assert np.max(np.abs(d - d_ref)) <= 1e-5
    assert np.max(d - d_ref) <= 1e-9
    assert np.max(np.linalg.norm(pts - ref[idx], axis=1)) < 0.2e-3
    inside = np.array([c.inside for c in cps])
    assert 0.2 < inside.mean() < 0.8  # both regimes exercised
    assert np.allclose(np.linalg.norm(pts - Q, axis=1), d)


def test_foot_point_is_perpendicular(surface):
    rng = np.random.default_rng(2)
    c = surface.hull_uv.mean(axis=0)
    for _ in range(200):
        uv = c + rng.uniform(-0.03, 0.03, 2)
        p = surface._from_local(np.append(uv, surface._eval(uv[None])[0, 0] + rng.uniform(-0.03, 0.03)))
        cp = surface.closest_point(p)
        assert cp.inside
        r = p - cp.point
        assert np.linalg.norm(np.cross(r, cp.normal)) < 1e-9
        assert np.sign(cp.signed_distance) == np.sign(r @ cp.normal)
        assert abs(cp.signed_distance) == pytest.approx(cp.distance)


def test_signed_distance_sign_and_on_surface(surface, points):
    q = surface.evaluate(surface.hull_uv.mean(axis=0)[None])[0]
    up = surface.closest_point(q + [0, 0, 0.01])
    down = surface.closest_point(q - [0, 0, 0.01])
    assert up.signed_distance > 0 and down.signed_distance < 0
    assert surface.signed_distance(q + [0, 0, 0.01]) == up.signed_distance
    on = surface.closest_point(q)
    assert on.distance < 1e-9 and np.all(np.isfinite(on.normal)) and on.inside


def _paths(surface, n=3000):
    t = np.linspace(0, 6, n)
    c = surface.hull_uv.mean(axis=0)
    r = 0.6 * np.max(np.linalg.norm(surface.hull_uv - c, axis=1))
    out = []
    for k, (w1, w2, z0, dz) in enumerate([(0.7, 1.1, 0.01, 0.008), (1.3, 0.9, -0.004, 0.006),
                                          (0.5, 0.5, 0.02, 0.0)]):
        scale = 1.0 if k < 2 else 1.9  # the last path leaves the hull and comes back
        uv = c + scale * r * np.column_stack([np.sin(w1 * t), np.sin(w2 * t + 0.3 * k)])
        h = surface._eval(uv)[:, 0] + z0 + dz * np.sin(0.5 * t)
        out.append(surface._from_local(np.column_stack([uv, h])))
    return out


def test_warm_start_equals_cold_along_paths(surface):
    n_local = 0
    saw_outside = False
    for path in _paths(surface):
        hint = None
        for p in path:
            warm = surface.closest_point(p, hint)
            cold = surface.closest_point(p)
            assert np.allclose(warm.point, cold.point, atol=1e-9)
            assert warm.distance == pytest.approx(cold.distance, abs=1e-12)
            assert warm.inside == cold.inside
            n_local += not warm.global_search
            saw_outside |= not warm.inside
            hint = warm.hint
    assert saw_outside
    assert n_local > 0.95 * 3 * 3000  # the local search does the work


def test_hint_format_and_invalid_hints(surface):
    p = surface.evaluate(surface.hull_uv.mean(axis=0)[None])[0] + [0, 0, 0.01]
    cp = surface.closest_point(p)
    assert cp.global_search
    h = cp.hint
    assert h.shape == (4,) and h.dtype == np.float64
    i, j, a, b = h
    assert i == int(i) and j == int(j) and 0 <= a <= 1 and 0 <= b <= 1
    # round trip through a plain float list (a Drake discrete state vector)
    again = surface.closest_point(p, list(map(float, h)))
    assert not again.global_search and np.allclose(again.point, cp.point, atol=1e-12)
    nu, nv = surface.shape
    for bad in (NO_HINT, [np.nan, 0, 0, 0], [nu + 5, 0, 0.5, 0.5], [0.5, 1, 0.2, 0.2],
                [3, 3, 1.5, 0.0], [1, 2, 3], np.zeros((2, 2))):
        r = surface.closest_point(p, bad)
        assert r.global_search and np.allclose(r.point, cp.point, atol=1e-9)
    # a hint far from the answer: the local search hits its window's edge and falls back
    r = surface.closest_point(p, [1, 1, 0.5, 0.5])
    assert r.global_search and np.allclose(r.point, cp.point, atol=1e-9)


@pytest.mark.parametrize(
    "bad",
    [np.zeros((33, 2)), np.full((33, 3), np.nan), np.zeros((5, 3)), "abc",
     np.column_stack([np.linspace(0, 1, 10)] * 3), np.ones((10, 3))],
)
def test_reconstruct_rejects_invalid(bad):
    with pytest.raises(ValueError):
        reconstruct(bad)


def test_reconstruct_rejects_bad_parameters(points):
    for kw in (dict(method="rbf"), dict(smoothing=-1), dict(precision=0), dict(resolution=2),
               dict(step=-1.0), dict(tension=np.nan)):
        with pytest.raises(ValueError):
            reconstruct(points, **kw)


def test_closest_point_rejects_invalid(surface):
    for bad in ([0, 0], [0, 0, np.nan], [np.inf, 0, 0], np.zeros((2, 3))):
        with pytest.raises(ValueError):
            surface.closest_point(bad)
    with pytest.raises(ValueError):
        surface.closest_point([0, 0, np.nan], surface.closest_point([0.55, 0, 0.25]).hint)


def test_clough_tocher_alternative(surface, points):
    ct = reconstruct(points, method="clough_tocher")
    assert ct.method == "clough_tocher" and ct.shape == surface.shape
    V, _ = ct.mesh()
    true = 0.20 + patch_height(V[:, :2] - [0.55, 0.0])
    assert np.max(np.abs(V[:, 2] - true)) < 3e-3
    assert np.max(np.abs(ct.residuals)) < 1e-3
    cp = ct.closest_point(points[0] + [0, 0, 0.01])
    assert cp.distance == pytest.approx(0.01, abs=1e-3)


def test_tilted_patch_is_equivariant(points):
    """A rigid motion of the control points moves the surface and its closest points with it."""
    th = 0.4
    R = np.array([[1, 0, 0], [0, np.cos(th), -np.sin(th)], [0, np.sin(th), np.cos(th)]])
    t = np.array([0.01, -0.02, 0.03])
    s1 = reconstruct(points)
    s2 = reconstruct(points @ R.T + t)
    rng = np.random.default_rng(3)
    for _ in range(50):
        p = points.mean(axis=0) + rng.uniform(-0.04, 0.04, 3) + [0, 0, 0.01]
        c1 = s1.closest_point(p)
        c2 = s2.closest_point(R @ p + t)
        assert c2.distance == pytest.approx(c1.distance, abs=1e-9)
        assert np.allclose(c2.point, R @ c1.point + t, atol=1e-9)


def test_warm_start_with_arbitrary_hints_is_global(surface):
    """Whatever the hint (a jump of the tip, a stale state), the answer is the global one: the
    local search falls back when it leaves its window, fails the boundary's optimality test, or
    is farther from the surface than the convexity radius."""
    c = surface.origin
    Q = [c + [0, 0, 0.3], c - [0, 0, 0.2], c + [0.3, 0, 0], c + [0.2, 0.2, 0.1], c + [0, 0, 2.0]]
    Q += list(surface.control_points) + list(surface.hull_B) + list(surface.boundary_curve()[::9])
    Q = np.array(Q)
    hints = [surface.closest_point(q).hint for q in Q[::2]]
    for q in Q:
        cold = surface.closest_point(q)
        for h in hints:
            warm = surface.closest_point(q, h)
            assert warm.distance == pytest.approx(cold.distance, abs=1e-10)
    far = surface.closest_point(c + [0, 0, 0.5], surface.closest_point(c + [0, 0, 0.49]).hint)
    assert far.global_search  # beyond the convexity radius


def test_slab_mesh_for_drake_is_closed(surface, tmp_path):
    from vf_drake.bench.surface import write_slab_obj

    path = tmp_path / "slab.obj"
    ntri = write_slab_obj(surface, str(path))
    V, F = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            V.append([float(x) for x in line.split()[1:]])
        elif line.startswith("f "):
            F.append([int(x) - 1 for x in line.split()[1:]])
    V, F = np.array(V), np.array(F)
    assert len(F) == ntri
    # closed, consistently oriented 2-manifold: every directed edge once, its reverse once
    edges = np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    s = {tuple(e) for e in edges}
    assert len(s) == len(edges)
    assert all((b, a) in s for a, b in s)
    # outward: positive enclosed volume
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
    assert vol > 0


@pytest.mark.parametrize("seed", range(1, 7))
def test_other_patches_and_noise(seed):
    pts = sample_patch(seed=seed, noise=0.2e-3 if seed % 2 else 0.0)
    s = reconstruct(pts)
    assert np.max(np.abs(s.residuals)) < 0.5e-3
    q = s.evaluate(s.hull_uv.mean(axis=0)[None])[0] + [0, 0, 0.02]
    cold = s.closest_point(q)
    warm = s.closest_point(q + [1e-4, 0, 0], cold.hint)
    assert not warm.global_search and warm.inside
    assert warm.distance == pytest.approx(s.closest_point(q + [1e-4, 0, 0]).distance, abs=1e-12)


def test_inside_flag_and_contains(surface):
    c = surface.hull_uv.mean(axis=0)
    above = surface.evaluate(c[None])[0] + [0, 0, 0.02]
    assert surface.contains(above) and surface.closest_point(above).inside
    out_uv = surface.hull_uv[0] + 0.03 * (surface.hull_uv[0] - c) / np.linalg.norm(
        surface.hull_uv[0] - c)
    beyond = surface._from_local(np.append(out_uv, 0.0))
    assert not surface.contains(beyond) and not surface.closest_point(beyond).inside
    both = surface.contains(np.vstack([above, beyond]))
    assert both.tolist() == [True, False]


@pytest.mark.parametrize("size,relief", [(0.10, 0.01), (0.20, 0.02)])
def test_defaults_suit_10_to_20_cm_patches(size, relief):
    pts = sample_patch(size=size, relief=relief)
    s = reconstruct(pts)
    assert np.max(np.abs(s.residuals)) < 0.5e-3
    assert 40 <= max(s.shape) <= 60 and s.step[0] == pytest.approx(size / 48, rel=0.1)
    V, _ = s.mesh()
    true = 0.20 + patch_height(V[:, :2] - [0.55, 0.0], size, relief)
    assert np.max(np.abs(V[:, 2] - true)) < 0.02 * size


def test_far_and_absurd_queries(surface):
    """A far query gets the exact answer (on the hull boundary); one beyond MAX_QUERY_DISTANCE, or
    not finite, is a ValueError, never an IndexError, with and without a hint."""
    from vf_drake.surface import MAX_QUERY_DISTANCE

    far = np.array([1e6, 0.0, 0.05])
    cp = surface.closest_point(far)
    assert not cp.inside and cp.distance == pytest.approx(np.linalg.norm(far - cp.point), rel=1e-12)
    assert surface.closest_point(far, cp.hint).distance == pytest.approx(cp.distance, rel=1e-12)
    near = surface.closest_point(surface.hull_B[0] + [0.01, 0.0, 0.05])
    for p in ([1e300, 0.0, 0.05], [0.0, -2 * MAX_QUERY_DISTANCE, 0.0], [np.inf, 0.0, 0.0], [np.nan, 0.0, 0.0]):
        for hint in (None, near.hint):
            with pytest.raises(ValueError, match="closest_point"):
                surface.closest_point(p, hint)


def test_depth_below_the_height_field_matches_the_reference(surface):
    """The public height-field query against its reference (public methods and shapely): points
    inside and beyond the hull, above and under the surface; on the surface it is 0, and under it
    at least the distance to the surface (it is measured along the plane normal)."""
    from vf_drake.surface import reference as ref
    from vf_drake.surface.height import HeightField

    rng = np.random.default_rng(5)
    lo, hi = surface.hull_uv.min(axis=0), surface.hull_uv.max(axis=0)
    st = rng.uniform(lo - 0.05, hi + 0.05, size=(300, 2))
    h = rng.uniform(-0.03, 0.03, size=300)
    local = np.column_stack([st, surface.to_plane(surface.evaluate_unchecked(st))[:, 2] + h])
    P = local @ surface.R_BP.T + surface.origin
    inside = surface.contains(P)
    assert inside.any() and not inside.all()
    d = surface.depth_below(P)
    np.testing.assert_allclose(d, ref.depth_below(surface, P), atol=1e-12)
    np.testing.assert_allclose(d[inside], -h[inside], atol=1e-12)
    assert surface.depth_below(P[0]).shape == (1,)
    on = surface.evaluate(surface.mesh()[0][:50:5] @ surface.R_BP[:, :2] - surface.origin @ surface.R_BP[:, :2])
    np.testing.assert_allclose(surface.depth_below(on), 0.0, atol=1e-12)
    under = P[inside & (h < 0)][:20]
    for p, dep in zip(under, surface.depth_below(under)):
        assert dep >= -surface.closest_point(p).signed_distance - 1e-9
    field = surface.height_field
    assert isinstance(field, HeightField) and field.hull.vertices.shape == surface.hull_uv.shape
    with pytest.raises(ValueError, match="p"):
        surface.depth_below([np.nan, 0.0, 0.0])
