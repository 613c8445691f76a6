"""The port contract of each replaceable block of Fig. 1: what a user's system must have to take
the place of the master, trocar, inverse_kinematics, station, forward_kinematics,
surface_generator or virtual_fixture block in `build_teleop_diagram(scenario, <block>=system)`.

    from vf_drake.systems.contracts import CONTRACTS, check_block
    print(CONTRACTS["virtual_fixture"].table())      # the ports, sizes, units, frames, rates
    check_block("virtual_fixture", MyFixture())      # ValueError naming the block and the port

    class MyFixture(LeafSystem):                     # written against the contract
        def __init__(self):
            super().__init__()
            ports = CONTRACTS["virtual_fixture"].declare(
                self, {"force_B": self._calc_force_B, "force": self._calc_force})
            self.p_BT_input = ports["p_BT"]  # ... and the other inputs, by name

A contract lists the ports the diagram connects or logs (an optional one is connected when the
system has it, and must then fit); a system may have more (left unconnected, or wired by the
user). A vector port has a size; an abstract port carries a value of a given type (a
RigidTransform X_BT). The safety blocks (the supervisor, the force and joint-command guards, and
whatever else the diagram puts on the path to the robot and to the master) are not replaceable:
they sit between the blocks, so a replacement's outputs always pass through them; the `state`
input tells a block whether the supervisor lets the slave follow (the guard holds the command
outside ENABLED whatever the block does).
"""

from __future__ import annotations

from dataclasses import dataclass

from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, PortDataType

from vf_drake.faults import STATUS_SIZE

IN, OUT = "in", "out"


@dataclass(frozen=True)
class PortSpec:
    """One port of a block: name, direction (IN or OUT), size (vector) or value type (abstract)."""

    name: str
    direction: str
    size: int | None = None  # a vector port of this size
    value_type: type | None = None  # an abstract port holding this type (size None)
    unit: str = ""  # unit and frame, for the reader
    rate: str = ""  # R reference, H haptic, P plant step, ft direct feedthrough, "" any
    required: bool = True  # False: the diagram connects it when the system has it

    @property
    def kind(self) -> str:
        return str(self.size) if self.value_type is None else self.value_type.__name__


def _in(name, size=None, unit="", rate="", value_type=None) -> PortSpec:
    return PortSpec(name, IN, size, value_type, unit, rate)


def _out(name, size=None, unit="", rate="", value_type=None, required=True) -> PortSpec:
    return PortSpec(name, OUT, size, value_type, unit, rate, required)


@dataclass(frozen=True)
class BlockContract:
    """The ports a system must have to be the block `block` of the teleoperation diagram."""

    block: str
    summary: str
    ports: tuple[PortSpec, ...]

    @property
    def inputs(self) -> tuple[PortSpec, ...]:
        return tuple(p for p in self.ports if p.direction == IN)

    @property
    def outputs(self) -> tuple[PortSpec, ...]:
        return tuple(p for p in self.ports if p.direction == OUT)

    def problems(self, system) -> list[str]:
        """What is wrong with `system` as this block: one item per missing or mismatched port."""
        out = []
        for spec in self.ports:
            has = system.HasInputPort if spec.direction == IN else system.HasOutputPort
            if not has(spec.name):
                if not spec.required:
                    continue
                out.append(f"{spec.direction}put port '{spec.name}' ({spec.kind}) is missing")
                continue
            get = system.GetInputPort if spec.direction == IN else system.GetOutputPort
            port = get(spec.name)
            found = _port_kind(port)
            if found != spec.kind:
                out.append(f"{spec.direction}put port '{spec.name}' is {found}, expected {spec.kind}")
        return out

    def check(self, system) -> None:
        """Raise ValueError naming the block and the first wrong port(s) unless `system` fits."""
        if not hasattr(system, "HasInputPort"):
            raise ValueError(f"{self.block}: expected a Drake System, got {type(system).__name__}")
        problems = self.problems(system)
        if problems:
            raise ValueError(f"{self.block}: " + "; ".join(problems))

    def declare(self, system, calcs: dict, prerequisites: dict | None = None) -> dict:
        """Declare every port of the contract on the LeafSystem `system` (in its __init__).

        calcs: output name -> calc(context, output) (a BasicVector or an AbstractValue's value
        holder, as Drake passes them); every output of the contract needs one.
        prerequisites: output name -> set of tickets (default: all inputs, i.e. direct
        feedthrough). Returns name -> port object for all the ports declared.
        """
        missing = [p.name for p in self.outputs if p.name not in calcs]
        unknown = sorted(set(calcs) - {p.name for p in self.outputs})
        if missing or unknown:
            raise ValueError(f"{self.block}: calcs for the outputs {missing} missing"
                             + (f", {unknown} not outputs of the block" if unknown else ""))
        prerequisites = prerequisites or {}
        ports = {}
        for spec in self.inputs:
            if spec.value_type is None:
                ports[spec.name] = system.DeclareVectorInputPort(spec.name, spec.size)
            else:
                ports[spec.name] = system.DeclareAbstractInputPort(
                    spec.name, AbstractValue.Make(spec.value_type()))
        for spec in self.outputs:
            kw = {}
            if spec.name in prerequisites:
                kw["prerequisites_of_calc"] = prerequisites[spec.name]
            if spec.value_type is None:
                ports[spec.name] = system.DeclareVectorOutputPort(
                    spec.name, spec.size, calcs[spec.name], **kw)
            else:
                model = spec.value_type
                ports[spec.name] = system.DeclareAbstractOutputPort(
                    spec.name, lambda: AbstractValue.Make(model()), calcs[spec.name], **kw)
        return ports

    def table(self) -> str:
        """The contract as a text table (port, direction, size or type, unit and frame, rate)."""
        rows = [(p.name, p.direction, p.kind, p.unit + ("" if p.required else " (optional)"), p.rate)
                for p in self.ports]
        widths = [max(len(r[i]) for r in rows + [("port", "dir", "size", "", "")]) for i in range(5)]
        head = f"{self.block}: {self.summary}"
        lines = [head] + ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
        return "\n".join(lines)


def _port_kind(port) -> str:
    """'7' for a vector port of size 7, the held type's name for an abstract port."""
    if port.get_data_type() == PortDataType.kVectorValued:
        return str(port.size())
    value = port.Allocate()
    try:
        held = value.get_value()
    except RuntimeError:  # a type pybind11 cannot hand to Python
        return "abstract"
    if isinstance(held, BasicVector):
        return str(held.size())
    return type(held).__name__


_RT = RigidTransform

# The blocks of Fig. 1, in the order of the diagram (DESIGN.md, README's port table).
CONTRACTS: dict[str, BlockContract] = {c.block: c for c in (
    BlockContract("master", "the surgeon's device (after the teleop mapping)", (
        _out("position", 3, "m, M", "R"),
        _out("psi", 1, "rad (instrument roll)", "R"),
        _out("buttons", 1, "bit 0 deadman, bit 1 clutch", "R"),
        _in("force", 3, "N, M"),
    )),
    BlockContract("trocar", "eq (1): master command -> desired tip pose through the trocar", (
        _in("position", 3, "m, M (the master's)"),
        _in("psi", 1, "rad"),
        _in("state", 1, "the supervisor's state: follow in ENABLED only"),
        _in("p_BT_held", 3, "m, B: the tip of the held (guarded) command"),
        _out("X_BT_desired", unit="B (eq 1)", rate="R", value_type=_RT),
        _out("p_BT_desired", 3, "m, B", "R"),
        _out("status", 1, "references eq (1) refused so far", "R"),
        _out("p_BT_master", 3, "m, B: the master mapped into B", "R"),
    )),
    BlockContract("inverse_kinematics", "eqs (2)-(8), (10)-(16): desired tip pose -> joints", (
        _in("X_BT_desired", unit="B", value_type=_RT),
        _in("state", 1, "the supervisor's state: solve in ENABLED only, else hold"),
        _out("q_desired", 7, "rad", "R"),
        _out("eta", 1, "rad (arm angle)", "R"),
        _out("status", 3, "[ok, reason code, failures]", "R"),
    )),
    BlockContract("station", "the LWR 4+ under position control, simulated or FRI", (
        _in("lwr.position", 7, "rad (the guarded command)"),
        _out("lwr.position_commanded", 7, "rad", "P"),
        _out("lwr.position_measured", 7, "rad", "P"),
        _out("lwr.velocity_estimated", 7, "rad/s", "P"),
        _out("lwr.torque_measured", 7, "N m", "P"),
        _out("lwr.tip_pose_measured", unit="B", rate="P", value_type=_RT),
        _out("lwr.status", STATUS_SIZE, "vf_drake.faults.STATUS_FIELDS, to the supervisor", "P",
             required=False),
    )),
    BlockContract("forward_kinematics", "measured joints -> measured tip", (
        _in("q_measured", 7, "rad"),
        _out("tip_pose_measured", unit="B", rate="ft", value_type=_RT),
        _out("p_BT_measured", 3, "m, B", "ft"),
    )),
    BlockContract("surface_generator", "measured tip -> closest point of the target surface", (
        _in("p_BT", 3, "m, B"),
        _out("closest_point", 3, "m, B", "ft"),
        _out("distance", 1, "m, signed, + above the surface", "ft"),
        _out("tip_position", 3, "m, B (the tip this closest point belongs to)", "ft"),
    )),
    BlockContract("virtual_fixture", "eq (9): tip and closest point -> force for the master", (
        _in("p_BT", 3, "m, B"),
        _in("closest_point", 3, "m, B"),
        _out("force_B", 3, "N, B (eq 9; logged as vf_force)", "ft"),
        _out("force", 3, "N, M (to the master, through the force guard)", "ft"),
    )),
)}

BLOCKS = tuple(CONTRACTS)


def check_block(block: str, system) -> None:
    """ValueError unless `system` has the ports of `block` (a key of CONTRACTS), naming the port."""
    if block not in CONTRACTS:
        raise ValueError(f"unknown block {block!r}; the replaceable blocks are {', '.join(BLOCKS)}")
    CONTRACTS[block].check(system)


def port_table() -> str:
    """Every contract as text, one block after the other."""
    return "\n\n".join(c.table() for c in CONTRACTS.values())
