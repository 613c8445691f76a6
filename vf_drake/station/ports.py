"""The ports every station exports, simulated or hardware, and the one function that exports them.

  input  lwr.position            (7) commanded joint vector [rad], sampled at the reference rate
  output lwr.position_commanded  (7) the command the arm follows now [rad]
         lwr.position_measured   (7) [rad]
         lwr.velocity_estimated  (7) [rad/s]
         lwr.torque_measured     (7) [N m]
         lwr.tip_pose_measured   AbstractValue[RigidTransform]: X_BT, the instrument tip T in the
                                 robot base B, from the measured joints
         lwr.status              (faults.STATUS_SIZE) the station's status (vf_drake.faults): the
                                 simulated station's is always good, the hardware station's the
                                 real-time I/O process's

The simulated station adds the ports of `SIMULATION_PORT_NAMES` (the plant's).
"""

from __future__ import annotations

import dataclasses

from pydrake.multibody.plant import MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder

from vf_drake.scenario import Scenario, StationConfig

LWR_PORT_NAMES = (
    "lwr.position",
    "lwr.position_commanded",
    "lwr.position_measured",
    "lwr.velocity_estimated",
    "lwr.torque_measured",
    "lwr.tip_pose_measured",
    "lwr.status",
)
# on the simulated station only: the plant's and scene graph's ports
SIMULATION_PORT_NAMES = ("body_poses", "query_object", "contact_results", "plant_continuous_state")
PORT_NAMES = LWR_PORT_NAMES + SIMULATION_PORT_NAMES


def export_lwr_ports(builder: DiagramBuilder, *, position, position_commanded, position_measured,
                     velocity_estimated, torque_measured, tip_pose_measured, status) -> None:
    """Export the lwr.* ports of a station under construction (the same for every station)."""
    builder.ExportInput(position, "lwr.position")
    builder.ExportOutput(position_commanded, "lwr.position_commanded")
    builder.ExportOutput(position_measured, "lwr.position_measured")
    builder.ExportOutput(velocity_estimated, "lwr.velocity_estimated")
    builder.ExportOutput(torque_measured, "lwr.torque_measured")
    builder.ExportOutput(tip_pose_measured, "lwr.tip_pose_measured")
    builder.ExportOutput(status, "lwr.status")


def station_config(scenario_or_config, q0=None) -> StationConfig:
    """The StationConfig a station is built from, validated: a Scenario's `station_config(q0)`
    (its station section, the time step, contact settings, reference rate, base pose and q0 from
    their homes in the scenario), or a StationConfig itself (with q0 [rad] when given)."""
    if scenario_or_config is None:
        config = StationConfig()
    elif isinstance(scenario_or_config, Scenario):
        config = scenario_or_config.station_config(q0)
    elif isinstance(scenario_or_config, StationConfig):
        config = scenario_or_config
        if q0 is not None:
            config = dataclasses.replace(config, q0=[float(v) for v in q0])
    else:
        raise ValueError(
            f"make_station needs a StationConfig or a Scenario, got {type(scenario_or_config).__name__}"
        )
    config.validate()
    return config


def plant_config(scenario_or_config, config: StationConfig) -> MultibodyPlantConfig:
    """The plant's Drake config: a Scenario's plant_config, or the StationConfig's."""
    if isinstance(scenario_or_config, Scenario):
        return scenario_or_config.plant_config
    return config.plant_config()
