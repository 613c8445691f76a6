"""The surface as a height field over its reference plane: how far a point is below it.

A ``Surface`` is the height h = S(s, t) along the plane normal n over the plane coordinates (s, t)
of its reference-plane frame P (``origin``, ``R_BP``), within the convex hull of the control
points. For a point p in B with plane coordinates (s, t, h) (``Surface.to_plane``):

    depth_below(p) = S(s, t) - h        [m]; > 0 under the surface, < 0 above it

and beyond the hull the surface is continued flat: S at the point of the hull's edge nearest
(s, t). It is measured along n, the height field's own direction, so for a point under the
surface it is never less than the distance to the surface along its normal (the slab between the
surface and p is at least that thick). ``Surface.depth_below(p)`` answers it for (n, 3) points;
compiled callers (the forbidden region's retraction along the instrument axis,
``vf_drake.fixtures.ForbiddenRegion``) call ``depth_below_kernel(field, p, buf)`` with the
``HeightField`` ``surface.height_field`` or, faster from Python, its plain form
(``vf_drake.surface.kernels.plain``). The plain-numpy reference is
``vf_drake.surface.reference.depth_below`` (public methods and shapely only; tested equal).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from vf_drake.surface.kernels import Grid, Hull, Plane, _eval, plain


class HeightField(NamedTuple):
    """The structures of the height-field query (read-only; arrays float64, C-contiguous): the
    grid spline, the reference-plane frame P in B and the hull polygon in the plane
    (``vf_drake.surface.kernels``)."""

    grid: Grid
    plane: Plane
    hull: Hull


@njit(cache=True)
def depth_below_kernel(field, p, buf):
    """depth_below (see the module docstring) of one point p (3,) [m, B]; field: a HeightField
    or its plain form; buf: scratch (6,)."""
    grid, plane, hull = field
    grid, plane, hull = Grid(*grid), Plane(*plane), Hull(*hull)
    R, o = plane.R_BP, plane.origin
    x0, x1, x2 = p[0] - o[0], p[1] - o[1], p[2] - o[2]
    s = x0 * R[0, 0] + x1 * R[1, 0] + x2 * R[2, 0]
    t = x0 * R[0, 1] + x1 * R[1, 1] + x2 * R[2, 1]
    h = x0 * R[0, 2] + x1 * R[1, 2] + x2 * R[2, 2]
    hv, hn, hc = hull
    n = hv.shape[0]
    inside = True
    for k in range(n):
        if hn[k, 0] * s + hn[k, 1] * t - hc[k] > 0.0:
            inside = False
            break
    if not inside:  # the nearest point of the hull's edge
        best, bs, bt = math.inf, s, t
        for k in range(n):
            ax, ay = hv[k, 0], hv[k, 1]
            ex, ey = hv[(k + 1) % n, 0] - ax, hv[(k + 1) % n, 1] - ay
            w = ((s - ax) * ex + (t - ay) * ey) / (ex * ex + ey * ey)
            w = min(max(w, 0.0), 1.0)
            cx, cy = ax + w * ex, ay + w * ey
            d2 = (s - cx) * (s - cx) + (t - cy) * (t - cy)
            if d2 < best:
                best, bs, bt = d2, cx, cy
        s, t = bs, bt
    _eval(grid, s, t, buf)
    return buf[0] - h


def depth_below(field: HeightField, P) -> np.ndarray:
    """depth_below (n,) [m] of finite points P (n, 3) in B (see the module docstring)."""
    buf = np.empty(6)
    fast = plain(field)
    return np.array([depth_below_kernel(fast, np.ascontiguousarray(x), buf) for x in P], dtype=float)
