"""The hardware station (FRI) and the haptic master (HAPTIC/1) as Drake systems, advanced at
realtime against the KRC and haptic-device emulators in threads over loopback."""

import contextlib
import time

import numpy as np
import pytest
from conftest import wait_until
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, PortDataType
from pydrake.systems.primitives import ConstantVectorSource

from vf_drake.hardware import emulators, fri, haptic
from vf_drake.kinematics import LwrKinematics
from vf_drake.station import StationConfig, make_station
from vf_drake.station.hardware import PORT_NAMES, FriConfig, HapticMaster, make_hardware_station
from vf_drake.trocar import BUTTON_DEADMAN

Q0 = np.array(emulators.Q0_DEFAULT)


@pytest.fixture(autouse=True)
def _short_gil(short_gil_switch_interval):
    """Every test here runs emulators in threads (see conftest.short_gil_switch_interval)."""


def _ports(system):
    ins = {system.get_input_port(i).get_name(): system.get_input_port(i)
           for i in range(system.num_input_ports())}
    outs = {system.get_output_port(i).get_name(): system.get_output_port(i)
            for i in range(system.num_output_ports())}
    return ins, outs


def _signature(port):
    if port.get_data_type() == PortDataType.kVectorValued:
        return ("vector", port.size())
    return ("abstract", type(port.Allocate().get_value()).__name__)



@contextlib.contextmanager
def _running(krc, dev, remote, bridge):
    """Both emulators running; on exit they are stopped and joined and the remote and the bridge
    closed. Yields a dict that holds their statistics ("krc", "dev") after the block."""
    stats = {}
    krc.start()
    dev.start()
    try:
        yield stats
    finally:
        krc.stop()
        dev.stop()
        stats["krc"], stats["dev"] = krc.join(3.0), dev.join(3.0)
        remote.close()
        bridge.close()


def test_same_lwr_ports_as_the_simulated_station():
    """make_station(hardware=True) is the FRI station, with the simulated station's lwr.* ports
    (names, sizes and value types)."""
    with fri.FriRemote("127.0.0.1", 0) as remote:
        hw = make_station(StationConfig(), hardware=True, remote=remote)
        assert hw.GetSubsystemByName("fri").remote is remote
        sim = make_station(StationConfig(add_scene=False, visualize_contacts=False))
        hw_in, hw_out = _ports(hw)
        sim_in, sim_out = _ports(sim)
        assert set(hw_in) | set(hw_out) == set(PORT_NAMES)
        assert set(hw_in) == {n for n in sim_in if n.startswith("lwr.")}
        # lwr.status: the simulated station's constant; the hardware station's own is issue 10's
        assert set(hw_out) | {"lwr.status"} == {n for n in sim_out if n.startswith("lwr.")}
        for name in hw_out:
            assert _signature(hw_out[name]) == _signature(sim_out[name]), name
        assert _signature(hw_in["lwr.position"]) == _signature(sim_in["lwr.position"])


def test_outputs_before_the_robot_connects():
    with fri.FriRemote("127.0.0.1", 0, timeout_cycles=2) as remote:
        hw = make_hardware_station(StationConfig(q0=list(Q0)), remote=remote)
        context = hw.CreateDefaultContext()
        hw.GetInputPort("lwr.position").FixValue(context, Q0 + 0.1)
        simulator = Simulator(hw, context)
        simulator.AdvanceTo(0.05)
        for name in ("lwr.position_measured", "lwr.position_commanded"):
            np.testing.assert_array_equal(hw.GetOutputPort(name).Eval(context), Q0)
        np.testing.assert_array_equal(hw.GetOutputPort("lwr.velocity_estimated").Eval(context), 0)
        X = hw.GetOutputPort("lwr.tip_pose_measured").Eval(context)
        np.testing.assert_allclose(X.GetAsMatrix4(), LwrKinematics().forward(Q0), atol=1e-12)
        client = hw.GetSubsystemByName("fri")
        status = client.status(client.GetMyContextFromRoot(context))
        assert status["received"] == 0 and status["fault"] == "NONE"


def _teleop_like_diagram(remote, bridge, q_target, fri_config):
    builder = DiagramBuilder()
    station = builder.AddNamedSystem(
        "station", make_hardware_station(StationConfig(q0=list(Q0)), remote=remote,
                                         fri_config=fri_config))
    source = builder.AddSystem(ConstantVectorSource(q_target))
    builder.Connect(source.get_output_port(), station.GetInputPort("lwr.position"))
    master = builder.AddNamedSystem("master", HapticMaster(bridge, period=0.001))
    force = builder.AddSystem(ConstantVectorSource([0.0, 3.0, 4.0]))  # 5 N, above the 2 N limit
    builder.Connect(force.get_output_port(), master.GetInputPort("force"))
    return builder.Build(), station, master


@pytest.mark.parametrize("answer_in_thread", [False, True])
def test_station_and_master_against_the_emulators(answer_in_thread):
    remote = fri.FriRemote("127.0.0.1", 0)
    bridge = haptic.HapticBridge("127.0.0.1", 0, force_limit=2.0, timeout=0.1)
    q_target = Q0 + 0.02
    diagram, station, master = _teleop_like_diagram(
        remote, bridge, q_target, FriConfig(tick=0.001, answer_in_thread=answer_in_thread))
    krc = emulators.KrcEmulator(emulators.KrcEmulatorConfig(
        remote_port=remote.address[1], duration=5.0, command_after=0.1,
        # FRI_START at OK (95 % answered in time), not PERFECT: the test machine may be loaded
        command_quality=fri.Quality.OK, fallback_quality=fri.Quality.BAD))
    dev = emulators.HapticEmulator(emulators.HapticEmulatorConfig(
        remote_port=bridge.address[1], duration=5.0, radius=0.02, period=1.0))
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    context = simulator.get_context()
    with _running(krc, dev, remote, bridge) as stats:
        t_wall = time.monotonic()
        simulator.AdvanceTo(0.3)  # a few hundred ms
        elapsed = time.monotonic() - t_wall
        station_context = station.GetMyContextFromRoot(context)
        client = station.GetSubsystemByName("fri")
        status = client.status(client.GetMyContextFromRoot(context))
        assert status["received"] > 50 and status["fault"] == "NONE"
        q = station.GetOutputPort("lwr.position_measured").Eval(station_context)
        X = station.GetOutputPort("lwr.tip_pose_measured").Eval(station_context)
        assert isinstance(X, RigidTransform)
        np.testing.assert_allclose(X.GetAsMatrix4(), LwrKinematics().forward(q), atol=1e-12)
        for name in PORT_NAMES[1:-1]:
            assert np.all(np.isfinite(station.GetOutputPort(name).Eval(station_context)))
        assert elapsed > 0.25  # realtime

        master_context = master.GetMyContextFromRoot(context)
        s = master.status(master_context)
        assert s["connected"] and s["received"] > 100
        p = master.GetOutputPort("position").Eval(master_context)
        a = 2 * np.pi * s["t_device"]
        np.testing.assert_allclose(p, [0.02 * np.cos(a), 0.02 * np.sin(a), 0.0], atol=1e-12)
        assert master.GetOutputPort("buttons").Eval(master_context)[0] == BUTTON_DEADMAN
        assert master.GetOutputPort("psi").Eval(master_context)[0] == 0.0

        # keep going until the KRC switched to command mode and follows lwr.position
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end and not (
                krc.last_applied is not None and np.allclose(krc.last_applied, q_target, atol=1e-6)):
            simulator.AdvanceTo(context.get_time() + 0.1)
        assert krc.last_applied is not None, (
            f"the KRC emulator never entered command mode: {krc.state.name} {krc.quality.name}, "
            f"{remote.stats}")
        np.testing.assert_allclose(krc.last_applied, q_target, atol=1e-6)
        simulator.AdvanceTo(context.get_time() + 0.2)
        status = client.status(client.GetMyContextFromRoot(context))
        if status["state"] == "CMD":
            np.testing.assert_allclose(
                station.GetOutputPort("lwr.position_commanded").Eval(station_context), q_target,
                atol=1e-6)
    krc_stats, dev_stats = stats["krc"], stats["dev"]
    assert krc_stats["nonfinite_commands"] == 0 and krc_stats["refl_mismatch"] == 0
    assert dev_stats["nonfinite_forces"] == 0
    assert dev_stats["force_max_n"] == pytest.approx(2.0)  # clipped to the bridge's limit


def test_master_releases_the_deadman_when_the_device_stops():
    bridge = haptic.HapticBridge("127.0.0.1", 0, timeout=0.05)
    master = HapticMaster(bridge, period=0.001)
    context = master.CreateDefaultContext()
    master.GetInputPort("force").FixValue(context, [np.nan, 0.0, 0.0])
    dev = emulators.HapticEmulator(emulators.HapticEmulatorConfig(
        remote_port=bridge.address[1], duration=0.2))
    simulator = Simulator(master, context)
    simulator.set_target_realtime_rate(1.0)
    dev.start()
    try:
        simulator.AdvanceTo(0.15)
        assert master.GetOutputPort("buttons").Eval(context)[0] == BUTTON_DEADMAN
        stats = dev.join(3.0)  # the device stops after 0.2 s
        p_last, _ = dev.sample((stats["sent"] - 1) / 1000.0)  # the last position it sent
        simulator.AdvanceTo(context.get_time() + 0.15)
        assert master.status(context)["fault"]
        assert master.GetOutputPort("buttons").Eval(context)[0] == 0
        np.testing.assert_allclose(master.GetOutputPort("position").Eval(context), p_last, atol=1e-3)
    finally:
        dev.stop()
        bridge.close()
    assert stats["nonfinite_forces"] == 0 and stats["fault_flags"] > 0  # NaN -> zero + fault
    assert stats["force_max_n"] == 0.0


def test_emulator_commands_stop_by_themselves(capsys):
    """`vf-drake emulate-krc` and `emulate-haptic` against a FriRemote / HapticBridge in threads."""
    import json
    import threading

    from vf_drake import cli

    with fri.FriRemote("127.0.0.1", 0) as remote, \
            haptic.HapticBridge("127.0.0.1", 0) as bridge:
        remote.start(poll_timeout=0.005)
        stop = threading.Event()

        def device_side():
            while not stop.is_set():
                if bridge.poll(0.005):
                    bridge.send_force([0.0, 0.0, 1.0])

        t = threading.Thread(target=device_side, daemon=True)
        t.start()
        t0 = time.monotonic()
        assert cli.main(["emulate-krc", "--duration", "0.3", "--remote-port",
                         str(remote.address[1]), "--json"]) == 0
        krc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert cli.main(["emulate-haptic", "--duration", "0.3", "--remote-port",
                         str(bridge.address[1]), "--json"]) == 0
        dev = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert time.monotonic() - t0 < 5.0
        stop.set()
        t.join(1.0)
    assert krc["sent"] == 150 and krc["answers"] > 100 and krc["nonfinite_commands"] == 0
    assert dev["sent"] == 300 and dev["received"] > 200
    assert dev["force_last"] == [0.0, 0.0, 1.0]


def test_teleop_diagram_with_the_hardware_station():
    """build_teleop_diagram(..., hardware=True): make_station builds this station (with the bound
    remote from station_options), advanced a few hundred ms against both emulators."""
    import dataclasses

    from vf_drake.diagram import build_teleop_diagram, make_simulator, read_log
    from vf_drake.apps.emulators import path_samples
    from vf_drake.apps.hardware import measured_roll
    from vf_drake.scenario import load_scenario

    remote = fri.FriRemote("127.0.0.1", 0, max_deviation=0.2)
    bridge = haptic.HapticBridge("127.0.0.1", 0, force_limit=4.0, timeout=0.1)
    krc = emulators.KrcEmulator(emulators.KrcEmulatorConfig(
        remote_port=remote.address[1], duration=6.0, command_after=0.1,
        command_quality=fri.Quality.OK, fallback_quality=fri.Quality.BAD))
    s = load_scenario("default")
    dev = emulators.HapticEmulator(emulators.HapticEmulatorConfig(
        remote_port=bridge.address[1], duration=6.0), samples=path_samples(s))
    with _running(krc, dev, remote, bridge) as stats:
        remote.start(poll_timeout=0.005)
        assert wait_until(lambda: remote.latest is not None and bridge.poll(0.0) >= 0
                         and bridge.stats.received > 0, 3.0)
        q_start = [float(v) for v in remote.latest.measurement.data.msr_jnt_pos]
        s = dataclasses.replace(s, robot=dataclasses.replace(s.robot, initial_q=q_start))
        master = HapticMaster(bridge, psi=measured_roll(s, q_start))
        td = build_teleop_diagram(s, master=master, hardware=True, station_options=dict(
            fri_config=FriConfig(answer_in_thread=True), remote=remote))
        station = td["station"]
        _, outs = _ports(station)
        assert set(outs) == set(PORT_NAMES[1:])
        assert station.GetSubsystemByName("fri").remote is remote
        simulator = make_simulator(td, 1.0)
        simulator.AdvanceTo(0.4)
        log = read_log(td, simulator.get_context())
    krc_stats, dev_stats = stats["krc"], stats["dev"]
    assert log["q_measured"].shape[1] == 7 and np.all(np.isfinite(log["q_measured"]))
    assert np.all(np.isfinite(log["q_command"])) and np.all(np.isfinite(log["force"]))
    assert krc_stats["nonfinite_commands"] == 0 and dev_stats["nonfinite_forces"] == 0
    assert remote.stats.answered > 100 and bridge.stats.sent > 100


