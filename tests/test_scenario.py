"""Scenario dataclasses, YAML loading and the geometry of the default scenario."""

import dataclasses

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed

from vf_drake import scenario as sc
from vf_drake.kinematics import LwrKinematics
from vf_drake.scenario import Scenario, load_scenario
from vf_drake.task import control_points, master_offset, master_rotation, target_path, tissue_height
from vf_drake.trocar import TrocarConstraint


def test_default_yaml_matches_the_dataclass_defaults():
    """Every field, Drake's config types (plant_config, simulator_config) included, by its YAML."""
    loaded = load_scenario("default")
    defaults = Scenario()
    assert yaml_dump_typed(loaded).splitlines() == yaml_dump_typed(defaults).splitlines()
    assert "default" in sc.list_scenarios()


def test_yaml_string_over_the_defaults():
    s = load_scenario(data="rates: {reference_hz: 1000}\nvirtual_fixture: {f_max: 2.5}\n")
    assert s.rates.reference_hz == 1000.0 and s.rates.haptic_hz == 1000.0
    assert s.virtual_fixture.f_max == 2.5 and s.virtual_fixture.d_f == 0.04
    s = load_scenario("default", data="master: {scale: 3.0}")
    assert s.master.scale == 3.0 and s.name == "default"


def test_load_from_a_file(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("tissue: {control_point_count: 20}\n")
    s = load_scenario(str(f))
    assert s.name == "mine" and control_points(s).shape == (20, 3)


@pytest.mark.parametrize(
    "data, words",
    [
        ("rates: {reference_hz: 2000}", "reference_hz"),
        ("rates: {haptic_hz: -1}", "rates"),
        ("trocar: {p_BC: [1, 2]}", "trocar.p_BC"),
        ("master: {kind: replay}", "master.file"),
        ("master: {kind: joystick}", "master.kind"),
        ("virtual_fixture: {d_f: 0}", "d_f"),
        ("robot: {initial_q: [0, 0, 0]}", "initial_q"),
        ("tissue: {half_size: [0.1, -0.1]}", "half_size"),
        ("ik: {velocity_scale: 2}", "velocity_scale"),
        ("safety: {max_tip_speed: 0}", "safety"),
        ("no_such_field: 1", "invalid scenario"),
        # the probes of issue 12: accepted before, each refused naming its field
        ("robot: {initial_q: [3.0, 0, 0, 0, 0, 0, 0]}", r"robot.initial_q joint 1 .* outside the joint limits"),
        ("rates: {reference_hz: 5}", r"rates.reference_hz must be in \[100, 1000\] Hz"),
        ("virtual_fixture: {f_max: 1.0e30}", "virtual_fixture.f_max"),
        ("virtual_fixture: {d_f: 1.0e-12}", "virtual_fixture.d_f"),
        ("safety: {max_force: 1.0e9}", "safety.max_force"),
        ("safety: {max_joint_step: 1.0e9}", "safety.max_joint_step"),
        ("safety: {max_joint_step: 1.0e-12}", "safety.max_joint_step"),
        ("safety: {max_penetration: -0.001}", "safety.max_penetration"),
        ("tissue: {control_points: [[1000, 0, 0], [1000, 1, 0], [1001, 0, 0], [1001, 1, 0]]}",
         r"tissue.control_points\[0\] .* beyond the arm's reach"),
        ("tissue: {control_points: [[0.6, 0, 0.3], [0.6, 0.1, .nan], [0.7, 0, 0.3], [0.7, 0.1, 0.3]]}",
         r"tissue.control_points\[1\] must be finite"),
        ("trocar: {p_BC: [3.0, 0.0, 0.4]}", "trocar.p_BC .* is not reachable"),
        ("master: {max_speed: 0}", "master.max_speed"),
        ("simulator_config: {integration_scheme: bogus}", "simulator_config.integration_scheme"),
        # upper bounds of the station, the surgeon, poses and the IK's extra inputs
        ("station: {velocity_limit_scale: 1.0e6}", r"station.velocity_limit_scale must be in \(0, 1\]"),
        ("station: {acceleration_limits: [1.0e9, 20, 20, 20, 20, 20, 20]}", "station.acceleration_limits"),
        ("station: {inverse_dynamics: {kp: [1.0e9, 1, 1, 1, 1, 1, 1]}}", "station.driver.kp"),
        ("station: {inverse_dynamics: {kd: [1.0e6, 1, 1, 1, 1, 1, 1]}}", "station.driver.kd"),
        ("station: {inverse_dynamics: {ki: [1.0e9, 0, 0, 0, 0, 0, 0]}}", "station.driver.ki"),
        ("station: {controller: joint_impedance, joint_impedance: {stiffness: [1.0e9, 1, 1, 1, 1, 1, 1]}}",
         "station.driver.stiffness"),
        ("master: {surgeon: {hand_mass: 1.0e9}}", r"master.surgeon.hand_mass must be in \[0.05, 5\] kg"),
        ("master: {surgeon: {force_limit: 1.0e30}}", "master.surgeon.force_limit"),
        ("master: {surgeon: {task_time: 0}}", "master.surgeon.task_time"),
        ("master: {surgeon: {tremor_freq: [8, 1.0e6]}}", "master.surgeon.tremor_freq"),
        ("master: {surgeon: {workspace_radius: 1.0e3}}", "master.surgeon.workspace_radius"),
        ("{rates: {haptic_hz: 250}, master: {surgeon: {hand_stiffness: 5000, hand_mass: 0.05}}}",
         "too stiff for rates.haptic_hz"),
        ("master: {rpy_BM_deg: [1.0e9, 0, 0]}", "master.rpy_BM_deg"),
        ("robot: {p_WB: [1.0e6, 0, 0]}", "robot.p_WB"),
        ("ik: {attractor: [1000, 0, 0]}", "ik.attractor"),
        ("ik: {obstacles: [[1000, 0, 0]]}", r"ik.obstacles\[0\]"),
    ],
)
def test_bad_scenarios_raise_value_error(data, words):
    with pytest.raises(ValueError, match=words):
        load_scenario(data=data)


def test_master_max_speed_is_in_the_schema_and_used():
    from vf_drake.masters import build_master

    s = load_scenario(data="master: {kind: path, max_speed: 0.02}")
    assert s.master.max_speed == 0.02
    tm = build_master(s).teleop_mapping
    assert tm._step == pytest.approx(0.02 / s.rates.reference_hz / s.master.scale)


def test_unknown_scenario_name():
    with pytest.raises(ValueError, match="unknown scenario"):
        load_scenario("no_such_scenario")


def test_control_points_and_path_lie_on_the_tissue():
    s = load_scenario("default")
    pts = control_points(s)
    assert pts.shape == (33, 3)
    np.testing.assert_allclose(pts[:, 2], tissue_height(s.tissue, pts[:, 0], pts[:, 1]))
    c, h = np.asarray(s.tissue.p_BO), np.asarray(s.tissue.half_size)
    assert np.all(np.abs(pts[:, :2] - c[:2]) <= h + 1e-12)
    path = target_path(s)
    np.testing.assert_allclose(path[:, 2], tissue_height(s.tissue, path[:, 0], path[:, 1]))
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps.max() < 1.5 * s.path.spacing
    assert 0.2 < steps.sum() < 0.4  # a path of a few tens of centimetres
    # The path stays inside the convex hull of the control points (the reconstructed surface).
    assert np.all(np.abs(path[:, :2] - c[:2]) < h)


def test_the_instrument_points_down_through_the_trocar_in_reach():
    """Eq (1) accepts every path point, the instrument points down into the abdomen, and the
    arm reaches every path point through the trocar for a wide range of arm angles."""
    s = load_scenario("default")
    trocar = TrocarConstraint(np.asarray(s.trocar.p_BC), min_depth=s.trocar.min_depth)
    kin = LwrKinematics()
    etas = np.linspace(-np.pi, np.pi, 73)
    for p in target_path(s)[::10]:
        tp = trocar.tip_pose(p)
        assert tp.ok, tp.reason
        assert tp.X_BT[2, 2] < -0.6  # z7 points down, within about 50 deg of the vertical
        _, ok, _ = kin.inverse_batch(tp.X_BT, etas)
        assert ok.sum() > 20


@pytest.mark.parametrize("cost", ["min_space", "joint_velocity", "joint_limits", "obstacles"])
def test_every_cost_follows_the_default_path(cost):
    """The resolver, at the reference rate along the scripted task, never fails and keeps every
    joint below a quarter of its velocity limit (no singular spin), for each cost of the scenario."""
    from vf_drake.task import make_resolver, scripted_path_motion

    s = load_scenario("default")
    kin = LwrKinematics()
    res = make_resolver(s, kin, cost)
    trocar = TrocarConstraint(np.asarray(s.trocar.p_BC))
    t, p = scripted_path_motion(s)
    ts = np.arange(0.0, t[-1], 1.0 / s.rates.reference_hz)
    P = np.column_stack([np.interp(ts, t, p[:, i]) for i in range(3)])
    q = res.solve(trocar.tip_pose(P[0]).X_BT, np.asarray(s.robot.seed_q), continuous=False).q
    qs = [q]
    for x in P[1:]:
        sol = res.solve(trocar.tip_pose(x).X_BT, qs[-1])
        assert sol.ok, sol.reason
        qs.append(sol.q)
    qd = np.abs(np.diff(np.asarray(qs), axis=0)) / (ts[1] - ts[0])
    assert np.all(qd < 0.25 * kin.qd_max)


def test_master_mapping_defaults():
    s = load_scenario("default")
    R = master_rotation(s)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, 1], atol=1e-12)  # master "up" is B's up
    np.testing.assert_allclose(master_offset(s), target_path(s).mean(axis=0))


@pytest.mark.parametrize("name", sc.list_scenarios())
def test_every_shipped_scenario_loads(name):
    s = load_scenario(name)
    assert s.name == name
    assert control_points(s).shape[1] == 3 and target_path(s).shape[1] == 3


def test_shipped_variants():
    assert load_scenario("reference_1khz").rates.reference_hz == 1000.0
    assert load_scenario("no_feedback").virtual_fixture.enabled is False


def test_every_surgeon_number_has_bounds():
    from vf_drake.surgeon import SURGEON_BOUNDS, SurgeonConfig

    numbers = {f.name for f in dataclasses.fields(SurgeonConfig) if f.type in ("float", float)}
    assert numbers == set(SURGEON_BOUNDS)
    SurgeonConfig().validate()  # the defaults are within them

