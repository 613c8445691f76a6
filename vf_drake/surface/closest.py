"""The reconstructed surface and its warm-started closest point (see ``vf_drake.surface``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import Delaunay, cKDTree

from vf_drake.surface.grid import _as_array, _as_point, _bicubic_coefficients, _hull_polygon, _sample_polygon
from vf_drake.surface.height import HeightField, depth_below
from vf_drake.surface.kernels import (
    MAX_QUERY_DISTANCE,
    OUT_DISTANCE,
    OUT_HINT,
    OUT_INSIDE,
    OUT_NORMAL,
    OUT_POINT,
    OUT_SIGNED_DISTANCE,
    OUT_SIZE,
    OUT_STATUS,
    OUT_UV,
    STATUS_NOT_FINITE,
    STATUS_WARM,
    Grid,
    Hull,
    Patch,
    Plane,
    _cell_bounds,
    _cold,
    _eval_batch,
    _sparse_table,
    _warm,
    plain,
)

NO_HINT = np.array([-1.0, -1.0, 0.0, 0.0])
"""The hint of a first call: forces the global (k-d tree) search."""

@dataclass(slots=True)
class ClosestPoint:
    """Closest point on the surface to a query point p (all in B, metres).

    point: (3,) closest point; distance: |p - point| >= 0; signed_distance: +distance on the side
    of the normal (up), -distance under the surface; normal: (3,) unit surface normal at point
    (toward +z of B); inside: True when the closest point is inside the hull (the foot of the
    perpendicular from p), False when it lies on the hull boundary (p beyond the patch);
    hint: (4,) [i, j, a, b] for the next call; uv: (2,) plane coordinates (s, t) of point;
    global_search: True when the k-d tree search was used (first call, invalid hint, or the local
    search ended on its window's edge).
    """

    point: np.ndarray
    distance: float
    signed_distance: float
    normal: np.ndarray
    inside: bool
    hint: np.ndarray
    uv: np.ndarray
    global_search: bool


class Surface:
    """A reconstructed C1 surface stored as a 2D grid struct over its reference plane.

    Attributes (all in B, metres, unless said otherwise):
      control_points (N, 3); method ("eabos" or "clough_tocher");
      origin (3,), R_BP (3, 3) (columns u, v, n), X_BP (4, 4): the reference-plane frame P;
      grid_s (nu,), grid_t (nv,): node coordinates in the plane; heights (nu, nv) along n;
      nodes (nu, nv, 3) and normals (nu, nv, 3): grid nodes and unit normals in B;
      node_inside (nu, nv) bool: nodes inside the hull;
      hull_uv (M, 2) and hull_B (M, 3): hull polygon (counter-clockwise) in the plane and in B;
      residuals (N,): control-point heights minus surface heights;
      patch: the structures the compiled queries take (``vf_drake.surface.kernels.Patch``: grid
        spline, plane frame, hull, per-cell bounds), read-only;
      interpolant: for method "clough_tocher", scipy's CloughTocher2DInterpolator of the heights
        over plane coordinates (the grid struct holds its samples at the nodes, evaluated with
        the same C1 bicubic spline as eABOS so that both share the closest-point search); None
        for eABOS.
    """

    def __init__(self, points, origin, R_BP, grid_s, grid_t, heights, method, window, k_starts):
        self.control_points = points
        self.method = method
        self.origin = origin
        self.R_BP = R_BP
        X = np.eye(4)
        X[:3, :3] = R_BP
        X[:3, 3] = origin
        self.X_BP = X
        self.grid_s = grid_s
        self.grid_t = grid_t
        self.heights = heights
        self.step = (float(grid_s[1] - grid_s[0]), float(grid_t[1] - grid_t[0]))
        self._grid = Grid(_bicubic_coefficients(grid_s, grid_t, heights), float(grid_s[0]), float(grid_t[0]),
                          *self.step)
        self._plane = Plane(self.R_BP, self.origin)
        local = self._to_local(points)
        self.hull_uv = _hull_polygon(local[:, :2])
        hv = np.ascontiguousarray(self.hull_uv)
        e = np.roll(hv, -1, axis=0) - hv
        nrm = np.ascontiguousarray(np.column_stack([e[:, 1], -e[:, 0]]) / np.linalg.norm(e, axis=1)[:, None])
        self._hull = Hull(hv, nrm, np.einsum("ij,ij->i", nrm, hv))
        self.hull_B = self._from_local(
            np.column_stack([self.hull_uv, np.zeros(len(self.hull_uv))])
        )
        S, T = np.meshgrid(grid_s, grid_t, indexing="ij")
        cc = np.column_stack([(S[:-1, :-1] + 0.5 * self.step[0]).ravel(),
                              (T[:-1, :-1] + 0.5 * self.step[1]).ravel()])
        cells = self._inside_uv(cc, 0.75 * max(self.step)).reshape(S[:-1, :-1].shape)
        self._cell_bounds = _cell_bounds(self._grid, cells)
        self.patch = Patch(self._grid, self._plane, self._hull, _sparse_table(self._cell_bounds))
        self._patch_plain = plain(self.patch)  # the fast form of the query kernels' argument
        self.window = int(window)
        self.k_starts = int(k_starts)
        st = np.column_stack([S.ravel(), T.ravel()])
        zd = self._eval(st, deriv=True)
        self.nodes = self._from_local(np.column_stack([st, zd[:, 0]])).reshape(S.shape + (3,))
        nl = np.column_stack([-zd[:, 1], -zd[:, 2], np.ones(len(st))])
        nl /= np.linalg.norm(nl, axis=1)[:, None]
        self.normals = (nl @ R_BP.T).reshape(S.shape + (3,))
        self.node_inside = self._inside_uv(st, 1e-12).reshape(S.shape)
        self.residuals = local[:, 2] - self._eval(local[:, :2])[:, 0]
        # k-d tree of the start candidates of the global search: nodes within one cell of the
        # hull, and samples of the hull boundary curve (every cell length).
        near = self._inside_uv(st, 1.5 * max(self.step))
        bnd = _sample_polygon(self.hull_uv, min(self.step))
        cand = np.vstack([st[near], bnd])
        self._starts_uv = cand
        self._starts_B = self._from_local(np.column_stack([cand, self._eval(cand)[:, 0]]))
        self._tree = cKDTree(self._starts_B)
        self._out = np.empty(OUT_SIZE)  # result buffer of the kernels (copied into each ClosestPoint)
        # Compile (or load from numba's cache) the query kernels now, not in the haptic loop.
        cp = self.closest_point(self._starts_B[0] + 0.01 * R_BP[:, 2])
        self.closest_point(cp.point + 0.01 * R_BP[:, 2], cp.hint)

    # -- geometry helpers ------------------------------------------------------------------
    def _to_local(self, p):
        return (np.asarray(p, float) - self.origin) @ self.R_BP

    def _from_local(self, q):
        return np.asarray(q, float) @ self.R_BP.T + self.origin

    def _eval(self, st, deriv=False):
        st = np.ascontiguousarray(np.asarray(st, float).reshape(-1, 2))
        return _eval_batch(self._grid, st, deriv)

    def _inside_uv(self, st, tol=1e-12):
        st = np.asarray(st, float).reshape(-1, 2)
        return np.all(st @ self._hull.normals.T - self._hull.offsets <= tol, axis=1)

    # -- public API --------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """Grid size (nu, nv)."""
        return self.heights.shape

    def evaluate(self, uv) -> np.ndarray:
        """Surface points (n, 3) in B at plane coordinates uv (n, 2) inside the hull.

        Raises ValueError for coordinates outside the hull (the surface ends at the hull)."""
        uv = _as_array(uv, 2, "uv")
        if not np.all(self._inside_uv(uv, 1e-9)):
            raise ValueError("evaluate: plane coordinates outside the convex hull of the points")
        return self._from_local(np.column_stack([uv, self._eval(uv)[:, 0]]))

    def height(self, uv) -> np.ndarray:
        """Heights (n,) along the plane normal at plane coordinates uv (n, 2); NaN outside hull."""
        uv = _as_array(uv, 2, "uv")
        h = self._eval(uv)[:, 0]
        h[~self._inside_uv(uv, 1e-9)] = np.nan
        return h

    def gradient(self, uv) -> np.ndarray:
        """Height slopes (n, 2) [dh/ds, dh/dt] at plane coordinates uv (n, 2) (no hull check)."""
        uv = _as_array(uv, 2, "uv")
        return self._eval(uv, deriv=True)[:, 1:]

    def to_plane(self, p) -> np.ndarray:
        """Coordinates (n, 3) [s, t, h] of points p (n, 3) in the reference-plane frame P."""
        return self._to_local(_as_array(p, 3, "p"))

    def contains(self, p) -> np.ndarray | bool:
        """Whether the projections of p (3,) or (n, 3) on the reference plane lie in the hull."""
        arr = np.asarray(p, float)
        q = self._to_local(_as_array(p, 3, "p"))
        inside = self._inside_uv(q[:, :2])
        return bool(inside[0]) if arr.ndim == 1 else inside

    @property
    def height_field(self) -> HeightField:
        """The structures of the height-field query (``vf_drake.surface.height``), for compiled
        callers of ``depth_below_kernel``; read-only."""
        return HeightField(self._grid, self._plane, self._hull)

    def depth_below(self, p) -> np.ndarray:
        """How far (n,) [m] the points p (3,) or (n, 3) in B are below the surface (< 0 above
        it), along the plane normal: S(s, t) - h, with the surface continued flat beyond the hull
        (the height at the nearest point of its edge); see ``vf_drake.surface.height``."""
        return depth_below(self.height_field, _as_array(p, 3, "p"))

    def mesh(self, boundary_step: float | None = None):
        """Triangle mesh of the part inside the hull: (vertices (n, 3), faces (m, 3)) in B.

        Vertices are the grid nodes inside the hull plus samples of the hull boundary; faces are
        counter-clockwise seen from the normal side (their normals point up)."""
        uv, faces, _ = self._mesh_uv(boundary_step)
        return self.evaluate_unchecked(uv), faces

    def evaluate_unchecked(self, uv) -> np.ndarray:
        """Points (n, 3) in B of the grid spline at uv (n, 2), also outside the hull (where the
        grid continues the surface; for drawing and tests, not part of the surface)."""
        uv = np.asarray(uv, float).reshape(-1, 2)
        return self._from_local(np.column_stack([uv, self._eval(uv)[:, 0]]))

    def _mesh_uv(self, boundary_step=None):
        h = min(self.step) if boundary_step is None else float(boundary_step)
        S, T = np.meshgrid(self.grid_s, self.grid_t, indexing="ij")
        st = np.column_stack([S.ravel(), T.ravel()])
        keep = self._inside_uv(st, -0.3 * h)
        bnd = _sample_polygon(self.hull_uv, h)
        uv = np.vstack([bnd, st[keep]])
        tri = Delaunay(uv).simplices
        a, b, c = uv[tri[:, 0]], uv[tri[:, 1]], uv[tri[:, 2]]
        area = 0.5 * ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
        tri = np.where((area < 0)[:, None], tri[:, [0, 2, 1]], tri)
        tri = tri[np.abs(area) > 1e-14 * h * h]
        return uv, tri, len(bnd)

    def closest_point(self, p, hint=None) -> ClosestPoint:
        """Exact closest point of the C1 surface (inside the hull) to p (3,) in B.

        With a valid `hint` (the previous answer's `cp.hint`, a (4,) float array [i, j, a, b])
        only a window of (2 * window + 1)^2 cells around the previous closest point is searched;
        the global search (k-d tree over the nodes, Newton from the k nearest) runs at the first
        call (hint None or NO_HINT), for an invalid hint, when the local search ends on its
        window's edge, and when its answer cannot be certified global (see the module
        docstring). Raises ValueError for p not a finite 3-vector or farther than
        MAX_QUERY_DISTANCE (1e9 m) from the surface; any nearer p gets the exact answer.
        """
        p = np.asarray(p, dtype=float)
        if p.shape != (3,):
            p = _as_point(p)
        out, glob = self.closest_point_raw(p, hint)
        return self._result(out, glob)

    # Layout of closest_point_raw's buffer (the fields of ClosestPoint).
    RAW_POINT, RAW_NORMAL, RAW_DISTANCE, RAW_SIGNED_DISTANCE = OUT_POINT, OUT_NORMAL, OUT_DISTANCE, OUT_SIGNED_DISTANCE
    RAW_UV, RAW_INSIDE, RAW_HINT = OUT_UV, OUT_INSIDE, OUT_HINT

    def closest_point_raw(self, p, hint=None):
        """`closest_point` for a float (3,) array p, as (buffer, global_search): the answer in the
        surface's own buffer (overwritten by the next query; fields at the RAW_* indices) instead
        of a ClosestPoint (the haptic-rate block's path). Raises ValueError for p not finite."""
        out = self._out
        glob = True
        if hint is not None:
            h = np.asarray(hint, dtype=float)
            if h.shape != (4,):
                h = NO_HINT
            _warm(self._patch_plain, p, h, self.window, out)
            st = out[OUT_STATUS]
            if st == STATUS_NOT_FINITE:
                raise ValueError(f"closest_point: p must be finite, got {p}")
            glob = bool(st != STATUS_WARM)
        if glob:
            if not np.all(np.isfinite(p)):
                raise ValueError(f"closest_point: p must be finite, got {p}")
            if np.max(np.abs(p - self.origin)) > MAX_QUERY_DISTANCE:
                raise ValueError(f"closest_point: p is absurdly far from the surface (more than "
                                 f"{MAX_QUERY_DISTANCE:g} m), got {p}")
            _, idx = self._tree.query(p, k=self.k_starts)
            starts = self._starts_uv[np.atleast_1d(idx)]
            _cold(self._patch_plain, p, starts, out)
        return out, glob

    def _result(self, out, glob):
        return ClosestPoint(
            out[self.RAW_POINT].copy(),
            float(out[self.RAW_DISTANCE]),
            float(out[self.RAW_SIGNED_DISTANCE]),
            out[self.RAW_NORMAL].copy(),
            bool(out[self.RAW_INSIDE] != 0.0),
            out[self.RAW_HINT].copy(),
            out[self.RAW_UV].copy(),
            glob,
        )

    def signed_distance(self, p, hint=None) -> float:
        """Signed distance [m] of p to the surface: > 0 on the normal side (up), < 0 below."""
        return self.closest_point(p, hint).signed_distance

    def boundary_curve(self, step: float | None = None) -> np.ndarray:
        """Points (n, 3) in B of the surface's boundary curve (the hull lifted onto it), closed."""
        h = min(self.step) if step is None else float(step)
        uv = _sample_polygon(self.hull_uv, h)
        uv = np.vstack([uv, uv[:1]])
        return self.evaluate_unchecked(uv)

    def __repr__(self) -> str:
        return (
            f"Surface(method={self.method!r}, points={len(self.control_points)}, "
            f"grid={self.shape}, step={self.step[0] * 1e3:.2f}x{self.step[1] * 1e3:.2f} mm, "
            f"max residual={np.max(np.abs(self.residuals)) * 1e3:.3f} mm)"
        )
