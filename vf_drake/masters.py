"""The masters of a run, built from a scenario: the factory `build_master` and one builder per kind.

Layer 3 (assembly): the master blocks of vf_drake.systems take plain objects (samples, a surgeon
model, a Meshcat); this module turns a scenario into them, behind the teleop mapping
(vf_drake.systems.teleop_mapping.ConditionedMaster: run-time scale, rate limit, tremor filter).

    master = build_master(scenario, "scripted", seed=3)    # or "path", "meshcat", "replay"
    td = build_teleop_diagram(scenario, master=master)
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform, RotationMatrix

from vf_drake.scenario import MASTER_KINDS, Scenario
from vf_drake.surgeon import SurgeonConfig, SurgeonModel
from vf_drake.systems.master import ReplayMaster, ScriptedMaster, to_master_frame
from vf_drake.systems.meshcat_master import MeshcatMaster
from vf_drake.systems.surgeon import SimulatedSurgeon
from vf_drake.systems.teleop_mapping import ConditionedMaster
from vf_drake.task import base_pose, make_mapping, scripted_path_motion, target_path
from vf_drake.trocar import BUTTON_DEADMAN, MasterMapping

__all__ = [
    "MASTER_KINDS",
    "build_master",
    "condition_master",
    "scripted_master_for_path",
    "simulated_surgeon_for_path",
    "meshcat_master_for_scenario",
]


def build_master(scenario: Scenario, kind: str | None = None, *, seed: int | None = None,
                 meshcat: Meshcat | None = None, file: str | None = None,
                 max_speed: float | None = None) -> ConditionedMaster:
    """The master of a run behind the teleop mapping (a ConditionedMaster), by kind:

      scripted  the simulated surgeon (vf_drake.surgeon), subject `seed` (default 0), with the
                scenario's `master.surgeon` parameters
      path      the plain path-tracing ScriptedMaster (the target path, exactly)
      meshcat   the interactive MeshcatMaster on `meshcat` (sliders, keys, gamepad; live scale)
      replay    a CSV of t,x,y,z,psi,buttons (`file`, default the scenario's `master.file`)

    kind None: the scenario's `master.kind`. max_speed: the rate limit [m/s in B] (default the
    scenario's `master.max_speed`).
    """
    kind = scenario.master.kind if kind is None else kind
    if kind not in MASTER_KINDS:
        raise ValueError(f"unknown master {kind!r}; choose one of {', '.join(MASTER_KINDS)}")
    mapping = make_mapping(scenario)
    if kind == "scripted":
        device = simulated_surgeon_for_path(scenario, mapping, seed=0 if seed is None else int(seed))
    elif kind == "path":
        device = scripted_master_for_path(scenario, mapping)
    elif kind == "meshcat":
        if meshcat is None:
            raise ValueError("the meshcat master needs a Meshcat (do not pass --no-meshcat)")
        device = meshcat_master_for_scenario(meshcat, scenario, mapping)
    else:
        file = scenario.master.file if file is None else file
        if not file:
            raise ValueError("the replay master needs a master file (CSV of t,x,y,z,psi,buttons)")
        device = ReplayMaster.from_csv(file)
    return condition_master(scenario, device, max_speed=max_speed)


def condition_master(scenario: Scenario, device, *, max_speed: float | None = None
                     ) -> ConditionedMaster:
    """`device` (any system with the master interface: a simulated master, the HAPTIC/1 master of
    `vf-drake hardware`) behind the scenario's teleop mapping: its scale, the rate limit max_speed
    [m/s in B] (default the scenario's `master.max_speed`), the tremor filter, at the reference
    rate. The one master chain of simulation and hardware alike."""
    if max_speed is None:
        max_speed = scenario.master.max_speed
    # the mapping at the reference rate: the trocar block, its only reader, samples it there
    return ConditionedMaster(device, make_mapping(scenario).scale,
                             period=1.0 / float(scenario.rates.reference_hz), max_speed=max_speed)


def scripted_master_for_path(scenario: Scenario, mapping: MasterMapping) -> ScriptedMaster:
    """The default scripted master: the target path of `scenario` mapped into the master frame.

    `mapping` is the MasterMapping of the run (p_BT = p_offset + scale R_BM p_M); the master
    positions are its inverse, so that with that registration the slave's reference follows the
    path exactly. Deadman held for the whole task; psi = `master.psi`.
    """
    t, p_B = scripted_path_motion(scenario)
    p_M = to_master_frame(mapping, p_B)
    psi = np.full(t.size, scenario.master.psi)
    return ScriptedMaster(
        t, p_M, psi, np.full(t.size, BUTTON_DEADMAN), task_start=scenario.master.approach_time
    )


def simulated_surgeon_for_path(scenario: Scenario, mapping: MasterMapping, seed: int = 0,
                               config: SurgeonConfig | None = None,
                               period: float | None = None) -> SimulatedSurgeon:
    """The simulated surgeon tracing the scenario's target path, subject `seed`.

    mapping: the run's MasterMapping (the intent is expressed in M through its inverse);
    config: overrides the scenario's `master.surgeon`; period: default 1 / rates.haptic_hz.
    """
    cfg = scenario.master.surgeon if config is None else config
    if period is None:
        period = 1.0 / float(scenario.rates.haptic_hz)
    model = SurgeonModel(cfg, target_path(scenario), mapping, seed=seed, step_rate=1.0 / period)
    return SimulatedSurgeon(model, period=period)


def meshcat_master_for_scenario(meshcat: Meshcat, scenario: Scenario, mapping: MasterMapping, *,
                                X_WB: RigidTransform | None = None, height: float = 0.03,
                                **kwargs) -> MeshcatMaster:
    """The interactive master for `scenario`: sliders starting `height` [m, slave scale] above the
    first point of the target path, the scale slider at the mapping's scale, and the gizmo drawn
    beside the tissue (12 cm past the end of the path along y_B, 6 cm up) with the axes of M as
    the slave sees them (R_WB R_BM). X_WB: the robot base in the world (default: the scenario's)."""
    path = target_path(scenario)
    R_BM = np.asarray(mapping.R_BM, dtype=float)
    p_M0 = to_master_frame(mapping, path[0] + np.array([0.0, 0.0, height]))
    if X_WB is None:
        X_WB = base_pose(scenario)
    lo_y = float(path[:, 1].max())
    gizmo_B = path.mean(axis=0) + np.array([0.0, lo_y - path[:, 1].mean() + 0.12, 0.06])
    gizmo = RigidTransform(X_WB.rotation() @ RotationMatrix(R_BM), X_WB @ gizmo_B)
    kwargs.setdefault("scale", float(mapping.scale))
    kwargs.setdefault("gizmo", gizmo)
    lo, hi = kwargs.pop("scale_range", (0.25, 8.0))
    lo, hi = min(lo, kwargs["scale"]), max(hi, kwargs["scale"])
    return MeshcatMaster(meshcat, p_M_initial=p_M0, scale_range=(lo, hi), **kwargs)
