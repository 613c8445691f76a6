"""The port contracts of the replaceable blocks (vf_drake.systems.contracts)."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from vf_drake.diagram import build_teleop_diagram
from vf_drake.scenario import load_scenario
from vf_drake.systems.contracts import BLOCKS, CONTRACTS, check_block, port_table


@pytest.fixture(scope="module")
def default_blocks():
    td = build_teleop_diagram(load_scenario("default"), log=False)
    return {name: td[name] for name in BLOCKS}


@pytest.mark.parametrize("block", BLOCKS)
def test_the_project_blocks_fulfil_their_contract(default_blocks, block):
    check_block(block, default_blocks[block])
    assert CONTRACTS[block].problems(default_blocks[block]) == []


class _Ports(LeafSystem):
    """A system with the given ports: name -> ('in'|'out', size or RigidTransform)."""

    def __init__(self, ports):
        super().__init__()
        for name, (direction, kind) in ports.items():
            if direction == "in" and kind is RigidTransform:
                self.DeclareAbstractInputPort(name, AbstractValue.Make(RigidTransform()))
            elif direction == "in":
                self.DeclareVectorInputPort(name, kind)
            else:
                self.DeclareVectorOutputPort(name, kind, lambda c, o: o.SetZero())


def test_a_missing_port_is_named_with_its_block():
    fixture = _Ports({"p_BT": ("in", 3), "closest_point": ("in", 3), "force": ("out", 3)})
    with pytest.raises(ValueError, match=r"^virtual_fixture: output port 'force_B' \(3\) is missing$"):
        check_block("virtual_fixture", fixture)


def test_a_wrong_size_is_named_with_its_block_port_and_sizes():
    fixture = _Ports({"p_BT": ("in", 2), "closest_point": ("in", 3), "force_B": ("out", 3),
                      "force": ("out", 3)})
    with pytest.raises(ValueError, match=r"virtual_fixture: input port 'p_BT' is 2, expected 3"):
        check_block("virtual_fixture", fixture)


def test_a_vector_where_a_pose_is_expected_is_refused():
    ik = _Ports({"X_BT_desired": ("in", 16), "q_desired": ("out", 7), "eta": ("out", 1),
                 "status": ("out", 3)})
    with pytest.raises(ValueError, match=r"inverse_kinematics: input port 'X_BT_desired' is 16, "
                                         r"expected RigidTransform"):
        check_block("inverse_kinematics", ik)


def test_every_problem_is_listed_and_unknown_blocks_and_non_systems_are_refused():
    problems = CONTRACTS["station"].problems(_Ports({"lwr.position": ("in", 6)}))
    assert problems[0] == "input port 'lwr.position' is 6, expected 7"
    assert len(problems) == sum(p.required for p in CONTRACTS["station"].ports)
    # an optional port (lwr.status) may be absent, but must fit when present
    assert not any("lwr.status" in p for p in problems)
    wrong_status = _Ports({"lwr.status": ("out", 2)})
    assert "output port 'lwr.status' is 2, expected 5" in CONTRACTS["station"].problems(wrong_status)
    with pytest.raises(ValueError, match="unknown block 'joint_guard'"):
        check_block("joint_guard", _Ports({}))
    with pytest.raises(ValueError, match="trocar: expected a Drake System, got dict"):
        check_block("trocar", {})


def test_a_system_written_with_declare_fulfils_the_contract_and_computes():
    class Fixture(LeafSystem):
        def __init__(self):
            super().__init__()
            self.ports = CONTRACTS["virtual_fixture"].declare(
                self, {"force_B": self._force, "force": self._force})

        def _force(self, context, output):
            d = self.ports["closest_point"].Eval(context) - self.ports["p_BT"].Eval(context)
            output.SetFromVector(2.0 * d)

    fixture = Fixture()
    check_block("virtual_fixture", fixture)
    ctx = fixture.CreateDefaultContext()
    fixture.GetInputPort("p_BT").FixValue(ctx, [0.0, 0.0, 1.0])
    fixture.GetInputPort("closest_point").FixValue(ctx, [0.0, 0.0, 0.5])
    np.testing.assert_allclose(fixture.GetOutputPort("force").Eval(ctx), [0.0, 0.0, -1.0])
    assert fixture.HasDirectFeedthrough(0, 0)  # by default every output reads every input


def test_declare_gives_abstract_ports_their_type_and_needs_every_calc():
    class Ik(LeafSystem):
        def __init__(self, calcs):
            super().__init__()
            CONTRACTS["inverse_kinematics"].declare(self, calcs)

    with pytest.raises(ValueError, match=r"inverse_kinematics: calcs for the outputs \['status'\] missing"):
        Ik({"q_desired": None, "eta": None})
    zero = lambda c, o: o.SetZero()  # noqa: E731
    ik = Ik({"q_desired": zero, "eta": zero, "status": zero})
    check_block("inverse_kinematics", ik)
    assert isinstance(ik.GetInputPort("X_BT_desired").Allocate().get_value(), RigidTransform)


def test_the_port_table_lists_every_block_and_port():
    text = port_table()
    for block, contract in CONTRACTS.items():
        assert text.count(f"{block}: ") == 1
        for port in contract.ports:
            assert f"  {port.name} " in text
