"""Virtual fixtures: the force law of eq (9), the guidance fixture, the forbidden region.

The guidance fixture of the paper (Sec. II-D) pulls the instrument tip T toward the closest point
of the reconstructed target surface with the magnitude of eq (9),

    f(delta) = 4 d_F^3 F_m delta / (3 d_F^4 + delta^4),

which rises almost linearly (slope 4 F_m / (3 d_F) at 0), peaks at F_m for delta = d_F, and
fades to 10 % of F_m near delta = 3.4 d_F, C1 everywhere. The paper used F_m = 4 N, d_F = 40 mm.

Beyond the paper:
- optional viscous damping along the guidance direction (default off, as in the paper), for
  devices that need it;
- a forbidden-region fixture (off by default): when the tip goes under the surface (signed
  distance < 0, see `vf_drake.surface`: positive on the normal side, up), a spring of stiffness k
  pushes it back along the surface normal, saturated at its own F_max.

The slave-side forbidden region (`ForbiddenRegion`, DESIGN.md "The safety chain") is not a force:
it bounds the tip reference itself, so whatever the master does the tip never goes more than
`max_penetration` below the reconstructed surface nor farther than `workspace_radius` from the
trocar. Eq (9) stays the hand's guidance.

All forces are in the robot base frame B [N], finite and bounded (never above the fixture's
limit), including a tip exactly on the surface. Inputs are validated: wrong shapes, NaN, inf and
negative parameters raise ValueError.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from vf_drake.surface.height import depth_below_kernel as _depth_below
from vf_drake.surface.kernels import plain

__all__ = [
    "ForbiddenRegion",
    "ForbiddenRegionFixture",
    "GuidanceFixture",
    "VirtualFixtures",
    "force_derivative",
    "force_magnitude",
]

_EPS_DIST = 1e-12  # [m] below this the direction to the closest point is undefined (f ~ 0 there)


def _check_param(name, value, allow_zero=False):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    if v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {v}")
    return v


def _check_delta(delta):
    d = np.asarray(delta, dtype=float)
    if not np.all(np.isfinite(d)):
        raise ValueError("delta must be finite (no NaN or inf)")
    if np.any(d < 0):
        raise ValueError("delta is a distance and must be >= 0")
    return d


@njit(cache=True)
def _eq9(delta, f_max, d_f):
    """Eq (9) for one validated distance (numba, the one place of the formula)."""
    x = delta / d_f  # dimensionless: f = f_max * 4x / (3 + x^4), overflow-safe for huge delta
    x4 = x * x * x * x  # inf for a huge delta, where the force is 0
    return 4.0 * f_max * x / (3.0 + x4) if x4 < math.inf else 0.0


@njit(cache=True)
def _eq9_many(delta, f_max, d_f):
    out = np.empty(delta.size)
    for i in range(delta.size):
        out[i] = _eq9(delta[i], f_max, d_f)
    return out


def force_magnitude(delta, f_max: float = 4.0, d_f: float = 0.04):
    """Eq (9): guidance force magnitude [N] at distance `delta` [m] (scalar or array, >= 0).

    f(delta) = 4 d_f^3 f_max delta / (3 d_f^4 + delta^4); f(0) = 0, f(d_f) = f_max (its maximum),
    f'(0) = 4 f_max / (3 d_f), f(3.4 d_f) ~ 0.1 f_max.
    """
    f_max = _check_param("f_max", f_max, allow_zero=True)
    d_f = _check_param("d_f", d_f)
    d = _check_delta(delta)
    f = _eq9_many(d.ravel(), f_max, d_f).reshape(d.shape)
    return float(f) if f.ndim == 0 else f


def force_derivative(delta, f_max: float = 4.0, d_f: float = 0.04):
    """df/d(delta) [N/m] of eq (9): 4 f_max / d_f * (3 - 3 x^4) / (3 + x^4)^2, x = delta / d_f."""
    f_max = _check_param("f_max", f_max, allow_zero=True)
    d_f = _check_param("d_f", d_f)
    d = _check_delta(delta)
    x = d / d_f
    with np.errstate(over="ignore", invalid="ignore"):
        x4 = x**4
        df = np.where(np.isfinite(x4 * x4), 4.0 * f_max / d_f * (3.0 - 3.0 * x4) / (3.0 + x4) ** 2, 0.0)
    return float(df) if df.ndim == 0 else df


def _vec3(x, name):
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a 3-vector of floats, got {x!r}") from None
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a}")
    return a


def _closest(cp):
    """(point, normal or None, signed distance or None) from a ClosestPoint or a (3,) point."""
    if hasattr(cp, "point"):
        n = getattr(cp, "normal", None)
        sd = getattr(cp, "signed_distance", None)
        return (
            _vec3(cp.point, "closest_point.point"),
            None if n is None else _vec3(n, "closest_point.normal"),
            None if sd is None else float(sd),
        )
    return _vec3(cp, "closest_point"), None, None


def _clip(f, limit):
    n = float(np.sqrt(f @ f))
    if n > limit:
        f = f * (limit / n)
    return f


@dataclass
class GuidanceFixture:
    """Guidance toward the target surface (Sec. II-D): magnitude eq (9), direction tip -> closest.

    f_max [N] (F_m) and d_f [m] (d_F, the attraction distance); damping [N s/m] >= 0 adds
    -damping * (v . u) u along the unit direction u (0, off, as in the paper); force_limit [N]
    bounds the total force norm (default f_max). guide_outside: when False, no force while the
    closest point is on the hull boundary (the tip beyond the patch, `cp.inside` False).
    """

    f_max: float = 4.0
    d_f: float = 0.04
    damping: float = 0.0
    force_limit: float | None = None
    guide_outside: bool = True

    def __post_init__(self):
        self.f_max = _check_param("f_max", self.f_max, allow_zero=True)
        self.d_f = _check_param("d_f", self.d_f)
        self.damping = _check_param("damping", self.damping, allow_zero=True)
        self.force_limit = (
            self.f_max
            if self.force_limit is None
            else _check_param("force_limit", self.force_limit, allow_zero=True)
        )

    def magnitude(self, delta):
        """Eq (9) with this fixture's parameters."""
        return force_magnitude(delta, self.f_max, self.d_f)

    def force(self, p_BT, closest_point, v_BT=None) -> np.ndarray:
        """Force (3,) [N] in B on the tip at p_BT (3,) [m] toward closest_point.

        closest_point: a `vf_drake.surface.ClosestPoint` or its (3,) point in B; v_BT (3,) [m/s]
        the tip velocity in B, used only with damping > 0.
        """
        p = _vec3(p_BT, "p_BT")
        q, _, _ = _closest(closest_point)
        v = _ZERO3 if v_BT is None else _vec3(v_BT, "v_BT")
        if not self.guide_outside and getattr(closest_point, "inside", True) is False:
            return np.zeros(3)
        return _guidance_force(p, q, v, self.f_max, self.d_f, self.damping, self.force_limit)

    def force_or_zero(self, p_BT, closest_point) -> np.ndarray:
        """`force(p_BT, closest_point)` for (3,) float arrays without the input checks: zero force
        for non-finite input (the 1 kHz blocks: a fault gives no force, never an exception)."""
        return _guidance_force(p_BT, closest_point, _ZERO3, self.f_max, self.d_f, self.damping,
                               self.force_limit)


_ZERO3 = np.zeros(3)


@njit(cache=True)
def _guidance_force(p, q, v, f_max, d_f, damping, limit):
    """Eq (9) along u = (q - p) / |q - p|, minus damping (v . u) u, its norm clipped to limit;
    zero on the surface and for non-finite input (numba: the haptic path calls it every tick)."""
    d = q - p
    delta = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    if not (math.isfinite(delta) and math.isfinite(v[0] + v[1] + v[2])) or delta < _EPS_DIST:
        return np.zeros(3)  # on the surface: f(0) = 0 and the direction is undefined
    u = d / delta
    f = _eq9(delta, f_max, d_f) * u
    if damping > 0.0:
        f = f - damping * (v[0] * u[0] + v[1] * u[1] + v[2] * u[2]) * u
    n = math.sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2])
    return f * (limit / n) if n > limit else f


@dataclass
class ForbiddenRegionFixture:
    """Forbidden region under the surface (beyond the paper; off unless used).

    When the signed distance sd of the tip is negative (under the surface), the force is
    min(stiffness * |sd|, f_max) along the surface normal (pushing the tip back up), plus
    -damping * (v . n) n when moving inward; zero for sd >= 0. stiffness [N/m], f_max [N],
    damping [N s/m] >= 0. Needs a ClosestPoint (signed distance and normal).
    """

    stiffness: float = 1000.0
    f_max: float = 4.0
    damping: float = 0.0

    def __post_init__(self):
        self.stiffness = _check_param("stiffness", self.stiffness, allow_zero=True)
        self.f_max = _check_param("f_max", self.f_max, allow_zero=True)
        self.damping = _check_param("damping", self.damping, allow_zero=True)

    def force(self, p_BT, closest_point, v_BT=None) -> np.ndarray:
        """Force (3,) [N] in B on the tip at p_BT (3,) [m] given its ClosestPoint."""
        _vec3(p_BT, "p_BT")
        v = None if v_BT is None else _vec3(v_BT, "v_BT")
        q, n, sd = _closest(closest_point)
        if n is None or sd is None:
            raise ValueError("ForbiddenRegionFixture.force needs a ClosestPoint (normal, signed_distance)")
        if not math.isfinite(sd):
            raise ValueError(f"closest_point.signed_distance must be finite, got {sd}")
        if sd >= 0.0:
            return np.zeros(3)
        nn = float(np.sqrt(n @ n))
        if nn < 1e-12:
            raise ValueError("closest_point.normal must be nonzero")
        n = n / nn
        f = min(self.stiffness * (-sd), self.f_max) * n
        if self.damping > 0.0 and v is not None:
            vn = float(v @ n)
            if vn < 0.0:
                f = f - self.damping * vn * n
        return _clip(f, self.f_max)


@dataclass
class VirtualFixtures:
    """The fixtures acting on the tip: guidance (eq 9) plus, optionally, a forbidden region.

    force(p_BT, closest_point, v_BT) is the sum, its norm bounded by force_limit [N] (default:
    the sum of the fixtures' limits).
    """

    guidance: GuidanceFixture | None = None
    forbidden: ForbiddenRegionFixture | None = None
    force_limit: float | None = None

    def __post_init__(self):
        if self.guidance is None:
            self.guidance = GuidanceFixture()
        limit = self.guidance.force_limit + (0.0 if self.forbidden is None else self.forbidden.f_max)
        self.force_limit = (
            limit if self.force_limit is None else _check_param("force_limit", self.force_limit, True)
        )

    def force(self, p_BT, closest_point, v_BT=None) -> np.ndarray:
        f = self.guidance.force(p_BT, closest_point, v_BT)
        if self.forbidden is not None:
            f = f + self.forbidden.force(p_BT, closest_point, v_BT)
        return _clip(f, self.force_limit)


@njit(cache=True)
def _retract(field, c, u, s_min, s_max, m, step):
    """s_max if c + s_max u is at most m below the surface, else the first crossing of that bound
    along s in [s_min, s_max] (marched at `step`, then bisected), s_min if none; field: the
    surface's HeightField (or its plain form)."""
    buf = np.empty(6)
    p = np.empty(3)
    for k in range(3):
        p[k] = c[k] + s_max * u[k]
    if _depth_below(field, p, buf) <= m:
        return s_max  # the tip itself is allowed (the usual case: one evaluation)
    prev = s_min
    s = s_min
    while True:
        for k in range(3):
            p[k] = c[k] + s * u[k]
        if _depth_below(field, p, buf) > m:
            break
        prev = s
        if s >= s_max:
            return s_max
        s = min(s + step, s_max)
    if s == s_min:
        return s_min
    a, b = prev, s  # a allowed, b not
    for _ in range(40):
        mid = 0.5 * (a + b)
        for k in range(3):
            p[k] = c[k] + mid * u[k]
        if _depth_below(field, p, buf) > m:
            b = mid
        else:
            a = mid
    return a


@dataclass
class ForbiddenRegion:
    """The slave-side forbidden region: where the tip reference may not go (beyond the paper).

    surface: the reconstructed vf_drake.surface.Surface; trocar: the TrocarConstraint (its p_BC,
    axis n and min_depth); max_penetration [m]: how far the tip may go below the surface, measured
    along the surface's reference-plane normal (the height field's own direction, never less than
    the distance along the surface normal), continued flat beyond the hull (the height of the
    nearest point of its edge);
    workspace_radius [m]: how far from the trocar the tip may go.

    `limit(p_BT)` retracts a tip reference that breaks either bound along its instrument axis,
    toward the trocar (so the orientation of eq 1 is unchanged and the axis still passes through
    the trocar), to the deepest point of the axis that keeps both, and never shallower than the
    trocar's min_depth.
    """

    surface: object
    trocar: object
    max_penetration: float = 0.002
    workspace_radius: float = 0.25

    def __post_init__(self):
        self.max_penetration = _check_param("max_penetration", self.max_penetration, allow_zero=True)
        self.workspace_radius = _check_param("workspace_radius", self.workspace_radius)
        S = self.surface
        self._field = plain(S.height_field)  # the public height-field query (vf_drake.surface.height)
        self._p_BC = np.asarray(self.trocar.p_BC, dtype=float)
        self._n = np.asarray(self.trocar.axis, dtype=float)
        self._min_depth = float(self.trocar.min_depth)

    def depth_below(self, p) -> np.ndarray:
        """How far (N,) [m] the points p (N, 3) in B are below the surface (< 0 above it), along
        the reference-plane normal; beyond the hull, its edge continued flat
        (``Surface.depth_below``)."""
        P = np.asarray(p, dtype=float).reshape(-1, 3)
        if not np.all(np.isfinite(P)):
            raise ValueError("depth_below: p must be finite")
        return self.surface.depth_below(P)

    def limit(self, p_BT) -> tuple[np.ndarray, bool]:
        """(p_BT allowed (3,), True if it was moved) for a tip reference p_BT (3,) [m, B]."""
        return self.limit_unchecked(_vec3(p_BT, "p_BT"))

    def limit_unchecked(self, p) -> tuple[np.ndarray, bool]:
        """`limit` for a finite float (3,) array (the reference-rate block's path)."""
        d = p - self._p_BC
        r = math.sqrt(float(d @ d))
        if r < 1e-12:
            return p, False
        u = d / r
        s_max = min(r, self.workspace_radius)
        cos = float(u @ self._n)
        s_min = min(self._min_depth / cos if cos > 1e-9 else 0.0, s_max)
        s = _retract(self._field, self._p_BC, u, s_min, s_max, self.max_penetration, 0.002)
        if s >= r:
            return p, False
        return self._p_BC + s * u, True
