"""Redundancy resolution on the arm angle: cost functions (5)-(8), singular and joint-limit intervals,
the resolver, the Nelder-Mead reference and the pseudo-inverse baseline of Table II.

For a tip pose X_BT the elbow turns on the circle of eqs (2)-(3); the arm angle eta (defined in
``vf_drake.kinematics``: eta = 0 is the highest elbow) is the one free variable. Within one of the
eight branches (the signs of q2, q4, q6) every joint is a closed-form function of eta (Shimizu et al.,
IEEE T-RO 2008): the shoulder rotation R_B3(eta) = A_s sin(eta) + B_s cos(eta) + C_s is R_B3(0) turned
about the shoulder-wrist axis z_c, and the wrist rotation M(eta) = R_B4^T R_BT = Ry(q4)^T R_B3^T R_BT
is linear in (1, cos eta, sin eta) too. With s2, s6 = +-1 the branch signs,

    q1 = atan2(-s2 R_B3[1,2], -s2 R_B3[0,2])   q2 = s2 acos(R_B3[2,2])   q3 = atan2(-s2 R_B3[2,1], s2 R_B3[2,0])
    q5 = atan2(-s6 M[1,2], -s6 M[0,2])          q6 = s6 acos(M[2,2])      q7 = atan2(-s6 M[2,1], s6 M[2,0])

and q4 (eq 4) does not depend on eta. Joints 1, 3, 5, 7 are of tangent type, 2 and 6 of cosine type,
so the arm angles where a joint reaches a value L are the roots of a + b cos(eta) + c sin(eta) = 0
(at most two per joint and value). The resolver sorts all those roots (joint limits, velocity window,
singular margins), classifies each arc between consecutive roots by evaluating the joints at its
midpoint, and so gets exactly the set of admissible arm angles, in closed form.

Singularities (Section III) in this joint convention: q2 = 0 (shoulder; the elbow at
E = B + (d1 + d3) z0, eq 10) and q6 = 0 (wrist; the elbow on the instrument axis,
E = P_F - (d5 + d7) z7 = p_BT - (d5 + d7 + tool_length) z7: eq (11) with the paper's P_E, which is the
flange point, replaced by the tip moved back by the tool length). q2, q6 = +-pi are outside the
limits. The arm angles eta_2, eta_6 of the singular elbows, the near-singular tests (13)-(14) with
eps_l and the linearised exclusion half-widths (d3/rho) eps_theta, (d5/rho) eps_theta of eqs (15)-(16)
are reported by ``singularities``.

Excluded intervals (``exclusion="exact"``, the default). q2 and q6 are of cosine type,
cos q = a + R cos(eta - phi), so {eta : |q| < e} is an interval centred on phi (eta_2 or eta_6, the
circle point nearest the singular elbow) of half-width acos((cos e - a) / R), as cheap as eq (15)
and exact. The linearised half-width (d3/rho) eps_theta of eq (15) is not conservative: when the
circle passes through the singular elbow the exact half-width is 2 asin((d3/rho) sin(eps_theta/2)),
larger by (r^3 - r) eps^3 / 24 (r = d3/rho), and when the circle passes near it eq (15) excludes the
wrong amount altogether (and appears at full width the moment test 13 switches on). Two zones are
used: the hard zone |q| < eps_theta is never entered; the soft zone |q| < eps_approach (default
2 eps_theta) is avoided by the search, and when the tip's motion carries the elbow into it (the zone
is born with zero width at the circle point nearest the singular elbow, which is exactly where cost
(7) puts the elbow) the resolver leaves it toward its nearer edge as fast as the velocity window
allows, outside the hard zone. Without the soft zone the hard one would open under the elbow with an
infinite rate (sqrt growth) and no velocity-limited motion could get out of it.
``exclusion="paper"`` applies (13)-(16) as written instead (both zones). ``excluded_intervals``
returns the soft zones, ``excluded_intervals(..., exact=True)`` the hard ones. The stretched elbow
(|q4| < eps_theta, circle radius near 0) makes the whole pose singular.

Defaults: eps_theta = 0.1 rad (5.7 deg, the largest the issue allows; joints 1/3 or 5/7 then turn at
most 1/sin(0.1) = 10x faster than the elbow); eps_approach = 0.2 rad; eps_l = d3 eps_theta = 0.04 m,
which makes tests (13)-(14) necessary conditions for the hard zone to be non-empty (an elbow within
eps_theta of the singular one is within d3 eps_theta of it); dt = 1/250 s, the reference period of
the paper; E-hat = (0, 0, d1 + d3), the shoulder-singular elbow of eq (10). Any point of the z0 axis
above the shoulder gives the same optimum (the elbow nearest the vertical, which minimises its
distance d3 sin|q2| to the z0 axis and so the floor footprint), and that optimum is the singular
point itself when it is on the circle: the minimiser of (7) is then on the boundary of the excluded
interval and the resolver keeps it on the side of q_previous.

Continuity (``solve(..., continuous=True)``, the default): the branch is that of q_previous, the
search runs over the one admissible interval that contains the arm angle of q_previous (or the
nearest one, on its side of the blocked arc), and every joint must stay within qd_max dt of
q_previous (the velocity window is one more pair of limits per joint). Nothing can then cross an
excluded or infeasible interval or flip a branch; if no arm angle satisfies all that, ``ok=False``
with the reason and code and q = a copy of q_previous (a hold value, never a new pose; so also for
an unreachable pose and for a q_previous outside the joint limits, ``Q_PREVIOUS_OUTSIDE_LIMITS``).

Staying feasible: each step's optimum is chosen so that the next steps stay feasible. Cost (7) puts
the elbow on the birth point of the singular zone, where the zone's edge is born with an infinite
speed. A third, anticipation zone |q2|, |q6| < eps_anticipate (default 1.5 eps_approach, 0.3 rad
at the default margins; outside the soft one) is left at ESCAPE_SHARE (20 %) of the velocity window
(the full window when that is not enough), and the cost's optimum is sought outside it, so the
elbow is away from the birth point before the soft zone is born and rides only edges of finite
speed. Outside the zones the cost moves the elbow toward its optimum at most at that same share
of the window beyond what the tip's own motion needs (``_rate_cap``): a return after an escape is
as slow as the escape, so no joint spins while the elbow goes back (along the scripted task every
joint stays below 10 % of its velocity limit for every cost, against 50 %, the full window of
the scenario, without the cap). Along
the resolver's test paths at 250 Hz there are zero failures wherever joint_velocity follows
(``vf-drake bench redundancy`` reports the failures per cost, and with eps_anticipate = eps_approach,
the anticipation zone off, for comparison).
Recovery: ``approach(X_BT, q_previous)`` is ``solve`` that, when the target is farther than one
tick (after a hold), returns the step toward it (ok still False) along the intermediate poses of
the same trocar; ``solve_path`` uses it, so a path is caught up within the limits instead of
failing at every later step. ``continuous=False`` searches the whole
admissible set of the branch (a first call, an offline study).

Optimisers: cost (7) in closed form (the circle point nearest E-hat, eta* = atan2(y_c.(E-hat - C),
x_c.(E-hat - C)), projected onto the interval: the cost only grows with the angular distance from
eta*); the others by a scan of the interval (48 points per turn, at least 8) refined by Brent's
bounded scalar search around the three best local minima of the scan. The warm start is the
search interval itself: in a continuous solve it is the velocity window around the arm angle of
q_previous (a few mrad wide), so the scan has 8 points and the optimum is the local one. Both are compiled with numba because they run inside the
250 Hz-1 kHz loop and a Python-level scipy search costs about the whole 100 us budget;
``solve_scipy`` (the same scan refined by scipy's ``minimize_scalar(method="bounded")``) and
``solve_nelder_mead`` (scipy's Nelder-Mead, the paper's method) are the references.

The package: ``kernels`` (numba), ``reference`` (the plain-numpy version of every kernel, tested
equal), ``costs`` (5)-(8), ``resolver`` (``RedundancyResolver``), ``baselines`` (Nelder-Mead, scipy,
pseudo-inverse). Every resolver (``RedundancyResolver``, ``NelderMeadResolver``, ``ScipyResolver``,
``PseudoInverseIK``) has the one interface ``solve(X_BT, q_previous, continuous=True) -> IkSolution``,
whose ``code`` is an ``IkStatus`` (``vf_drake.kinematics``, the one table of reasons).
"""

from vf_drake.kinematics import IkSolution, IkStatus
from vf_drake.redundancy.baselines import (
    NelderMeadResolver,
    PseudoInverseIK,
    ScipyResolver,
    solve_nelder_mead,
    solve_scipy,
)
from vf_drake.redundancy.costs import (
    COSTS,
    JointLimitsCost,
    JointVelocityCost,
    MinSpaceCost,
    ObstaclesCost,
    cost_function,
)
from vf_drake.redundancy.kernels import (
    EPS_THETA,
    LIMITS_EMPTY,
    Q4_LIMIT,
    Q4_VELOCITY,
    Q_PREVIOUS_OUTSIDE_LIMITS,
    REFERENCE_DT,
    SINGULAR_ALL,
    STATUS_REASONS,
    STRETCHED_MARGIN,
    VELOCITY,
)
from vf_drake.redundancy.resolver import RedundancyResolver, Singularities

__all__ = [
    "COSTS",
    "RedundancyResolver",
    "JointVelocityCost",
    "JointLimitsCost",
    "MinSpaceCost",
    "ObstaclesCost",
    "cost_function",
    "solve_nelder_mead",
    "solve_scipy",
    "NelderMeadResolver",
    "ScipyResolver",
    "PseudoInverseIK",
    "Singularities",
    "IkSolution",
    "IkStatus",
    "STATUS_REASONS",
    "REFERENCE_DT",
    "EPS_THETA",
    "LIMITS_EMPTY",
    "SINGULAR_ALL",
    "VELOCITY",
    "Q4_LIMIT",
    "Q4_VELOCITY",
    "STRETCHED_MARGIN",
    "Q_PREVIOUS_OUTSIDE_LIMITS",
]
