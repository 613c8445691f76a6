"""The task of a scenario: the geometry derived from it and the objects a run is built from.

Layer 1 (configuration), beside vf_drake.scenario (the schema): everything here is a function of a
`Scenario`, computed one way, so that the diagram, the studies, the benchmarks and the hardware
run build the same trocar, mapping and resolver from it.

    points = control_points(scenario)      # (33, 3) control points on the tissue, in B
    path = target_path(scenario)           # (N, 3) polyline drawn on the tissue, in B
    trocar = make_trocar(scenario)         # eq (1): TrocarConstraint at trocar.p_BC
    mapping = make_mapping(scenario)       # p_BT = p_offset + scale R_BM p_M
    resolver = make_resolver(scenario, kin)          # RedundancyResolver of ik.cost
    q0 = initial_configuration(scenario, kin, resolver, trocar, p_BT0, psi0)

The tissue is an elastic sheet stretched across the abdominal cavity at kidney height; it is
modelled as the height field `tissue_height` (a gentle dome over a rectangle), from which the control
points (the eABOS input) and the target path are sampled, unless the scenario lists them explicitly.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from vf_drake.kinematics import HoldArmAngle, LwrKinematics
from vf_drake.redundancy import COSTS as RESOLVER_COSTS
from vf_drake.redundancy import RedundancyResolver
from vf_drake.scenario import Scenario, TissueConfig
from vf_drake.trocar import MasterMapping, TrocarConstraint

# The redundancy costs of `ik.cost` and `--cost`: the resolver's (eqs 5-8), and holding the arm
# angle of the previous configuration (the simplest resolver, a baseline).
COSTS = tuple(RESOLVER_COSTS) + ("hold_arm_angle",)


def rotation_from_rpy_deg(rpy_deg) -> np.ndarray:
    """(3,3) rotation R = Rz(yaw) Ry(pitch) Rx(roll) from roll-pitch-yaw in degrees (Drake's
    RollPitchYaw)."""
    return RollPitchYaw(np.deg2rad(np.asarray(rpy_deg, dtype=float))).ToRotationMatrix().matrix()


def tissue_height(tissue: TissueConfig, x, y):
    """Height z [m, in B] of the tissue at (x, y) [m, in B]: a dome over the rectangle.

    z = z_O + h (1 - u^2)(1 - v^2) with u, v the coordinates relative to the centre divided by the
    half sizes (clipped to the rectangle, so the rim is flat at z_O outside it).
    """
    cx, cy, cz = tissue.p_BO
    ax, ay = tissue.half_size
    u = np.clip((np.asarray(x, dtype=float) - cx) / ax, -1.0, 1.0)
    v = np.clip((np.asarray(y, dtype=float) - cy) / ay, -1.0, 1.0)
    return cz + tissue.dome_height * (1.0 - u * u) * (1.0 - v * v)


def control_points(scenario: Scenario) -> np.ndarray:
    """(N, 3) control points on the tissue in B: the explicit list, or N sampled ones.

    The sampled set is the 4 corners and 4 edge midpoints of the rectangle (so its convex hull is the
    whole tissue) plus a jittered grid inside, shuffled (eABOS takes unordered points).
    """
    t = scenario.tissue
    if t.control_points:
        return np.asarray(t.control_points, dtype=float).copy()
    rng = np.random.default_rng(t.seed)
    ax, ay = t.half_size
    uv = [(-1, -1), (1, -1), (1, 1), (-1, 1), (0, -1), (1, 0), (0, 1), (-1, 0)]
    n_inner = max(t.control_point_count - len(uv), 1)
    k = int(np.ceil(np.sqrt(n_inner)))
    grid = [((i + 0.5) / k * 2 - 1, (j + 0.5) / k * 2 - 1) for i in range(k) for j in range(k)]
    rng.shuffle(grid)
    inner = np.asarray(grid[:n_inner]) + rng.uniform(-0.25, 0.25, (n_inner, 2)) / k
    uv = np.vstack([np.asarray(uv, dtype=float), np.clip(inner, -0.95, 0.95)])
    uv = uv[: t.control_point_count]
    x = t.p_BO[0] + uv[:, 0] * ax
    y = t.p_BO[1] + uv[:, 1] * ay
    pts = np.column_stack([x, y, tissue_height(t, x, y)])
    return pts[rng.permutation(len(pts))]


def _catmull_rom(points: np.ndarray, samples_per_segment: int = 50) -> np.ndarray:
    """A centripetal-free (uniform) Catmull-Rom curve through `points` (M, 2)."""
    p = np.vstack([points[0], points, points[-1]])
    s = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)[:, None]
    out = []
    for i in range(1, len(p) - 2):
        p0, p1, p2, p3 = p[i - 1], p[i], p[i + 1], p[i + 2]
        out.append(
            0.5
            * (
                2 * p1
                + (-p0 + p2) * s
                + (2 * p0 - 5 * p1 + 4 * p2 - p3) * s**2
                + (-p0 + 3 * p1 - 3 * p2 + p3) * s**3
            )
        )
    out.append(points[-1][None, :])
    return np.vstack(out)


def target_path(scenario: Scenario) -> np.ndarray:
    """(N, 3) target path in B: the explicit polyline, or the waypoint curve on the tissue.

    The curve through `path.waypoints_xy` is resampled at `path.spacing` along its length and lifted
    onto `tissue_height` (plus `path.lift`).
    """
    pc = scenario.path
    if pc.points:
        return np.asarray(pc.points, dtype=float).copy()
    t = scenario.tissue
    xy = np.asarray(pc.waypoints_xy, dtype=float) + np.asarray(t.p_BO[:2])
    dense = _catmull_rom(xy)
    seg = np.linalg.norm(np.diff(dense, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(int(np.ceil(s[-1] / pc.spacing)) + 1, 2)
    si = np.linspace(0.0, s[-1], n)
    x = np.interp(si, s, dense[:, 0])
    y = np.interp(si, s, dense[:, 1])
    return np.column_stack([x, y, tissue_height(t, x, y) + pc.lift])


def master_rotation(scenario: Scenario) -> np.ndarray:
    """R_BM of the master mapping."""
    return rotation_from_rpy_deg(scenario.master.rpy_BM_deg)


def master_offset(scenario: Scenario) -> np.ndarray:
    """p_offset of the master mapping: the scenario's, or the centroid of the target path."""
    if scenario.master.p_offset is not None:
        return np.asarray(scenario.master.p_offset, dtype=float)
    return target_path(scenario).mean(axis=0)


def scripted_path_motion(scenario):
    """The default task in the base frame B: (t (N,), p_BT (N, 3)).

    Starts `master.start_height` above the first path point, descends onto it during
    `master.approach_time`, then traces the target path at constant speed until `master.duration`.
    """
    m = scenario.master
    path = target_path(scenario)
    start = path[0] + np.array([0.0, 0.0, m.start_height])
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t_path = m.approach_time + (m.duration - m.approach_time) * s / max(s[-1], 1e-12)
    if m.approach_time > 0:
        t = np.concatenate([[0.0], t_path])
        p = np.vstack([start, path])
    else:
        t, p = t_path, path
    return t, p


def make_trocar(scenario: Scenario) -> TrocarConstraint:
    """The trocar constraint of eq (1): the incision point, its reference axis and the smallest
    insertion of the scenario's `trocar`."""
    t = scenario.trocar
    return TrocarConstraint(np.asarray(t.p_BC, dtype=float), reference_axis=tuple(t.reference_axis),
                            min_depth=t.min_depth)


def base_pose(scenario: Scenario) -> RigidTransform:
    """X_WB, the robot base in the world, from `robot.p_WB` and `robot.rpy_WB_deg`."""
    rpy = RollPitchYaw(np.deg2rad(np.asarray(scenario.robot.rpy_WB_deg, dtype=float)))
    return RigidTransform(rpy, np.asarray(scenario.robot.p_WB, dtype=float))


def make_kinematics(scenario: Scenario) -> LwrKinematics:
    """The LWR 4+ with the scenario's instrument (`robot.tool_length`)."""
    return LwrKinematics(tool_length=scenario.robot.tool_length)


def make_resolver(scenario: Scenario, kin: LwrKinematics, cost: str | None = None):
    """The redundancy resolver of the scenario's cost (or `cost`, one of COSTS):
    `solve(X_BT, q_previous, continuous=True)`, with the acceleration window of
    `station.acceleration_limits` (the joint guard's) for solves given `dq_previous`."""
    cost = scenario.ik.cost if cost is None else cost
    if cost not in COSTS:
        raise ValueError(f"unknown IK cost {cost!r}; choose one of {', '.join(COSTS)}")
    if cost == "hold_arm_angle":
        return HoldArmAngle(kin)
    params = dict(scenario.ik.params)
    params.setdefault("dt", 1.0 / scenario.rates.reference_hz)
    if scenario.ik.attractor is not None and cost == "min_space":
        params["elbow_target"] = np.asarray(scenario.ik.attractor, dtype=float)
    if scenario.ik.obstacles and cost == "obstacles":
        params["obstacles"] = np.asarray(scenario.ik.obstacles, dtype=float)
    if scenario.ik.velocity_scale != 1.0:  # the resolver's velocity window: scaled qd_max
        kin = dataclasses.replace(kin, qd_max=kin.qd_max * scenario.ik.velocity_scale)
    margin = scenario.safety.joint_margin
    if margin > 0:  # plan within the limits the guard enforces
        kin = dataclasses.replace(kin, q_min=kin.q_min + margin, q_max=kin.q_max - margin)
    # the acceleration window: the IK's steps are the ones the joint guard passes whole
    params.setdefault("acceleration_limits", np.asarray(scenario.station.acceleration_limits, dtype=float))
    try:
        return RedundancyResolver(kin, cost=cost, **params)
    except TypeError as e:
        raise ValueError(f"invalid ik.params for cost {cost!r}: {e}") from e


def make_mapping(scenario: Scenario) -> MasterMapping:
    """The master-to-slave mapping of the scenario: p_BT = p_offset + scale R_BM p_M."""
    return MasterMapping(
        scale=scenario.master.scale, R_BM=master_rotation(scenario), p_offset=master_offset(scenario)
    )


def initial_configuration(scenario: Scenario, kin, resolver, trocar, p_BT_initial, psi: float,
                          region=None):
    """q at the start: the scenario's `robot.initial_q`, or the resolver's solution for the pose of
    eq (1) at the master's initial tip reference, sought from `robot.seed_q`. A master that starts
    out of reach, or outside the forbidden region `region` (a `fixtures.ForbiddenRegion`: below
    the surface or beyond the workspace; e.g. a replayed file whose first sample is a jump),
    starts the arm at the trocar-consistent start of `robot.seed_q` instead (eq (1) at its tip):
    the trocar block re-registers the master onto it at the first ENABLED tick and the rate
    limits bring the reference from there. ValueError (one line, naming the fields) if neither is
    reachable."""
    if scenario.robot.initial_q is not None:
        return np.asarray(scenario.robot.initial_q, dtype=float)
    seed = np.asarray(scenario.robot.seed_q, dtype=float)

    def solve(p_BT):
        tp = trocar.tip_pose(p_BT, psi)
        if not tp.ok:
            return None, f"invalid ({tp.reason})"
        # a global search (not limited to a velocity window around the seed)
        sol = resolver.solve(tp.X_BT, seed, continuous=False)
        if not sol.ok:
            sol = kin.inverse(tp.X_BT, kin.arm_angle(seed), q_near=seed)
        return (np.asarray(sol.q, dtype=float), "") if sol.ok else (None, f"unreachable ({sol.reason})")

    p = np.asarray(p_BT_initial, dtype=float)
    if region is not None and region.limit(p)[1]:
        q, reason = None, "outside the forbidden region (safety.max_penetration, safety.workspace_radius)"
    else:
        q, reason = solve(p)
    if q is None:
        q, seed_reason = solve(kin.forward(seed)[:3, 3])
        if q is None:
            raise ValueError(
                f"no initial configuration: the master's initial tip reference {p} is {reason} and "
                f"the tip of robot.seed_q is {seed_reason}; set robot.initial_q")
    return q
