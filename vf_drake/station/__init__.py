"""The station: the LWR 4+ with its instrument, simulated or over FRI, behind the same lwr.* ports.

    station = make_station(scenario_or_config, meshcat=None, hardware=False, q0=None)

hardware=False: the simulated arm in the scene (vf_drake.station.simulated); hardware=True: the
FRI station (vf_drake.station.hardware) on the real-time I/O process, which takes its own options
(io, tick, tool_length). Both export the ports of vf_drake.station.ports, as manipulation's
`MakeHardwareStation(scenario, meshcat, hardware=...)` does.
"""

from __future__ import annotations

from pydrake.geometry import Meshcat
from pydrake.systems.framework import Diagram

from vf_drake.kinematics import LwrKinematics
from vf_drake.scenario import StationConfig
from vf_drake.station.hardware import make_hardware_station
from vf_drake.station.ports import LWR_PORT_NAMES, PORT_NAMES, SIMULATION_PORT_NAMES, station_config
from vf_drake.station.simulated import (
    make_plant_for_control,
    make_simulated_station,
    set_station_positions,
)

__all__ = [
    "make_station",
    "make_simulated_station",
    "make_hardware_station",
    "make_plant_for_control",
    "set_station_positions",
    "StationConfig",
    "station_config",
    "LWR_PORT_NAMES",
    "PORT_NAMES",
    "SIMULATION_PORT_NAMES",
]


def make_station(scenario_or_config=None, meshcat: Meshcat | None = None,
                 hardware: bool = False, *, kin: LwrKinematics | None = None, q0=None,
                 **hardware_options) -> Diagram:
    """The station Diagram for a Scenario or a StationConfig (see vf_drake.station.ports).

    A Scenario's station is built from its plant_config, station section, rates.reference_hz and
    robot base pose (`station_config`); q0 [rad]: the initial joint vector (default a Scenario's
    robot.initial_q or robot.seed_q, a StationConfig's q0). kin: the kinematics of
    lwr.tip_pose_measured (vf_drake.systems.forward_kinematics, from the measured joints; default
    the 600 mm instrument of the model, or the hardware station's tool_length). hardware: the FRI
    station (the FRI client, lwr.position in, the measured joints and torques out; not the
    simulation-only ports); hardware_options go to its `make_hardware_station` (io, tick,
    tool_length)."""
    if hardware:
        config = scenario_or_config if q0 is None else station_config(scenario_or_config, q0)
        return make_hardware_station(config, meshcat, kin=kin, **hardware_options)
    if hardware_options:
        raise ValueError(f"options of the hardware station for the simulated one: {sorted(hardware_options)}")
    return make_simulated_station(scenario_or_config, meshcat, kin=kin, q0=q0)
