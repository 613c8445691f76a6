"""Table II / Fig 6: floor footprint of the slave arm under the four redundancy resolutions.

The paper (Sect. V) records one user's tip trajectory and recomputes the joint vectors three
times with different cost functions, plus once with the Jacobian pseudo-inverse, from the same
initial joint vector, and reports the "area covered by the elbow E in the x0y0 plane" and the
total floor area of the robot.

    result = footprint(load_scenario("default"))          # one simulated user, seed 0, with VF
    result = footprint(scenario, tip=log["tip_reference"][::4], q0=log["q_command"][0])
    print(format_table(result))
    cases = sweep(load_scenario("default"))                # the sensitivity study (below)
    print(format_sweep(cases))

Areas (all in the base frame B, projected on its x0y0 plane, i.e. z dropped):

* elbow area (`elbow_cm2`, the primary metric, the paper's words): the area covered by the
  elbow's projected track, taken as the **convex hull of the projected elbow positions E_k** over
  the task (0 for a motionless elbow). Beside it: `elbow_fan_cm2`, the fan swept by the projected
  upper arm S -> E (the union over consecutive samples of the convex hull of {S_k, E_k, S_k+1,
  E_k+1}; the shoulder stays on the base axis, so this is the elbow's sweep seen from the axis), and
  `elbow_disc_cm2`, the union of the elbow's disc of the link radius along its track.
* total area (`total_cm2`): the union over time of the projections of the whole arm, the links
  S -> E, E -> Wr, Wr -> F and the instrument F -> T, each swept as the fan above and thickened by
  its radius (shapely buffer): `link_radius` (default 0.06 m; the LWR 4+ links are about 12 cm
  across) and `tool_radius` (default 6.4 mm, the paper's 12.8 mm bar). Samples are thinned before
  the unions: a sample is kept when some arm point moved by more than `min_step` (1 mm).

Setup (each stated in the output):

* Trajectory: one simulated user with VF as the teleoperation diagram executes it (the measured
  tip: like the paper's recorded user, a motion the arm followed), `default_tip_trajectory`.
* Poses: eq (1) at the trocar with roll psi (default 0, `psi`). `eq1="auto"` (default) uses the
  paper's eq (1) literally, R_BT = R_a(alpha) R_z(psi) with the minimal rotation taking z0 to the
  instrument axis z7, wherever it is defined: when the instrument stays more than `MIN_TILT_DEG`
  away from vertical on every sample (exactly vertical, z7 = -z0, the axis a is undefined, and near
  it the roll turns at twice the azimuth's rate). Otherwise, or with `eq1="reference_axis"`, the
  trocar's reference-axis form (vf_drake.trocar), smooth around the insertion direction. The
  insertion checks (tip inside the patient, cone of motion) are the trocar's in both forms.
* E-hat of cost (7): the scenario's `ik.attractor` by default (`elbow_target="scenario"`);
  `"axis"` is the cost's default (0, 0, d1 + d3) on z0, where cost (7) is symmetric about the
  axis: the elbow sits on the shoulder-singular margin |q2| = eps_theta and circles the axis with
  the wrist's azimuth (a degenerate attractor); or any (3,) point in B.
* Resolvers: the scenario's `ik.params` (eps_theta), the reference period, the arm's full joint
  velocity limits (an offline recomputation, as in the paper), `RedundancyResolver.solve_path`.
* Pseudo-inverse (`PINV_LIMITS`): one damped least-squares step per reference tick on the 6-D
  pose error, with the two usual means of keeping joint limits: a null-space term descending cost
  (6) (joint-limit avoidance) and clamping (a joint that would cross its limit is held there and
  the step re-solved with the other joints), the step scaled to the joint velocity limits.
* Initial joint vector: the one the teleoperation diagram starts from (the scenario's
  `robot.initial_q`, or the min_space resolver's global solution at the first tip point), the
  log's first commanded joint vector, or a given q0. The same for the four strategies.

Executability, per strategy: `joint_limit_violations` (samples with a joint beyond its limit),
`velocity_violations` (steps faster than qd_max per reference period), `near_limit_fraction`
(samples with a joint at >= 98 % of its range's half-width from the centre), the IK's `ok_rate`
(ticks at which the resolver found a solution; held otherwise), the tip and RCM (trocar) errors, and
`completed`: true only when the arm can execute the trajectory (every tick solved, no limit or
velocity violation, tip and RCM errors <= `EXEC_TOL_MM`). `min_space_smallest_elbow` compares the
strategies that completed (false when min_space did not). The recomputation keeps every joint
strictly within its position limits; so does the measured arm of the diagram's trajectory (the
command stays `safety.joint_margin` inside them, room for the arm's tracking error; the trajectory's
description gives the measured arm's largest excess). A measured tip whose arm had passed a limit
would be unreachable for every closed-form strategy (IkSolution.code: that joint would exceed its
limit), and `completed` false by that alone (README, Table II).

Sensitivity (`sweep`, `vf-drake footprint --sweep`): the default case, then one factor at a time:
E-hat on and off the axis at several heights, eps_theta 0.05-0.3, initial joint vectors (other
arm angles and other shoulder/elbow/wrist branches at the first pose), and subjects 1-11 (with the
default's subject 0, 12 simulated subjects). It counts the cases where min_space gives the
smallest elbow area.
"""

from __future__ import annotations

import math
import os

import numpy as np

from vf_drake.experiments.runs import run_diagram, run_fast
from vf_drake.metrics import load_log
from vf_drake.redundancy import RedundancyResolver
from vf_drake.scenario import load_scenario
from vf_drake.task import make_kinematics, make_trocar, target_path
from vf_drake.trocar import limit_step, rot_z, rotation_between

METHODS = ("min_space", "joint_velocity", "joint_limits", "pseudo_inverse")
SHORT = {"min_space": "min space (7)", "joint_velocity": "joint velocity (5)",
         "joint_limits": "joint limits (6)", "pseudo_inverse": "pseudo-inverse"}
LABELS = {
    "min_space": "Minimizing amount of space (7)",
    "joint_velocity": "Reducing joints velocity (5)",
    "joint_limits": "Avoiding joint limits (6)",
    "pseudo_inverse": "Pseudo-inverse",
}
# Table II of the paper [cm^2].
PAPER = {
    "elbow": {"min_space": 29.4, "joint_velocity": 45.0, "joint_limits": 80.9, "pseudo_inverse": 56.9},
    "total": {"min_space": 1083.5, "joint_velocity": 1130.8, "joint_limits": 1352.3, "pseudo_inverse": 1189.7},
}
LINK_RADIUS = 0.06  # [m]
TOOL_RADIUS = 0.0064  # [m]
ELBOW_REGION = "convex hull of the elbow's projected track (x0y0)"
ELBOW_COLUMNS = {"elbow_cm2": ELBOW_REGION,
                 "elbow_fan_cm2": "fan swept by the projected upper arm S->E",
                 "elbow_disc_cm2": "union of the elbow's disc of the link radius along its projected track"}
EQ1_FORMS = ("auto", "paper", "reference_axis")
SOURCES = ("diagram", "surgeon", "scripted")
MIN_TILT_DEG = 2.0  # the literal eq (1) is used when the instrument stays this far from vertical [deg]
PINV_LIMITS = ("damped least-squares step per tick, null-space descent of cost (6) (joint-limit avoidance) "
               "and clamping at the joint limits (saturated joints held, the step re-solved without them), "
               "scaled to the joint velocity limits")
EXEC_TOL_MM = 1.0  # tip and RCM error allowed for a completed trajectory [mm]
NEAR_LIMIT = 0.98  # fraction of the joint range's half-width counted as "at the limit"
Z0 = np.array([0.0, 0.0, 1.0])


# ------------------------------------------------------------------------------------------------
# Areas


def swept_segment_polygons(A, B, radius: float = 0.0):
    """Shapely geometries (N-1,) of the segment A_k -> B_k swept to A_k+1 -> B_k+1 in the plane.

    A, B: (N, 2) endpoints over time [m]. Each geometry is the convex hull of the four endpoints of
    two consecutive samples (a polygon, or a line/point when degenerate), buffered by `radius`.
    With a single sample, the (buffered) segment itself.
    """
    import shapely

    A = np.asarray(A, dtype=float).reshape(-1, 2)
    B = np.asarray(B, dtype=float).reshape(-1, 2)
    if A.shape != B.shape or A.shape[0] == 0:
        raise ValueError(f"A and B must be (N >= 1, 2) of the same shape, got {A.shape} and {B.shape}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ValueError("A and B must be finite")
    if A.shape[0] == 1:
        geoms = np.array([shapely.linestrings(np.stack([A[0], B[0]])[None])[0]])
    else:
        quads = np.stack([A[:-1], B[:-1], B[1:], A[1:]], axis=1)  # (N-1, 4, 2)
        geoms = shapely.convex_hull(shapely.multipoints(quads))
    if radius > 0:
        geoms = shapely.buffer(geoms, radius, quad_segs=8)
    return geoms


def swept_area(A, B, radius: float = 0.0):
    """(area [m^2], geometry) of the union of `swept_segment_polygons(A, B, radius)`."""
    import shapely

    g = shapely.union_all(swept_segment_polygons(A, B, radius))
    return float(g.area), g


def thin_samples(points, min_step: float = 1e-3) -> np.ndarray:
    """Indices of the samples to keep: the first, every one where some point (N, K, d) moved by more
    than min_step [m] since the last kept one, and the last."""
    P = np.asarray(points, dtype=float)
    n = P.shape[0]
    if n <= 2 or min_step <= 0:
        return np.arange(n)
    keep = [0]
    last = P[0]
    for i in range(1, n - 1):
        if np.max(np.linalg.norm(P[i] - last, axis=-1)) > min_step:
            keep.append(i)
            last = P[i]
    keep.append(n - 1)
    return np.asarray(keep)


def arm_points(kin, Q) -> np.ndarray:
    """(N, 5, 3) shoulder, elbow, wrist, flange, tip in B for joint vectors Q (N, 7)."""
    Q = np.ascontiguousarray(Q, dtype=float).reshape(-1, 7)
    out = np.empty((len(Q), 5, 3))
    for i, q in enumerate(Q):
        _, p = kin.fk_points(q)
        out[i] = p[[1, 3, 5, 6, 7]]
    return out


def elbow_areas(P, link_radius: float = LINK_RADIUS, min_step: float = 1e-3) -> dict:
    """The elbow columns [m^2] (module docstring) of arm points P (N, 5, 3): `elbow_m2` the convex
    hull of the projected elbow track, `elbow_fan_m2` the fan swept by S -> E, `elbow_disc_m2` the
    union of the elbow's disc of radius link_radius along its track."""
    import shapely

    P = np.asarray(P, dtype=float)
    if P.ndim != 3 or P.shape[1:] != (5, 3):
        raise ValueError(f"P must be (N, 5, 3) [shoulder, elbow, wrist, flange, tip], got {P.shape}")
    E = P[:, 1, :2]
    hull = shapely.MultiPoint(E).convex_hull
    track = shapely.LineString(E) if len(E) > 1 and np.ptp(E, axis=0).max() > 0 else shapely.Point(E[0])
    idx = thin_samples(P, min_step)
    fan, fan_geom = swept_area(P[idx, 0, :2], P[idx, 1, :2], 0.0)
    return {"elbow_m2": float(hull.area), "elbow_fan_m2": fan,
            "elbow_disc_m2": float(track.buffer(link_radius, quad_segs=16).area),
            "_hull": hull, "_fan": fan_geom}


def footprint_areas(P, link_radius: float = LINK_RADIUS, tool_radius: float = TOOL_RADIUS,
                    min_step: float = 1e-3, keep_geometry: bool = False, total: bool = True) -> dict:
    """Elbow and total floor areas [m^2] (module docstring) of arm points P (N, 5, 3) [S, E, Wr, F, T].

    total=False skips the union of the thickened links (the slow part; `total_m2` is then nan)."""
    import shapely

    out = elbow_areas(P, link_radius, min_step)
    hull, fan = out.pop("_hull"), out.pop("_fan")
    P = np.asarray(P, dtype=float)
    idx = thin_samples(P, min_step)
    out["samples_used"] = int(idx.size)
    out["total_m2"] = float("nan")
    total_geom = None
    if total:
        xy = P[idx, :, :2]
        parts = [shapely.union_all(swept_segment_polygons(xy[:, a], xy[:, b], r))
                 for a, b, r in ((0, 1, link_radius), (1, 2, link_radius), (2, 3, link_radius), (3, 4, tool_radius))]
        total_geom = shapely.union_all(parts)
        out["total_m2"] = float(total_geom.area)
    if keep_geometry:
        out["elbow_geometry"] = hull
        out["elbow_fan_geometry"] = fan
        out["total_geometry"] = total_geom
    return out


# ------------------------------------------------------------------------------------------------
# Poses (eq 1)


def tip_poses(trocar, tip, psi: float = 0.0, eq1: str = "auto"):
    """Eq (1) poses (N, 4, 4) for tip positions (N, 3) and the form used (module docstring).

    Returns (poses, form, min_tilt_deg): form "paper" (R_a(alpha) R_z(psi) from z0, as written) or
    "reference_axis" (the trocar's form about its insertion direction); min_tilt_deg the smallest
    angle of the instrument from vertical. Points the trocar refuses (outside the patient, outside
    the cone) raise ValueError naming the first one; eq1="paper" on a trajectory that passes
    vertical too."""

    if eq1 not in EQ1_FORMS:
        raise ValueError(f"eq1 must be one of {EQ1_FORMS}, got {eq1!r}")
    if not math.isfinite(psi):
        raise ValueError(f"psi must be finite, got {psi}")
    tip = np.asarray(tip, dtype=float).reshape(-1, 3)
    out = np.empty((tip.shape[0], 4, 4))
    for i, p in enumerate(tip):
        tp = trocar.tip_pose(p, psi)
        if not tp.ok:
            raise ValueError(f"tip point {i} {p} is not reachable through the trocar: {tp.reason}")
        out[i] = tp.X_BT
    z7 = out[:, :3, 2]
    tilt = np.degrees(np.arccos(np.clip(-z7[:, 2], -1.0, 1.0)))  # angle from straight down
    min_tilt = float(tilt.min())
    if eq1 == "reference_axis" or (eq1 == "auto" and min_tilt < MIN_TILT_DEG):
        return out, "reference_axis", min_tilt
    if min_tilt < MIN_TILT_DEG:
        i = int(np.argmin(tilt))
        raise ValueError(f"eq (1) as written is undefined near vertical: tip point {i} puts the instrument "
                         f"{min_tilt:.2f} deg from vertical (< {MIN_TILT_DEG} deg); use eq1='reference_axis'")
    Rz = rot_z(psi)
    for i in range(out.shape[0]):
        out[i, :3, :3] = rotation_between(Z0, z7[i]) @ Rz
    return out, "paper", min_tilt


# ------------------------------------------------------------------------------------------------
# The pseudo-inverse baseline with the joint limits enforced


def limited_pseudo_inverse(kin, q0, poses, dt: float, damping: float = 1e-3, nullspace_gain: float = 5.0,
                           margin: float = 1e-6) -> np.ndarray:
    """Joint vectors (N, 7) of the pseudo-inverse baseline (`PINV_LIMITS`) along poses (N, 4, 4).

    Per tick: e = [rotation error (axis-angle); position error] to the pose, dq = J^# e +
    (I - J^# J) (-nullspace_gain dt grad w6) with J^# = J^T (J J^T + damping^2 I)^-1 and w6 the cost
    (6) sum ((q_i - q_c,i) / (q_max,i - q_min,i))^2; dq scaled uniformly to qd_max dt; then every
    joint that would leave [q_min + margin, q_max - margin] is held at that bound and the task
    re-solved with the remaining columns of J (repeated until none leaves)."""
    from scipy.spatial.transform import Rotation

    poses = np.asarray(poses, dtype=float)
    q = np.asarray(q0, dtype=float).copy()
    lo, hi = kin.q_min + margin, kin.q_max - margin
    qc, span = 0.5 * (kin.q_min + kin.q_max), kin.q_max - kin.q_min
    step_max = kin.qd_max * dt
    d2 = damping * damping
    out = np.empty((poses.shape[0], 7))
    for k, Xd in enumerate(poses):
        X = kin.forward(q)
        e = np.concatenate([Rotation.from_matrix(Xd[:3, :3] @ X[:3, :3].T).as_rotvec(), Xd[:3, 3] - X[:3, 3]])
        J = kin.jacobian(q)
        grad = 2.0 * (q - qc) / span**2
        free = np.ones(7, dtype=bool)
        dq = np.zeros(7)
        for _ in range(7):
            Jf = J[:, free]
            r = e - J[:, ~free] @ dq[~free]
            Jp = Jf.T @ np.linalg.inv(Jf @ Jf.T + d2 * np.eye(6))
            z = -nullspace_gain * dt * grad[free]
            dq_f = Jp @ r + z - Jp @ (Jf @ z)
            s = np.max(np.abs(dq_f) / step_max[free])
            if s > 1.0:
                dq_f /= s
            dq[free] = dq_f
            qn = q + dq
            over = free & ((qn > hi) | (qn < lo))
            if not over.any():
                break
            dq[over] = np.clip(qn[over], lo[over], hi[over]) - q[over]
            free &= ~over
            if not free.any():
                break
        q = np.clip(q + dq, kin.q_min, kin.q_max)
        out[k] = q
    return out


# ------------------------------------------------------------------------------------------------
# Joint vectors by the four resolutions, and whether the arm can execute them


def _resolver(scenario, kin, cost, elbow_target, eps_theta=None):
    """The resolver of `cost` with the scenario's `ik.params` at the reference period and the arm's
    full joint velocity limits; eps_theta overrides the params'. For min_space, elbow_target
    "scenario" is the scenario's `ik.attractor` (the cost's default when none), "axis" the cost's
    default E-hat (0, 0, d1 + d3), or a (3,) point in B."""

    params = dict(scenario.ik.params)
    params.setdefault("dt", 1.0 / scenario.rates.reference_hz)
    if eps_theta is not None:
        params["eps_theta"] = float(eps_theta)
    if cost == "min_space":
        E = elbow_target_point(scenario, kin, elbow_target)
        params["elbow_target"] = E
    return RedundancyResolver(kin, cost=cost, **params)


def elbow_target_point(scenario, kin, elbow_target) -> np.ndarray:
    """E-hat [m, B] of cost (7) for elbow_target "scenario", "axis" or a (3,) point."""
    if isinstance(elbow_target, str):
        if elbow_target == "scenario" and scenario.ik.attractor is not None:
            return np.asarray(scenario.ik.attractor, dtype=float)
        if elbow_target in ("scenario", "axis"):
            return np.array([0.0, 0.0, kin.d1 + kin.d3])
        raise ValueError(f"elbow_target must be 'scenario', 'axis' or a point, got {elbow_target!r}")
    E = np.asarray(elbow_target, dtype=float)
    if E.shape != (3,) or not np.all(np.isfinite(E)):
        raise ValueError(f"elbow_target must be a finite (3,) point, got {elbow_target!r}")
    return E


def default_q0(scenario, kin, poses, elbow_target="scenario", eps_theta=None) -> np.ndarray:
    """The teleoperation diagram's start: the scenario's `robot.initial_q`, or the min_space
    resolver's global solution at the first pose sought from `robot.seed_q`."""
    if scenario.robot.initial_q is not None:
        return np.asarray(scenario.robot.initial_q, dtype=float)
    res = _resolver(scenario, kin, "min_space", elbow_target, eps_theta)
    seed = np.asarray(scenario.robot.seed_q, dtype=float)
    sol = res.solve(poses[0], seed, continuous=False)
    if not sol.ok:
        sol = kin.inverse(poses[0], kin.arm_angle(seed), q_near=seed)
    if not sol.ok:
        raise ValueError(f"no initial configuration reaches the first tip pose: {sol.reason}")
    return np.asarray(sol.q, dtype=float)


def execution_check(kin, Q, ok, tip, p_BC, q0, dt: float) -> dict:
    """Whether the arm can execute the joint vectors Q (N, 7) from q0 (module docstring); ok (N,):
    the resolver's flags, or None (a tick is then ok when the tip and RCM errors are within
    EXEC_TOL_MM). Returns (figures, arm points (N, 5, 3))."""
    Q = np.asarray(Q, dtype=float)
    tol = 1e-9
    beyond = np.maximum(Q - kin.q_max, kin.q_min - Q)  # > 0 beyond a limit [rad]
    viol = np.any(beyond > tol, axis=1)
    half = 0.5 * (kin.q_max - kin.q_min)
    near = np.any(np.abs(Q - 0.5 * (kin.q_max + kin.q_min)) >= NEAR_LIMIT * half, axis=1)
    steps = np.abs(np.diff(np.vstack([q0, Q]), axis=0))
    vel = np.any(steps > kin.qd_max * dt * (1 + 1e-6) + tol, axis=1)
    P = arm_points(kin, Q)
    err = np.linalg.norm(P[:, 4] - np.asarray(tip, dtype=float), axis=1)
    axis = P[:, 4] - P[:, 3]
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    d = np.asarray(p_BC, dtype=float) - P[:, 3]
    rcm = np.linalg.norm(d - (d * axis).sum(axis=1)[:, None] * axis, axis=1)
    # without a resolver's flags (the pseudo-inverse): a tick is ok when its pose is tracked
    ok = (err * 1e3 <= EXEC_TOL_MM) & (rcm * 1e3 <= EXEC_TOL_MM) if ok is None else np.asarray(ok, dtype=bool)
    r = {
        "ok_rate": float(np.mean(ok)),
        "joint_limit_violations": int(viol.sum()),
        "joint_limit_max_excess_deg": float(np.degrees(max(beyond.max(), 0.0))),
        "velocity_violations": int(vel.sum()),
        "near_limit_fraction": float(np.mean(near)),
        "tip_error_max_mm": float(err.max() * 1e3),
        "tip_error_mean_mm": float(err.mean() * 1e3),
        "rcm_error_max_mm": float(rcm.max() * 1e3),
        "joint_travel_rad": [float(v) for v in np.abs(np.diff(Q, axis=0)).sum(axis=0)],
    }
    r["completed"] = bool(ok.all() and r["joint_limit_violations"] == 0 and r["velocity_violations"] == 0
                          and r["tip_error_max_mm"] <= EXEC_TOL_MM and r["rcm_error_max_mm"] <= EXEC_TOL_MM)
    return r, P


def joint_paths(scenario, tip, q0=None, methods=METHODS, dt: float | None = None, elbow_target="scenario",
                psi: float = 0.0, eq1: str = "auto", eps_theta=None, pinv_cache: dict | None = None) -> dict:
    """Joint vectors (N, 7) along the tip positions (N, 3) for each method, from the same q0.

    Returns {"q0", "poses", "eq1", "min_tilt_deg", "kin", method: {"Q", "P" (arm points), the
    execution_check figures}}. pinv_cache: a dict reused across calls on the same trajectory and q0
    (the pseudo-inverse depends on neither E-hat nor eps_theta)."""

    s = scenario
    kin = make_kinematics(s)
    tip = np.asarray(tip, dtype=float).reshape(-1, 3)
    poses, form, min_tilt = tip_poses(make_trocar(s), tip, psi, eq1)
    q0 = default_q0(s, kin, poses, elbow_target, eps_theta) if q0 is None else np.asarray(q0, dtype=float)
    dt = 1.0 / s.rates.reference_hz if dt is None else dt
    out = {"q0": q0, "poses": poses, "kin": kin, "eq1": form, "min_tilt_deg": min_tilt, "psi": float(psi)}
    for m in methods:
        if m == "pseudo_inverse":
            key = (tip.shape, float(tip.sum()), tuple(np.round(q0, 12)), form, float(psi), dt)
            if pinv_cache is not None and key in pinv_cache:
                Q = pinv_cache[key]
            else:
                Q = limited_pseudo_inverse(kin, q0, poses, dt)
                if pinv_cache is not None:
                    pinv_cache[key] = Q
            ok = None
        else:
            Q, _, ok = _resolver(s, kin, m, elbow_target, eps_theta).solve_path(poses, q0)
        r, P = execution_check(kin, Q, ok, tip, s.trocar.p_BC, q0, dt)
        out[m] = {"Q": Q, "P": P} | r
    return out


def rate_limited(tip, max_step: float) -> np.ndarray:
    """The tip positions (N, 3) with each step bounded by max_step [m], as the diagram's teleop
    mapping limits the reference (a jump of the master never becomes a jump of the slave)."""

    tip = np.asarray(tip, dtype=float).reshape(-1, 3)
    out = np.empty_like(tip)
    out[0] = tip[0]
    for i in range(1, tip.shape[0]):
        out[i] = limit_step(out[i - 1], tip[i], max_step)
    return out


def default_tip_trajectory(scenario, source: str = "diagram", seed: int = 0, duration: float | None = None):
    """(tip (N, 3) at the reference rate, description) of one simulated user with VF, subject `seed`:
    source "diagram" (default) the tip the real teleoperation diagram executes (the measured tip,
    as a recording on the robot gives it: the arm followed it, holding where its IK could not),
    "surgeon" the study's fast closed loop with an ideal slave (the tip at the master's reference,
    rate-limited as the teleop mapping does; it may leave the arm's reach), or "scripted" the
    scenario's target path at the scripted master's speed."""

    if source == "diagram":
        run = run_diagram(scenario, seed=seed, vf=True, duration=duration)
        step = max(1, int(round(scenario.rates.haptic_hz / scenario.rates.reference_hz)))
        return run["tip"][::step], (f"simulated surgeon, subject seed {seed}, with VF, executed by the teleoperation "
                                    f"diagram ({run['duration_s']:.1f} s, measured tip, {run['ik_failures']} IK holds; "
                                    f"measured arm {run['joint_limit_excess_deg']:+.3f} deg beyond its joint limits "
                                    f"at most, {run['joint_limit_samples_beyond']} samples beyond)")
    if source == "surgeon":

        run = run_fast(scenario, seed=seed, vf=True, duration=duration, rate_hz=scenario.rates.reference_hz)
        max_speed = scenario.master.max_speed
        tip = rate_limited(run["tip"], max_speed / scenario.rates.reference_hz)
        return tip, (f"simulated surgeon, subject seed {seed}, with VF ({run['duration_s']:.1f} s, ideal slave, "
                     f"reference rate-limited to {max_speed * 1e3:.0f} mm/s)")
    if source == "scripted":
        path = target_path(scenario)
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        T = float(getattr(scenario.master, "duration", 0.0) or 66.0) if duration is None else duration
        n = max(2, int(T * scenario.rates.reference_hz))
        si = np.linspace(0.0, s[-1], n)
        tip = np.column_stack([np.interp(si, s, path[:, k]) for k in range(3)])
        return tip, f"scenario target path at constant speed over {T:.1f} s"
    raise ValueError(f"unknown trajectory source {source!r}; choose one of {SOURCES}")


def footprint(scenario, tip=None, q0=None, *, source: str = "diagram", seed: int = 0,
              duration: float | None = None, link_radius: float = LINK_RADIUS,
              tool_radius: float = TOOL_RADIUS, min_step: float = 1e-3, keep_geometry: bool = False,
              description: str | None = None, elbow_target="scenario", psi: float = 0.0, eq1: str = "auto",
              eps_theta: float | None = None, total: bool = True, pinv_cache: dict | None = None) -> dict:
    """Table II: the elbow and total floor areas of the four resolutions on one tip trajectory.

    tip: (N, 3) tip positions in B at the reference rate (default: `default_tip_trajectory`).
    Returns a dict with the setup (eq (1) form, psi, E-hat, eps_theta, q0, the pseudo-inverse's
    joint-limit handling), per-method areas [cm^2] and percentages relative to min_space, the
    execution figures and `completed`, the paper's values and the ordering checks.
    total=False skips the total area (the sweep's speed; `total_cm2` is then nan).
    """
    if tip is None:
        tip, description = default_tip_trajectory(scenario, source, seed, duration)
    tip = np.asarray(tip, dtype=float).reshape(-1, 3)
    paths = joint_paths(scenario, tip, q0, elbow_target=elbow_target, psi=psi, eq1=eq1, eps_theta=eps_theta,
                        pinv_cache=pinv_cache)
    kin = paths["kin"]
    E_hat = elbow_target_point(scenario, kin, elbow_target)
    res = {"trajectory": description or "given tip trajectory", "samples": int(tip.shape[0]),
           "q0": paths["q0"].tolist(), "eq1": paths["eq1"], "psi": paths["psi"],
           "min_tilt_deg": paths["min_tilt_deg"],
           "elbow_target": elbow_target if isinstance(elbow_target, str) else "point",
           "elbow_target_m": E_hat.tolist(),
           "eps_theta": float(eps_theta if eps_theta is not None else scenario.ik.params.get("eps_theta", 0.1)),
           "pseudo_inverse_limits": PINV_LIMITS, "elbow_region": ELBOW_REGION, "elbow_columns": ELBOW_COLUMNS,
           "link_radius_m": link_radius, "tool_radius_m": tool_radius, "methods": {}, "paper_cm2": PAPER}
    geoms = {}
    for m in METHODS:
        p = paths[m]
        a = footprint_areas(p["P"], link_radius, tool_radius, min_step, keep_geometry=keep_geometry, total=total)
        res["methods"][m] = {"elbow_cm2": a["elbow_m2"] * 1e4, "elbow_fan_cm2": a["elbow_fan_m2"] * 1e4,
                             "elbow_disc_cm2": a["elbow_disc_m2"] * 1e4, "total_cm2": a["total_m2"] * 1e4} | {
            k: v for k, v in p.items() if k not in ("Q", "P")}
        if keep_geometry:
            geoms[m] = {"elbow": a["elbow_geometry"], "fan": a["elbow_fan_geometry"], "total": a["total_geometry"],
                        "points": p["P"]}
    base = res["methods"]["min_space"]
    for r in res["methods"].values():
        for key in ("elbow", "elbow_fan", "total"):
            b = base[key + "_cm2"]
            r[key + "_pct"] = 100.0 * (r[key + "_cm2"] - b) / b if b > 0 else float("nan")
    res["all_completed"] = bool(all(r["completed"] for r in res["methods"].values()))
    res["all_ik_ok"] = bool(all(r["ok_rate"] >= 0.99 for r in res["methods"].values()))
    for key in ("elbow", "elbow_fan", "total"):
        res[f"min_space_smallest_{key}"] = smallest_is_min_space(res["methods"], key + "_cm2")
    if keep_geometry:
        res["geometry"] = geoms
        res["tip"] = tip
    return res


def smallest_is_min_space(methods: dict, column: str) -> bool:
    """True when min_space completed and has the smallest `column` of the strategies that completed."""
    done = {m: r[column] for m, r in methods.items() if r["completed"] and np.isfinite(r[column])}
    return bool("min_space" in done and min(done, key=done.get) == "min_space")


def ordering(methods: dict, column: str = "elbow_cm2") -> str:
    """The strategies from the smallest `column` up, e.g. 'min_space < joint_velocity < ...'; a
    strategy that did not complete is marked with '(x)'."""
    order = sorted(methods, key=lambda m: methods[m][column])
    return " < ".join(m + ("" if methods[m]["completed"] else "(x)") for m in order)


def format_table(res: dict) -> str:
    """Table II beside the paper's, with the setup and the execution figures."""
    E = res["elbow_target_m"]
    lines = [f"Table II: floor area (x0y0) covered by the slave arm; trajectory: {res['trajectory']}, "
             f"{res['samples']} samples",
             f"  setup: eq (1) {'as written (R_a(alpha) R_z(psi) from z0)' if res['eq1'] == 'paper' else 'reference-axis form'}"
             f", psi {res['psi']:g} rad (instrument >= {res['min_tilt_deg']:.1f} deg from vertical); "
             f"E-hat ({res['elbow_target']}) = ({E[0]:.3f}, {E[1]:.3f}, {E[2]:.3f}) m; eps_theta {res['eps_theta']:g} rad",
             f"  pseudo-inverse: {res['pseudo_inverse_limits']}"]
    lines.append(f"  {'':12s}" + "".join(f"{SHORT[m]:>30s}" for m in METHODS))
    rows = (("elbow", "elbow (hull)"), ("elbow_fan", "elbow (fan)"), ("total", "total"))
    for key, name in rows:
        row = f"  {name:12s}"
        for m in METHODS:
            r = res["methods"][m]
            pct = "  --  " if m == "min_space" else f"{r[key + '_pct']:+6.1f}%"
            row += f"{pct:>12s} {r[key + '_cm2']:9.1f} cm^2      "
        lines.append(row)
        if key in PAPER:
            prow = f"  {'paper':12s}"
            for m in METHODS:
                v, b = PAPER[key][m], PAPER[key]["min_space"]
                pct = "  --  " if m == "min_space" else f"{100 * (v - b) / b:+6.1f}%"
                prow += f"{pct:>12s} {v:9.1f} cm^2      "
            lines.append(prow)
    for m, r in res["methods"].items():
        lines.append(f"  {m:15s} completed {'yes' if r['completed'] else 'NO '}: ok {r['ok_rate']:.1%}, "
                     f"joint-limit violations {r['joint_limit_violations']} (max {r['joint_limit_max_excess_deg']:.1f} deg), "
                     f"velocity violations {r['velocity_violations']}, at a limit {r['near_limit_fraction']:.0%}, "
                     f"tip error max {r['tip_error_max_mm']:.3f} mm, RCM max {r['rcm_error_max_mm']:.3f} mm")
    lines.append(f"  elbow ordering (hull): {ordering(res['methods'])}; min_space smallest elbow area "
                 f"(of the strategies that completed): {'yes' if res['min_space_smallest_elbow'] else 'NO'}; "
                 f"smallest fan: {'yes' if res['min_space_smallest_elbow_fan'] else 'NO'}; "
                 f"smallest total: {'yes' if res['min_space_smallest_total'] else 'NO'}")
    lines.append(f"  (elbow: {ELBOW_REGION}; fan: {ELBOW_COLUMNS['elbow_fan_cm2']}; total: union of the swept "
                 f"projected links thickened by {res['link_radius_m'] * 100:.0f} cm (arm) and "
                 f"{res['tool_radius_m'] * 1e3:.1f} mm (instrument))")
    return "\n".join(lines)


def plot(res: dict, out_dir: str, name: str = "fig6.png") -> str:
    """Fig 6: four panels, the floor footprint of each resolution (needs keep_geometry=True)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if "geometry" not in res:
        raise ValueError("plot needs footprint(..., keep_geometry=True)")
    os.makedirs(out_dir, exist_ok=True)
    fig, axes = plt.subplots(2, 2, figsize=(10, 9), sharex=True, sharey=True)
    cm = 100.0
    for ax, m in zip(axes.ravel(), METHODS):
        g = res["geometry"][m]
        if g["total"] is not None:
            _fill(ax, g["total"], "0.75", "total footprint", cm)
        _fill(ax, g["fan"], "tab:orange", "swept by S->E (fan)", cm)
        _fill(ax, g["elbow"], "tab:red", "elbow track hull", cm)
        P = g["points"]
        ax.plot(P[:, 1, 0] * cm, P[:, 1, 1] * cm, "-", color="darkred", lw=0.8, label="elbow E")
        ax.plot(P[:, 2, 0] * cm, P[:, 2, 1] * cm, "-", color="tab:blue", lw=0.8, label="wrist Wr")
        ax.plot(P[:, 4, 0] * cm, P[:, 4, 1] * cm, "-", color="k", lw=0.8, label="tip T")
        ax.plot([P[0, 0, 0] * cm], [P[0, 0, 1] * cm], "k+", ms=10)
        r = res["methods"][m]
        done = "" if r["completed"] else " (not executable)"
        ax.set_title(f"{LABELS[m]}{done}\nelbow {r['elbow_cm2']:.1f} cm$^2$ (hull), fan {r['elbow_fan_cm2']:.0f}, "
                     f"total {r['total_cm2']:.0f} cm$^2$",
                     fontsize=10)
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("x0 [cm]")
    for ax in axes[:, 0]:
        ax.set_ylabel("y0 [cm]")
    axes[0, 0].legend(loc="best", fontsize=7)
    fig.suptitle("Fig 6: floor (x0y0) space occupied by the slave arm during the task", fontsize=11)
    fig.tight_layout()
    path = os.path.join(out_dir, name)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fill(ax, geom, color, label, scale):
    from shapely.geometry import MultiPolygon, Polygon

    polys = []
    if isinstance(geom, Polygon):
        polys = [geom]
    elif isinstance(geom, MultiPolygon):
        polys = list(geom.geoms)
    else:
        polys = [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon)]
    for i, p in enumerate(polys):
        x, y = p.exterior.xy
        ax.fill(np.asarray(x) * scale, np.asarray(y) * scale, color=color, alpha=0.6,
                label=label if i == 0 else None, lw=0)
        for hole in p.interiors:
            hx, hy = hole.xy
            ax.fill(np.asarray(hx) * scale, np.asarray(hy) * scale, color="white", lw=0)


# ------------------------------------------------------------------------------------------------
# Sensitivity of Table II (`vf-drake footprint --sweep`)

# One factor at a time around the default case (the scenario's E-hat and eps_theta, the diagram's
# q0, subject 0).
SWEEP_ELBOW_X = (0.0, -0.1, -0.2, 0.1)  # E-hat x [m] (y = 0): on the axis, behind it, in front
SWEEP_ELBOW_DZ = (-0.2, 0.0, 0.2)  # E-hat height relative to d1 + d3 [m]
SWEEP_EPS_THETA = (0.05, 0.1, 0.15, 0.2, 0.3)  # [rad]
SWEEP_ETA_DEG = (-60.0, -30.0, 30.0, 60.0)  # arm angle of q0 relative to the default's [deg]
SWEEP_BRANCHES = ((2,), (4,), (6,), (2, 6))  # joints whose sign flips (other shoulder/elbow/wrist branch)


def _q0_variants(kin, X0, q0, eta_deg, branches):
    """(label, q0 or None, reason) for the arm-angle and branch variants of q0 at pose X0."""
    out = []
    eta0 = kin.arm_angle(q0)
    for d in eta_deg:
        sol = kin.inverse(X0, eta0 + math.radians(d), q_near=q0)
        out.append((f"eta0 {d:+.0f} deg", sol.q if sol.ok else None, sol.reason))
    for flip in branches:
        near = q0.copy()
        for j in flip:
            near[j - 1] = -near[j - 1]
        sol = kin.inverse(X0, eta0, q_near=near)
        same = sol.ok and all(np.sign(sol.q[j - 1]) == np.sign(near[j - 1]) for j in flip)
        label = "branch " + ",".join(f"-q{j}" for j in flip)
        out.append((label, sol.q if same else None, "" if same else "no configuration in that branch within the limits"))
    return out


def sweep(scenario, subjects: int = 12, duration: float | None = None, *, elbow_x=SWEEP_ELBOW_X,
          elbow_dz=SWEEP_ELBOW_DZ, eps_theta=SWEEP_EPS_THETA, eta_deg=SWEEP_ETA_DEG, branches=SWEEP_BRANCHES,
          psi: float = 0.0, eq1: str = "auto", source: str = "diagram", progress: bool = False) -> dict:
    """The sensitivity study of Table II (module docstring): one footprint per case (elbow areas
    only, no total), one factor varied at a time around the default case.

    subjects: simulated subjects (seeds 0 .. subjects-1; seed 0 is the default case's); source: their
    trajectories (`default_tip_trajectory`).
    Returns {"cases": [rows], "summary": {...}}; a row has the factor, its value, the elbow columns
    and `completed` of each strategy, the hull ordering and whether min_space is smallest."""

    if int(subjects) != subjects or subjects < 1:
        raise ValueError(f"subjects must be an integer >= 1, got {subjects}")
    kin = make_kinematics(scenario)
    h = kin.d1 + kin.d3
    tip0, desc0 = default_tip_trajectory(scenario, source, 0, duration)
    poses0, _, _ = tip_poses(make_trocar(scenario), tip0, psi, eq1)
    q0 = default_q0(scenario, kin, poses0)
    cache: dict = {}
    rows = []
    skipped = []

    def skip(factor, value, reason):
        skipped.append({"factor": factor, "value": value, "reason": " ".join(str(reason).split())})
        if progress:
            print(f"  case {factor} {value}: skipped: {skipped[-1]['reason']}", flush=True)

    def case(factor, value, **kw):
        kw.setdefault("tip", tip0)
        kw.setdefault("q0", q0)
        kw.setdefault("description", desc0)
        try:
            res = footprint(scenario, psi=psi, eq1=eq1, total=False, pinv_cache=cache, **kw)
        except ValueError as e:  # a trajectory the trocar refuses, or no start configuration: recorded
            skip(factor, value, e)
            return
        row = {"factor": factor, "value": value, "eq1": res["eq1"], "elbow_target_m": res["elbow_target_m"],
               "eps_theta": res["eps_theta"], "q0": res["q0"], "trajectory": res["trajectory"],
               "methods": {m: {k: r[k] for k in ("elbow_cm2", "elbow_fan_cm2", "elbow_disc_cm2", "completed",
                                                 "joint_limit_violations", "near_limit_fraction", "ok_rate")}
                           for m, r in res["methods"].items()},
               "ordering": ordering(res["methods"]), "min_space_smallest": res["min_space_smallest_elbow"],
               "min_space_smallest_fan": res["min_space_smallest_elbow_fan"]}
        rows.append(row)
        if progress:
            print(f"  case {len(rows)}: {factor} {value}: {row['ordering']}", flush=True)

    case("default", "default")
    default_E = elbow_target_point(scenario, kin, "scenario")
    for x in elbow_x:
        for dz in elbow_dz:
            E = np.array([x, 0.0, h + dz])
            if np.allclose(E, default_E):
                continue
            case("elbow_target", f"({x:+.2f}, 0, {h + dz:.2f}) m" + (" on z0" if x == 0.0 else ""), elbow_target=E)
    default_eps = float(scenario.ik.params.get("eps_theta", 0.1))
    for e in eps_theta:
        if not math.isclose(e, default_eps):
            case("eps_theta", f"{e:g} rad", eps_theta=e)
    for label, q, reason in _q0_variants(kin, poses0[0], q0, eta_deg, branches):
        if q is None:
            skip("q0", label, reason)
        else:
            case("q0", label, q0=q)
    for seed in range(1, int(subjects)):
        try:
            tip, desc = default_tip_trajectory(scenario, source, seed, duration)
        except ValueError as e:  # the subject's run refused (e.g. a failed diagram run): recorded
            skip("subject", f"seed {seed}", e)
            continue
        case("subject", f"seed {seed}", tip=tip, q0=None, description=desc)
    return {"cases": rows, "skipped": skipped, "summary": summarize(rows), "duration_s": duration,
            "subjects": int(subjects)}


def summarize(rows) -> dict:
    """How often min_space gives the smallest elbow area (hull; the fan and the disc union beside),
    overall and per factor, and the cases where it does not (by the hull)."""
    disc = [smallest_is_min_space(r["methods"], "elbow_disc_cm2") for r in rows]
    out = {"holds": sum(r["min_space_smallest"] for r in rows), "cases": len(rows),
           "holds_fan": sum(r["min_space_smallest_fan"] for r in rows), "holds_disc": sum(disc),
           "by_factor": {}, "fails": []}
    for r, d in zip(rows, disc):
        f = out["by_factor"].setdefault(r["factor"], {"holds": 0, "cases": 0, "holds_fan": 0, "holds_disc": 0})
        f["holds"] += int(r["min_space_smallest"])
        f["holds_fan"] += int(r["min_space_smallest_fan"])
        f["holds_disc"] += int(d)
        f["cases"] += 1
        if not r["min_space_smallest"]:
            out["fails"].append({"factor": r["factor"], "value": r["value"], "ordering": r["ordering"]})
    return out


def format_sweep(res: dict) -> str:
    """The sensitivity table: one row per case, then the count."""
    s = res["summary"]
    lines = [f"Table II sensitivity: {s['cases']} cases ({res['subjects']} subjects"
             + (f", first {res['duration_s']:g} s of each trajectory" if res["duration_s"] else ", whole task")
             + f"); elbow area = {ELBOW_REGION} [cm^2]; (x) = not executable"]
    lines.append(f"  {'factor':13s}{'value':28s}" + "".join(f"{SHORT[m]:>20s}" for m in METHODS) + "  smallest")
    for r in res["cases"]:
        cells = "".join(f"{r['methods'][m]['elbow_cm2']:16.1f}{'' if r['methods'][m]['completed'] else '(x)':>4s}"
                        for m in METHODS)
        lines.append(f"  {r['factor']:13s}{r['value']:28s}{cells}  {'min_space' if r['min_space_smallest'] else r['ordering'].split(' < ')[0]}")
    for k in res.get("skipped", []):
        lines.append(f"  {k['factor']:13s}{k['value']:28s}  skipped: {k['reason']}")
    skipped = res.get("skipped", [])
    lines.append(f"\n  min-space gives the smallest elbow area in {s['holds']} of {s['cases']} cases "
                 f"(fan swept by S->E: {s['holds_fan']} of {s['cases']}; union of the elbow's discs: "
                 f"{s['holds_disc']} of {s['cases']})"
                 + (f"; {len(skipped)} case(s) skipped, not counted (reasons above)" if skipped else ""))
    for f, c in s["by_factor"].items():
        lines.append(f"    {f:13s} {c['holds']} of {c['cases']} (fan {c['holds_fan']}, discs {c['holds_disc']})")
    if s["fails"]:
        lines.append("  fails: " + "; ".join(f"{x['factor']} {x['value']} ({x['ordering']})" for x in s["fails"]))
    return "\n".join(lines)


def plot_sweep(res: dict, out_dir: str, name: str = "table2_sensitivity.png") -> str:
    """One panel per factor: the elbow area (hull) of each strategy in each case; hollow markers for
    a strategy that did not complete."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    factors = list(dict.fromkeys(r["factor"] for r in res["cases"] if r["factor"] != "default"))
    default = next((r for r in res["cases"] if r["factor"] == "default"), None)
    fig, axes = plt.subplots(1, max(1, len(factors)), figsize=(4.2 * max(1, len(factors)), 4.6), squeeze=False)
    colors = {"min_space": "tab:red", "joint_velocity": "tab:blue", "joint_limits": "tab:green",
              "pseudo_inverse": "0.3"}
    for ax, f in zip(axes[0], factors):
        rows = ([default] if default else []) + [r for r in res["cases"] if r["factor"] == f]
        x = np.arange(len(rows))
        for m in METHODS:
            y = [r["methods"][m]["elbow_cm2"] for r in rows]
            done = np.array([r["methods"][m]["completed"] for r in rows])
            ax.plot(x, y, "-", color=colors[m], lw=0.8, alpha=0.6)
            ax.plot(x[done], np.asarray(y)[done], "o", color=colors[m], label=SHORT[m])
            ax.plot(x[~done], np.asarray(y)[~done], "o", mfc="none", color=colors[m])
        c = res["summary"]["by_factor"][f]
        ax.set_title(f"{f}: min space smallest in {c['holds']} of {c['cases']}", fontsize=10)
        ax.set_xticks(x)
        ax.set_xticklabels([r["value"] for r in rows], rotation=70, fontsize=7)
        ax.set_ylabel("elbow area (hull) [cm$^2$]")
        ax.grid(True, alpha=0.3)
    axes[0][0].legend(fontsize=7)
    s = res["summary"]
    fig.suptitle(f"Table II sensitivity: min-space gives the smallest elbow area in {s['holds']} of {s['cases']} "
                 "cases (first point of each panel: the default case; hollow: not executable)", fontsize=10)
    fig.tight_layout()
    path = os.path.join(out_dir, name)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------------
# `vf-drake footprint` (its options are declared in vf_drake/cli.py)


def run(*, scenario: str = "default", log: str | None = None, source: str = "diagram", seed: int = 0,
        duration: float | None = None, elbow_target: str = "scenario", eps_theta: float | None = None,
        psi: float = 0.0, eq1: str = "auto", link_radius: float = LINK_RADIUS,
        tool_radius: float = TOOL_RADIUS, sweep_study: bool = False, subjects: int = 12,
        plot_dir: str | None = None) -> dict:
    """Table II for the scenario (name or file): the tip trajectory of `log` (its tip_reference) or
    of `source`, printed beside the paper's (see `footprint`); sweep_study: the sensitivity study
    over `subjects` instead (see `sweep`); plot_dir: write the figure there."""
    scenario = load_scenario(scenario)
    if sweep_study:
        res = sweep(scenario, subjects=subjects, duration=duration, psi=psi, eq1=eq1, source=source,
                    progress=True)
        print(format_sweep(res))
        if plot_dir:
            print(f"figure: {plot_sweep(res, plot_dir)}")
        return res
    tip = q0 = desc = None
    if log:
        data = load_log(log)
        if "tip_reference" not in data:
            raise ValueError(f"{log} has no tip_reference")
        t = np.asarray(data["t"], dtype=float)
        step = max(1, int(round((1.0 / scenario.rates.reference_hz) / max(np.median(np.diff(t)), 1e-9))))
        keep = np.ones(t.size, dtype=bool) if duration is None else t <= t[0] + duration
        tip = np.asarray(data["tip_reference"], dtype=float)[keep][::step]
        if "q_command" in data:
            q0 = np.asarray(data["q_command"], dtype=float)[0]
        desc = f"log {log} (tip_reference, every {step}th sample)"
    res = footprint(scenario, tip, q0, source=source, seed=seed, duration=duration,
                    link_radius=link_radius, tool_radius=tool_radius,
                    keep_geometry=bool(plot_dir), description=desc, elbow_target=elbow_target,
                    psi=psi, eq1=eq1, eps_theta=eps_theta)
    print(format_table(res))
    if plot_dir:
        print(f"figure: {plot(res, plot_dir)}")
        res.pop("geometry", None)
        res.pop("tip", None)
    return res
