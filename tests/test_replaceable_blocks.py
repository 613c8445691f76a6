"""Diagram-level tests of the replaceable blocks: `build_teleop_diagram(scenario, <block>=system)`.

Each block replaced by a trivial system of its contract's ports (constant outputs, the values the
project's block gives at the start) builds and runs; a wrong port is refused at build time with
the block and the port named; a replaced fixture changes the force as it should.
"""

import copy
import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from vf_drake.diagram import build_teleop_diagram, make_simulator, read_log
from vf_drake.fixtures import force_magnitude
from vf_drake.metrics import rcm_errors
from vf_drake.scenario import load_scenario
from vf_drake.systems.contracts import BLOCKS, CONTRACTS
from vf_drake.systems.supervisor import ENABLED, FAULT

DURATION = 0.3  # [s] of each run


class ConstantBlock(LeafSystem):
    """The block `block` with its contract's ports, every output a constant (inputs unread)."""

    def __init__(self, block, values, drop=None, resize=None):
        super().__init__()
        contract = CONTRACTS[block]
        for spec in contract.ports:
            if spec.name == drop:
                continue
            size = resize[1] if resize and spec.name == resize[0] else spec.size
            if spec.direction == "in":
                if spec.value_type is None:
                    self.DeclareVectorInputPort(spec.name, size)
                else:
                    self.DeclareAbstractInputPort(spec.name, AbstractValue.Make(spec.value_type()))
            elif spec.value_type is None:
                v = np.resize(np.asarray(values[spec.name], dtype=float), size)
                self.DeclareVectorOutputPort(spec.name, size, lambda c, o, v=v: o.SetFromVector(v),
                                             prerequisites_of_calc={self.nothing_ticket()})
            else:
                x = values[spec.name]
                self.DeclareAbstractOutputPort(spec.name, lambda x=x: AbstractValue.Make(x),
                                               lambda c, o, x=x: o.set_value(x),
                                               prerequisites_of_calc={self.nothing_ticket()})


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


@pytest.fixture(scope="module")
def initial_outputs(scenario):
    """Every output of every block of the project's diagram at the start: block -> name -> value."""
    td = build_teleop_diagram(scenario, log=False)
    root = make_simulator(td).get_context()
    out = {}
    for block in BLOCKS:
        system = td[block]
        ctx = system.GetMyContextFromRoot(root)
        out[block] = {p.name: system.GetOutputPort(p.name).Eval(ctx) for p in CONTRACTS[block].outputs}
        for name, value in out[block].items():
            out[block][name] = np.array(value, copy=True) if isinstance(value, np.ndarray) else value
    return out


def _run(scenario, duration=DURATION, **blocks):
    td = build_teleop_diagram(scenario, **blocks)
    sim = make_simulator(td)
    sim.AdvanceTo(duration)
    return td, read_log(td, sim.get_context())


# The logged signal that shows each block's (constant) output: block -> (log key, output port).
SHOWN = {
    "master": None,  # the master's output goes through the teleop mapping and the trocar block
    "trocar": ("tip_reference", "p_BT_desired"),
    "inverse_kinematics": ("eta", "eta"),
    "station": ("q_measured", "lwr.position_measured"),
    "forward_kinematics": ("tip_measured", "p_BT_measured"),
    "surface_generator": ("closest_point", "closest_point"),
    "virtual_fixture": ("vf_force", "force_B"),
}


@pytest.mark.parametrize("block", BLOCKS)
def test_each_block_replaced_by_a_trivial_system_builds_and_runs(scenario, initial_outputs, block):
    replacement = ConstantBlock(block, initial_outputs[block])
    td, log = _run(scenario, **{block: replacement})
    assert td[block] is replacement and td.diagram.GetSubsystemByName(block) is replacement
    assert log["t"][-1] == pytest.approx(DURATION)
    for name in ("q_command", "q_measured", "force", "tip_measured"):
        assert np.isfinite(log[name]).all(), name
    if SHOWN[block] is not None:
        key, port = SHOWN[block]
        expected = np.broadcast_to(np.ravel(initial_outputs[block][port]), log[key].reshape(len(log["t"]), -1).shape)
        np.testing.assert_allclose(log[key].reshape(expected.shape)[1:], expected[1:], atol=1e-12)
    else:  # a master held still: the slave's reference holds where it started
        assert np.ptp(log["tip_reference"], axis=0).max() < 1e-9


@pytest.mark.parametrize("block", BLOCKS)
def test_a_missing_port_is_refused_naming_the_block_and_the_port(initial_outputs, scenario, block):
    spec = [p for p in CONTRACTS[block].ports if p.required][-1]
    wrong = ConstantBlock(block, initial_outputs[block], drop=spec.name)
    with pytest.raises(ValueError, match=rf"^{block}: {spec.direction}put port '{spec.name}' "
                                         rf"\({spec.kind}\) is missing$"):
        build_teleop_diagram(scenario, **{block: wrong})


@pytest.mark.parametrize("block", BLOCKS)
def test_a_port_of_the_wrong_size_is_refused_naming_the_block_and_the_port(initial_outputs, scenario, block):
    spec = next(p for p in CONTRACTS[block].ports if p.value_type is None)
    wrong = ConstantBlock(block, initial_outputs[block], resize=(spec.name, spec.size + 1))
    with pytest.raises(ValueError, match=rf"^{block}: {spec.direction}put port '{spec.name}' is "
                                         rf"{spec.size + 1}, expected {spec.size}$"):
        build_teleop_diagram(scenario, **{block: wrong})


class SpringFixture(LeafSystem):
    """A replacement fixture: a linear spring toward the closest point, f_B = k (p_C - p_T)."""

    def __init__(self, k, to_master):
        super().__init__()
        self.k, self.to_master = k, to_master
        self.ports = CONTRACTS["virtual_fixture"].declare(
            self, {"force_B": self._force_B, "force": self._force})

    def _force_B(self, context, output):
        p, c = self.ports["p_BT"].Eval(context), self.ports["closest_point"].Eval(context)
        output.SetFromVector(self.k * (c - p))

    def _force(self, context, output):
        output.SetFromVector(self.to_master @ self.ports["force_B"].Eval(context))


def test_a_replaced_fixture_changes_the_force_as_expected(scenario):
    """The surgeon's approach from above the tissue, with the paper's eq (9) and with a spring of
    100 N/m: each log's vf_force is its law at the logged tip and closest point, and the force to
    the master is that force in M, through the force guard (at most safety.max_force)."""
    td0, eq9 = _run(scenario, duration=0.5)
    mapping = td0.mapping
    to_master = mapping.force_to_master_matrix(scenario.virtual_fixture.force_scale)
    td, spring = _run(scenario, duration=0.5, virtual_fixture=SpringFixture(100.0, to_master))
    vf = scenario.virtual_fixture
    for log, law in ((eq9, lambda d: force_magnitude(d, vf.f_max, vf.d_f)), (spring, lambda d: 100.0 * d)):
        d = log["closest_point"] - log["tip_measured"]
        delta = np.linalg.norm(d, axis=1)
        expected = law(delta)[:, None] * d / np.maximum(delta, 1e-12)[:, None]
        np.testing.assert_allclose(log["vf_force"], expected, atol=1e-9)
        engaged = log["state"] == ENABLED
        assert engaged[-100:].all()
        f_M = log["vf_force"][engaged] @ to_master.T
        n = np.linalg.norm(f_M, axis=1, keepdims=True)
        guarded = f_M * np.minimum(1.0, scenario.safety.max_force / np.maximum(n, 1e-300))
        np.testing.assert_allclose(log["force"][engaged], guarded, atol=1e-9)
    # Both pull the tip down toward the tissue (-z in B); the spring less at this distance, and
    # the hand, which feels it, follows another way.
    f0, f1 = eq9["vf_force"][-1], spring["vf_force"][-1]
    assert f0[2] < 0 and f1[2] < 0 and np.linalg.norm(f1) < np.linalg.norm(f0) - 0.1
    assert np.abs(eq9["tip_measured"][-1] - spring["tip_measured"][-1]).max() > 1e-5


def test_a_replacement_station_refuses_hardware_and_a_replacement_fixture_vf_enabled(
        initial_outputs, scenario):
    station = ConstantBlock("station", initial_outputs["station"])
    with pytest.raises(ValueError, match="^station: a replacement station takes neither hardware"):
        build_teleop_diagram(scenario, station=station, hardware=True)
    fixture = ConstantBlock("virtual_fixture", initial_outputs["virtual_fixture"])
    with pytest.raises(ValueError, match="^virtual_fixture: vf_enabled configures"):
        build_teleop_diagram(scenario, virtual_fixture=fixture, vf_enabled=False)
    # A replacement's force reaches the master whatever the scenario says of the project's fixture.
    off = copy.deepcopy(scenario)
    off.virtual_fixture.enabled = False
    assert build_teleop_diagram(off).vf_enabled is False
    assert build_teleop_diagram(off, virtual_fixture=fixture).vf_enabled is True


class HostileBlock(LeafSystem):
    """A block of the right ports whose vector outputs are hostile: NaN, or huge values (1e9),
    alternating every 50 ms with `mode` "mixed"."""

    def __init__(self, block, mode, values):
        super().__init__()
        self.mode = mode
        calcs = {spec.name: self._calc(spec, values[spec.name]) for spec in CONTRACTS[block].outputs}
        CONTRACTS[block].declare(self, calcs)

    def _calc(self, spec, good):
        rng = np.random.default_rng(1)

        def calc(context, output):
            mode = self.mode
            if mode == "mixed":
                mode = ("nan", "huge")[int(context.get_time() / 0.05) % 2]
            size = output.size()
            output.SetFromVector(np.full(size, np.nan) if mode == "nan"
                                 else 1e9 * rng.choice([-1.0, 1.0], size))
        if spec.name == "status":  # the IK claims success throughout
            return lambda context, output: output.SetFromVector(good)
        return calc


@pytest.mark.parametrize("mode", ["nan", "huge", "mixed"])
def test_the_guard_holds_with_a_hostile_inverse_kinematics(scenario, initial_outputs, mode):
    """Whatever the IK outputs, the command to the station is finite, within the joint limits
    (less the margin) and their velocity, and keeps the instrument in the trocar; the supervisor
    faults and the force to the master is zero."""
    td, log = _run(scenario, duration=1.0,
                   inverse_kinematics=HostileBlock("inverse_kinematics", mode, initial_outputs["inverse_kinematics"]))
    kin, margin = td.kinematics, scenario.safety.joint_margin
    q = log["q_command"]
    assert np.isfinite(q).all()
    assert np.all(q >= kin.q_min + margin - 1e-12) and np.all(q <= kin.q_max - margin + 1e-12)
    step = np.abs(np.diff(q[:: int(scenario.rates.haptic_hz / scenario.rates.reference_hz)], axis=0))
    assert np.all(step <= kin.qd_max / scenario.rates.reference_hz + 1e-12)
    # the guard lets a step move the axis up to max_rcm_error (1 mm) off the trocar, and the arm
    # stays within the 1 mm too
    bound = scenario.safety.max_rcm_error
    assert rcm_errors(q, log["trocar"], float(log["tool_length"])).max() <= bound + 1e-9
    assert rcm_errors(log["q_measured"], log["trocar"], float(log["tool_length"])).max() <= 1e-3
    assert log["guard_refusals"][-1] > 0 and log["state"][-1] == FAULT
    # from the fault on, the command is held (the last safe one, near the start)
    held = np.flatnonzero(log["state"] == FAULT)[0] + 2 * int(scenario.rates.haptic_hz / scenario.rates.reference_hz)
    assert np.ptp(q[held:], axis=0).max() < 1e-12
    assert np.abs(q[-1] - td.q_initial).max() < 0.01
    assert np.all(log["force"][log["state"] != ENABLED] == 0.0)


@pytest.mark.parametrize("mode", ["nan", "huge", "mixed"])
def test_the_force_guard_holds_with_a_hostile_fixture(scenario, initial_outputs, mode):
    """Whatever the fixture outputs, the force to the master is finite, at most
    safety.max_force, and zero outside ENABLED; the slave keeps the trocar."""
    td, log = _run(scenario, duration=1.0,
                   virtual_fixture=HostileBlock("virtual_fixture", mode, initial_outputs["virtual_fixture"]))
    f = log["force"]
    assert np.isfinite(f).all()
    assert np.linalg.norm(f, axis=1).max() <= scenario.safety.max_force + 1e-9
    assert np.all(f[log["state"] != ENABLED] == 0.0)
    if mode == "huge":  # clamped, not dropped: the hand feels max_force
        assert np.linalg.norm(f[log["state"] == ENABLED], axis=1).min() == pytest.approx(scenario.safety.max_force)
    assert np.isfinite(log["q_command"]).all()
    assert rcm_errors(log["q_measured"], log["trocar"], float(log["tool_length"])).max() <= 1e-3


def _depth_below_surface(surface, points):
    """How far [m] each point lies below the reconstructed surface (0 above it)."""
    return np.array([max(0.0, -surface.closest_point(p).signed_distance) for p in points])


class DivingTrocar(LeafSystem):
    """A hostile trocar block: from 0.1 s on, a desired pose (eq 1, through the real trocar) with
    the tip 5 cm under the tissue, whatever the master does."""

    def __init__(self, values, X_deep):
        super().__init__()
        calcs = {name: (lambda c, o, v=np.asarray(v): o.SetFromVector(v)) for name, v in values.items()
                 if name != "X_BT_desired"}
        X0 = values["X_BT_desired"]
        calcs["X_BT_desired"] = lambda c, o: o.set_value(X_deep if c.get_time() >= 0.1 else X0)
        CONTRACTS["trocar"].declare(self, calcs)


def test_the_forbidden_region_holds_with_a_trocar_block_that_dives_into_the_tissue(scenario, initial_outputs):
    td0 = build_teleop_diagram(scenario, log=False)
    p0 = initial_outputs["trocar"]["X_BT_desired"].translation()
    p_deep = p0.copy()
    p_deep[2] = td0.surface.closest_point(p0).point[2] - 0.05
    X_deep = RigidTransform(td0.trocar.tip_pose(p_deep, 0.0).X_BT)
    td, log = _run(scenario, duration=1.5, trocar=DivingTrocar(initial_outputs["trocar"], X_deep))
    limit = scenario.safety.max_penetration
    assert _depth_below_surface(td.surface, log["tip_reference"][::10]).max() <= limit + 1e-6
    assert _depth_below_surface(td.surface, log["tip_measured"][::10]).max() <= limit + 1e-3
    assert log["tip_reference"][-1][2] < p0[2] - 0.01  # it did go down, to the region's boundary


def test_the_forbidden_region_holds_with_a_hostile_fixture_pushing_the_hand(scenario, initial_outputs):
    """A fixture that pushes the hand into the tissue with 1e9 N: the hand feels at most
    safety.max_force, and the tip reference stays out of the forbidden region."""
    td0 = build_teleop_diagram(scenario, log=False)
    down_M = td0.mapping.force_to_master_matrix(1.0) @ np.array([0.0, 0.0, -1e9])
    values = {"force_B": np.array([0.0, 0.0, -1e9]), "force": down_M}
    td, log = _run(scenario, duration=2.0, virtual_fixture=ConstantBlock("virtual_fixture", values))
    assert np.linalg.norm(log["force"], axis=1).max() <= scenario.safety.max_force + 1e-9
    limit = scenario.safety.max_penetration
    assert _depth_below_surface(td.surface, log["tip_reference"][::10]).max() <= limit + 1e-6
    assert _depth_below_surface(td.surface, log["tip_measured"][::10]).max() <= limit + 1e-3


def test_the_measured_tip_is_the_stations_and_a_replaced_forward_kinematics_takes_its_place(scenario):
    """One computation of the tip pose: the force path reads the station's lwr.tip_pose_measured
    (its forward kinematics is the diagram's forward_kinematics block); a replacement block (here
    the kinematics of a 50 mm shorter instrument) takes its place, from the measured joints."""
    from vf_drake.kinematics import LwrKinematics
    from vf_drake.systems.forward_kinematics import ForwardKinematicsSystem

    td, log = _run(scenario, duration=0.1)
    assert td["forward_kinematics"] is td["station"].GetSubsystemByName("tip_pose")
    assert not td.diagram.HasSubsystemNamed("forward_kinematics")
    kin = LwrKinematics(tool_length=scenario.robot.tool_length)
    expected = np.array([kin.forward(q)[:3, 3] for q in log["q_measured"]])
    np.testing.assert_allclose(log["tip_measured"], expected, atol=1e-12)

    short = LwrKinematics(tool_length=scenario.robot.tool_length - 0.05)
    replacement = ForwardKinematicsSystem(short)
    td, log = _run(scenario, duration=0.1, forward_kinematics=replacement)
    assert td["forward_kinematics"] is td.diagram.GetSubsystemByName("forward_kinematics") is replacement
    expected = np.array([short.forward(q)[:3, 3] for q in log["q_measured"]])
    np.testing.assert_allclose(log["tip_measured"], expected, atol=1e-12)
    # 50 mm back along the instrument axis from where the station's tip pose puts it
    axis = np.array([kin.forward(q)[:3, 2] for q in log["q_measured"]])
    full = np.array([kin.forward(q)[:3, 3] for q in log["q_measured"]])
    np.testing.assert_allclose(log["tip_measured"], full - 0.05 * axis, atol=1e-9)
