"""Target-anatomy surface: eABOS reconstruction and warm-started closest point (paper Sec. II-D).

The virtual fixture of eq (9) needs, at the haptic rate, the point of the target anatomy closest
to the instrument tip. The anatomy is known from a few unordered control points (the paper used
33) and is reconstructed once, before the task, with the eABOS method of Lopez, Kwok, Payne et al.
(ICRA 2013), which builds on ABOS gridding (Approximation Based On Smoothing, M. Dressler, "Art of
Surface Interpolation", ch. 2).

Reconstruction (`reconstruct`, numpy/scipy only):

1. Reference plane P: the least-squares plane of the points (SVD of the centred points). Its frame
   has origin at the centroid, axes u, v in the plane (principal directions) and normal n = u x v,
   oriented toward +z of B (up, away from the patient). Heights h are measured along n.
2. ABOS gridding of the heights over a regular (s, t) grid of that plane that covers the convex
   hull of the points plus a margin: nearest-point fill of the residuals (matrix NB of the nearest
   point of every node), tensioning (membrane relaxation of the nodes that hold no point),
   smoothing (a linear smoothing filter whose radius shrinks from `smoothing` times the data's
   largest gap K to half of it over the first iterations), and residual iterations until every
   control point is met within `precision`.

What the "e" (extended) adds, as implemented here:

- the reference plane (plain ABOS grids z = f(x, y) in the data's own frame; here the patch may
  have any orientation in B, and the grid struct lives in the fitted plane);
- the convex hull of the points in that plane bounds the surface: queries are clipped to it, and
  a closest point never leaves it (outside the hull it lies on the boundary curve);
- a C1 evaluation of the grid: the tensor-product cubic spline through the nodes (C2 in fact),
  stored per cell as bicubic Hermite patches (node values and spline slopes shared by adjacent
  cells, hence C1 by construction), instead of ABOS's C0 bilinear patches; the residual
  iterations are measured on that C1 surface, so `precision` holds for the surface actually used;
- the smoothing radius keeps a floor (half its initial value) through the residual iterations, so
  late corrections do not raise bull's-eyes of curvature at the points: the surface is smoother
  (curvature close to the sampled shape's) and the warm search can be certified farther out;
- node normals, and a closest-point search that exploits "grid neighbours are surface neighbours":
  warm-started from the previous answer it looks only at a window of cells around it.

These are our reading of the method from the paper's Sec. II-D (reasons (i)-(iii) and the hull
rejection) and of ABOS; the ICRA 2013 text itself was not at hand.

Closest point (`Surface.closest_point`): the exact minimiser of |p - S(s, t)| over the hull, by a
Newton iteration on the bicubic patches (numba kernel: hot path of the 1 kHz haptic loop), from
the hint (warm) or from the k nearest grid nodes of a k-d tree (cold), then the hull boundary
curve if the foot point is outside the hull or the boundary may be nearer. The warm search keeps
to a window of (2 window + 1)^2 cells around the hint and hands over to the global search when
it ends on the window's edge, when its answer on the hull boundary fails the constrained
optimality (KKT) test, when the hint is invalid, and when its answer cannot be certified
global: any closer surface point projects into the disc of radius d (the distance found) around
the tip's projection, and if F = |p - S|^2 is convex there (|height offset| times the surface's
curvature below 0.9, from a sparse table of per-cell bounds) a local minimum is the global one.
For the default patch that holds up to 9-11 cm from the surface (over 2 d_F), so
warm and cold answers agree; a rough surface (e.g. the Clough-Tocher one, whose curvature is
concentrated at thin hull triangles) falls back to the global search more often.

Signed distance: positive on the side of the surface normal (the normal points toward +z of B,
up, away from the patient, for a patch seen from above), negative under the surface.

The hint (`ClosestPoint.hint`) is a float64 array of 4 entries [i, j, a, b]: the grid cell (i, j)
of the previous closest point and its patch parameters (a, b) in [0, 1]^2. It fits a Drake
discrete state vector; `NO_HINT` ([-1, -1, 0, 0]) or any invalid value means "search globally".

The package: ``reconstruction`` (eABOS, Clough-Tocher), ``closest`` (``Surface``, ``ClosestPoint``),
``grid`` (hull, bicubic coefficients, input checks), ``kernels`` (numba), ``reference`` (the
plain-numpy version of every kernel, tested equal), ``samples`` (the default test patch).
"""

from vf_drake.surface.closest import NO_HINT, ClosestPoint, Surface
from vf_drake.surface.kernels import MAX_QUERY_DISTANCE
from vf_drake.surface.grid import MIN_POINTS
from vf_drake.surface.reconstruction import reconstruct
from vf_drake.surface.samples import patch_height, sample_patch

__all__ = [
    "NO_HINT",
    "MIN_POINTS",
    "MAX_QUERY_DISTANCE",
    "ClosestPoint",
    "Surface",
    "patch_height",
    "reconstruct",
    "sample_patch",
]
