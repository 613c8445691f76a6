"""The hardware station (FRI) and the haptic master (HAPTIC/1) as Drake systems on the real-time
I/O process, advanced at realtime against the KRC and haptic-device emulators over loopback (in
their own processes: a Simulator paced at realtime holds the GIL while it waits, so threads of its
process stall); and `vf-drake hardware` end to end."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, PortDataType
from pydrake.systems.primitives import ConstantVectorSource

from vf_drake import faults
from vf_drake.hardware import emulators
from vf_drake.hardware import io_process as iop
from vf_drake.kinematics import LwrKinematics
from vf_drake.scenario import StationConfig
from vf_drake.station import make_station
from vf_drake.station.hardware import PORT_NAMES, HapticMaster, make_hardware_station
from vf_drake.trocar import BUTTON_DEADMAN

Q0 = np.array(emulators.Q0_DEFAULT)


@pytest.fixture
def io():
    io = iop.IoProcess(iop.IoConfig(fri_host="127.0.0.1", fri_port=0, haptic_port=0,
                                    force_limit=2.0)).start()
    yield io
    io.close()


@pytest.fixture
def io_emulated():
    """The I/O process for runs against the emulators' processes: a device timeout of 500 ms and
    a command timeout of 200 ms, as the other emulator runs here (the CLI runs, notebook 07). This
    VM has stalled the I/O process itself for 80-90 ms about 2 s into such a run (20 measurements
    read at once, late before the read), which the default 50 ms device timeout turns into a
    DEVICE_TIMEOUT fault, correctly held, but then the run tests the fault, not the chain. (The
    whole VM runs slowly for about 100 ms now and then, both CPUs, without steal accounted: the
    scheduler trace and CPU sampler of README's long run.)"""
    io = iop.IoProcess(iop.IoConfig(fri_host="127.0.0.1", fri_port=0, haptic_port=0,
                                    force_limit=2.0, device_timeout=0.5,
                                    command_timeout=0.2)).start()
    yield io
    io.close()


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


def test_same_lwr_ports_as_the_simulated_station(io):
    """make_station(hardware=True) is the FRI station, with the simulated station's lwr.* ports
    (names, sizes and value types)."""
    hw = make_station(StationConfig(), hardware=True, io=io)
    sim = make_station(StationConfig(add_scene=False, visualize_contacts=False))
    hw_in, hw_out = _ports(hw)
    sim_in, sim_out = _ports(sim)
    assert set(hw_in) | set(hw_out) == set(PORT_NAMES)
    assert set(hw_in) == {n for n in sim_in if n.startswith("lwr.")}
    assert set(hw_out) == {n for n in sim_out if n.startswith("lwr.")}
    for name in hw_out:
        assert _signature(hw_out[name]) == _signature(sim_out[name]), name
    ctx = sim.CreateDefaultContext()
    np.testing.assert_array_equal(sim.GetOutputPort("lwr.status").Eval(ctx), faults.SIMULATED_STATUS)


def test_outputs_before_the_robot_connects(io):
    hw = make_hardware_station(StationConfig(q0=list(Q0)), io=io)
    context = hw.CreateDefaultContext()
    hw.GetInputPort("lwr.position").FixValue(context, Q0 + 0.1)
    simulator = Simulator(hw, context)
    simulator.AdvanceTo(0.05)
    for name in ("lwr.position_measured", "lwr.position_commanded"):
        np.testing.assert_array_equal(hw.GetOutputPort(name).Eval(context), Q0)
    np.testing.assert_array_equal(hw.GetOutputPort("lwr.velocity_estimated").Eval(context), 0)
    X = hw.GetOutputPort("lwr.tip_pose_measured").Eval(context)
    np.testing.assert_allclose(X.GetAsMatrix4(), LwrKinematics().forward(Q0), atol=1e-12)
    status = hw.GetOutputPort("lwr.status").Eval(context)
    assert status[faults.FRI_STATE] == faults.FRI_STATE_OFF
    assert status[faults.FAULT_CODE] == faults.FaultCode.NONE
    assert faults.status_fault(status) == faults.FaultCode.FRI_NOT_COMMAND  # not engageable


def test_station_and_master_against_the_emulators(io_emulated):
    """The emulators in their own processes (a Simulator paced at realtime holds the GIL while it
    waits: the threads of its process stall)."""
    io = io_emulated
    q_target = Q0 + 0.02
    builder = DiagramBuilder()
    station = builder.AddNamedSystem(
        "station", make_hardware_station(StationConfig(q0=list(Q0)), io=io))
    source = builder.AddSystem(ConstantVectorSource(q_target))
    builder.Connect(source.get_output_port(), station.GetInputPort("lwr.position"))
    master = builder.AddNamedSystem("master", HapticMaster(io, period=0.001))
    force = builder.AddSystem(ConstantVectorSource([0.0, 3.0, 4.0]))  # 5 N, above the 2 N limit
    builder.Connect(force.get_output_port(), master.GetInputPort("force"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    context = simulator.get_context()
    dev = _peer("emulate-haptic", "--duration", "10", "--radius", "0.02", "--period", "1",
                "--remote-port", str(io.addresses["haptic"][1]))
    krc = _peer("emulate-krc", "--cycle", "0.004", "--duration", "3", "--remote-port",
                str(io.addresses["fri"][1]))
    try:
        assert _wait_for(io, lambda s: s[iop.ST_N_DEV] > 100 and s[iop.ST_N_MSR] > 0, 60.0)
        simulator.AdvanceTo(0.3)
        station_context = station.GetMyContextFromRoot(context)
        master_context = master.GetMyContextFromRoot(context)
        s = master.status(master_context)
        assert s["connected"] and s["received"] > 100
        p = master.GetOutputPort("position").Eval(master_context)
        a = 2 * np.pi * s["t_device"]
        np.testing.assert_allclose(p, [0.02 * np.cos(a), 0.02 * np.sin(a), 0.0], atol=1e-12)
        in_command, seen = False, []
        while krc.poll() is None:  # until the KRC emulator ends (3 s)
            simulator.AdvanceTo(context.get_time() + 0.05)
            status = station.GetOutputPort("lwr.status").Eval(station_context)
            in_command |= status[faults.FRI_STATE] == faults.FRI_STATE_COMMAND
            seen.append(faults.status_fault(status).name)
        krc_stats = json.loads(krc.stdout.read().strip().splitlines()[-1])
        q = station.GetOutputPort("lwr.position_measured").Eval(station_context)
        X = station.GetOutputPort("lwr.tip_pose_measured").Eval(station_context)
        np.testing.assert_allclose(X.GetAsMatrix4(), LwrKinematics().forward(q), atol=1e-12)
        for name in PORT_NAMES[1:]:
            if name != "lwr.tip_pose_measured":
                assert np.all(np.isfinite(station.GetOutputPort(name).Eval(station_context)))
        dev_stats = json.loads(dev.communicate(timeout=20)[0].strip().splitlines()[-1])
    finally:
        for p in (krc, dev):
            p.kill()
            p.wait()
    assert in_command and "CMD" in [m for _, m in krc_stats["transitions"]], krc_stats
    np.testing.assert_allclose(krc_stats["last_applied"], q_target, atol=1e-5,
                               err_msg=str(io.stop()))
    assert krc_stats["nonfinite_commands"] == 0 and krc_stats["refl_mismatch"] == 0
    assert dev_stats["nonfinite_forces"] == 0
    assert dev_stats["force_max_n"] == pytest.approx(2.0), seen  # clipped to the force limit


def test_master_releases_the_deadman_and_flags_the_fault_when_the_device_stops(io):
    master = HapticMaster(io, period=0.001)
    context = master.CreateDefaultContext()
    master.GetInputPort("force").FixValue(context, [0.0, 0.0, 1.0])
    simulator = Simulator(master, context)
    simulator.set_target_realtime_rate(1.0)
    dev = _peer("emulate-haptic", "--duration", "1", "--remote-port", str(io.addresses["haptic"][1]))
    assert _wait_for(io, lambda s: s[iop.ST_N_DEV] > 10, 60.0)
    simulator.AdvanceTo(0.1)
    assert master.GetOutputPort("buttons").Eval(context)[0] == BUTTON_DEADMAN
    stats = json.loads(dev.communicate(timeout=20)[0].strip().splitlines()[-1])  # it stops
    simulator.AdvanceTo(context.get_time() + 0.15)
    assert master.status(context)["fault"] and not master.status(context)["connected"]
    assert master.GetOutputPort("buttons").Eval(context)[0] == 0
    # no KRC in command mode: the status is not good, so the force is zero with the fault flag
    assert stats["nonfinite_forces"] == 0 and stats["fault_flags"] > 0
    assert stats["force_max_n"] == 0.0


def test_teleop_diagram_with_the_hardware_station(io):
    """build_teleop_diagram(..., hardware=True) with the master behind the teleop mapping, a few
    hundred ms against both emulators; the trocar block reads lwr.status."""
    import dataclasses

    from vf_drake.diagram import build_teleop_diagram, make_simulator, read_log
    from vf_drake.apps.hardware import measured_roll
    from vf_drake.scenario import load_scenario
    from vf_drake.masters import condition_master
    from vf_drake.systems.teleop_mapping import ConditionedMaster
    from vf_drake.systems.supervisor import FAULT

    s = load_scenario("default")
    krc = _peer("emulate-krc", "--cycle", "0.004", "--duration", "30", "--remote-port",
                str(io.addresses["fri"][1]))
    dev = _peer("emulate-haptic", "--duration", "30", "--path", "default", "--remote-port",
                str(io.addresses["haptic"][1]))
    try:
        assert _wait_for(io, lambda x: x[iop.ST_N_MSR] > 0 and x[iop.ST_N_DEV] > 0, 60.0)
        q_start = io.state()[iop.ST_Q_MSR].tolist()
        s = dataclasses.replace(s, robot=dataclasses.replace(s.robot, initial_q=q_start))
        master = condition_master(s, HapticMaster(io, psi=measured_roll(s, q_start)))
        assert isinstance(master, ConditionedMaster)
        td = build_teleop_diagram(s, master=master, hardware=True, station_options=dict(io=io),
                                  log_ring=500)
        simulator = make_simulator(td, 1.0)
        simulator.AdvanceTo(0.4)
        log = read_log(td, simulator.get_context())
        io._worker.kill()  # the I/O process dies: the trocar block disengages
        io._worker.wait(2.0)
        simulator.AdvanceTo(0.45)
        log_after = read_log(td, simulator.get_context())
    finally:
        for p in (krc, dev):
            p.kill()
            p.wait()
    assert log["q_measured"].shape[1] == 7 and np.all(np.isfinite(log["q_measured"]))
    assert np.all(np.isfinite(log["q_command"])) and np.all(np.isfinite(log["force"]))
    assert len(log["t"]) == 401
    assert len(log_after["t"]) == 451  # within the ring
    assert log_after["state"][-1] == FAULT and np.all(log_after["force"][-5:] == 0.0)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_emulator_stopped_early_prints_its_statistics(sig):
    """Ctrl-C (SIGINT) or SIGTERM ends `vf-drake emulate-krc` early with its JSON line (the
    statistics of the run so far, its overruns among them), exit 0."""
    krc = _peer("emulate-krc", "--cycle", "0.004", "--duration", "600", "--remote-port", "9")
    try:
        assert krc.stdout.readline().startswith("KRC emulator at")  # it runs
        time.sleep(1.0)
        krc.send_signal(sig)
        out, _ = krc.communicate(timeout=20)
    finally:
        krc.kill()
    stats = json.loads(out.strip().splitlines()[-1])
    assert krc.returncode == 0
    assert 0.5 < stats["duration_s"] < 60.0 and stats["sent"] > 100
    assert isinstance(stats["overrun_events"], list) and stats["overruns"] >= len(stats["overrun_events"])


def _wait_for(io, ready, timeout: float) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        s = io.state()
        if s is not None and ready(s):
            return True
        time.sleep(0.01)
    return False


def _peer(*argv):
    """An emulator in its own process, at real-time priority where the system allows it."""
    return subprocess.Popen([sys.executable, "-m", "vf_drake.cli", *argv, "--rt-priority", "70",
                             "--json"], stdout=subprocess.PIPE, text=True)


def _run_hardware(tmp_path, duration=3.0, log=True, fall_back_after=None, silence_after=None,
                  command_timeout_ms=200.0, device_silence_after=None):
    """`vf-drake hardware` (a subprocess) against `vf-drake emulate-krc` and `emulate-haptic`
    (subprocesses) on ephemeral-ish ports; returns (exit code, JSON line, stderr)."""
    import socket

    ports = []
    for _ in range(2):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
    fri_port, hap_port = ports
    argv = [sys.executable, "-m", "vf_drake.cli", "hardware", "--duration", str(duration),
            "--fri-host", "127.0.0.1", "--fri-port", str(fri_port), "--haptic-port",
            str(hap_port), "--krc-address", "127.0.0.1", "--json",
            # this loaded 2-core machine stalls the peers, their packets' delivery and the diagram
            # now and then (up to 100 ms): 200 ms command, 0.5 s device and 2 s fault timeouts,
            # not 20, 50 and 250 ms (test_io_process tests those)
            "--command-timeout-ms", str(command_timeout_ms), "--device-timeout-ms", "500",
            "--fault-timeout-ms", "2000"]
    if log:
        argv += ["--log", str(tmp_path / "hw.npz")]
    hw = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.0)
    # a KRC that tolerates 1000 missed answers in a row (4 s), not 10, and rates the quality
    # over 1000 cycles (4 s), not 100 (as the README's 10-minute run): under load the answers are late
    # now and then (the delivery of loopback packets is delayed along with the I/O process's
    # wake-up), which a real KRC would answer by leaving command mode on its own (a burst of 6
    # late answers in 100 drops the quality below OK), a correct fault but not what these tests
    # are about (test_io_process and bench hardware measure the timing; FRI_STOP and silences
    # are sent explicitly, and a silenced KRC sends nothing, so it misses nothing)
    krc = _peer("emulate-krc", "--cycle", "0.004", "--duration", "120", "--remote-port",
                str(fri_port), "--window", "1000", "--fallback-misses", "1000")
    dev = _peer("emulate-haptic", "--duration", "120", "--path", "default", "--remote-port",
                str(hap_port))
    try:
        head = ""
        if fall_back_after is not None or silence_after is not None or device_silence_after:
            for line in hw.stdout:  # until the diagram runs
                head += line
                if "running" in line:
                    break
        if fall_back_after is not None:  # FRI_STOP that long after the diagram started running
            time.sleep(fall_back_after)
            krc.send_signal(signal.SIGUSR1)
        if silence_after is not None:  # the KRC falls silent for 200 ms
            time.sleep(silence_after)
            krc.send_signal(signal.SIGSTOP)
            time.sleep(0.2)
            krc.send_signal(signal.SIGCONT)
        if device_silence_after is not None:  # the device falls silent for 1 s
            time.sleep(device_silence_after)
            dev.send_signal(signal.SIGSTOP)
            time.sleep(1.0)
            dev.send_signal(signal.SIGCONT)
        out, err = hw.communicate(timeout=120)
        out = head + out
    finally:
        for p in (krc, dev):
            p.kill()
            p.wait()
    lines = out.strip().splitlines()
    assert lines and lines[-1].startswith("{"), (hw.returncode, out, err)
    return hw.returncode, json.loads(lines[-1]), err


# what a starved machine (peers, packets or the diagram stalled beyond the timeouts) ends a run with
STARVATION_FAULTS = {"FRI_NOT_COMMAND", "FRI_QUALITY", "KRC_TIMEOUT", "COMMAND_STALE",
                     "DEVICE_TIMEOUT"}


def test_vf_drake_hardware_against_the_emulators(tmp_path):
    """A clean run end to end. A run that a starved machine ended in a fault is a correct outcome
    (checked: exit 3, the fault in the JSON line and on stderr) but not this test's subject: it
    is run once more, and that run must be clean."""
    for attempt in range(2):
        code, result, err = _run_hardware(tmp_path)
        if code == 0:
            break
        assert code == 3 and result["fault"] in STARVATION_FAULTS, (err, result)
        assert result["exit_reason"] in err and result["duration_s"] < 3.0
    assert code == 0, (err, result)
    assert result["fault"] == "NONE" and result["faults"] == {}
    assert result["answer_rate"] > 0.9 and result["command_mode_s"] > 2.0
    assert set(result["answer_latency_ms"]) == {"p50", "p99", "max"}
    assert result["dropped"] == {}
    from vf_drake.metrics import load_log

    log = load_log(tmp_path / "hw.npz")
    # DESIGN.md's signals, each row of one instant: the tip of the row's measured joints (the FRI
    # station's lwr.tip_pose_measured), the closest point |distance| from it, at 1 kHz
    np.testing.assert_allclose(np.diff(log["t"]), 1e-3, atol=1e-9)
    kin = LwrKinematics(tool_length=float(log["tool_length"]))
    np.testing.assert_allclose(log["tip_measured"], [kin.forward(q)[:3, 3] for q in log["q_measured"]],
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(log["tip_measured"] - log["closest_point"], axis=1),
                               np.abs(log["distance_to_surface"]), atol=1e-9)
    assert len(log["t"]) == result["log_samples"] >= 2900  # streamed, every sample
    assert not (tmp_path / "hw.npz.parts").exists()


def test_vf_drake_hardware_exits_with_the_fault(tmp_path):
    # the KRC falls back to monitor mode (FRI_STOP) 1.5 s into the run
    code, result, err = _run_hardware(tmp_path, duration=60.0, log=False, fall_back_after=1.5)
    assert code == 3, (err, result)
    assert result["fault"] == "FRI_NOT_COMMAND" and result["faults"]["FRI_NOT_COMMAND"] == 1
    assert "left FRI command mode" in err and result["duration_s"] < 30.0


def test_vf_drake_hardware_exits_with_the_supervisors_fault(tmp_path):
    """The KRC falls silent for 200 ms (less than the fault timeout: the I/O process holds no
    fault): the station reports FRI state OFF, the supervisor latches the fault and disengages;
    nobody clears it, so the run ends there, exit 3 with the reason, in the JSON line. A run that
    a starved machine ended before with a fault of the I/O process (answers late enough for the
    KRC to leave command mode on its own: checked, exit 3 and its reason on stderr) is run once
    more, and that one must end in the supervisor's fault."""
    for attempt in range(2):
        code, result, err = _run_hardware(tmp_path, duration=60.0, log=False, silence_after=1.0,
                                          command_timeout_ms=50.0)
        if "teleoperation fault" in err or attempt:
            break
        assert code == 3 and result["fault"] in STARVATION_FAULTS, (err, result)
        assert result["exit_reason"] in err
    assert code == 3, (err, result)
    assert result["supervisor"]["state"] == "FAULT"
    assert result["fault"] == result["supervisor"]["fault"] == "FRI_NOT_COMMAND"
    assert result["faults"]["FRI_NOT_COMMAND"] >= 1 and result["duration_s"] < 30.0
    assert "teleoperation fault" in err and "left FRI command mode" in result["exit_reason"]
    # the detail names the silence behind it (the I/O process's measurement gap, arrival stamps)
    assert "no valid KRC measurement for" in result["fault_detail"], result["fault_detail"]
    gaps = result["measurement_gaps"]
    assert gaps["timeout_ms"] == pytest.approx(50.0), gaps
    assert gaps["over_timeout"] >= 1 or gaps["open_ms"] > 50.0, gaps
    assert gaps["max_ms"] > 50.0 or gaps["open_ms"] > 50.0
    assert result["device_gaps"]["timeout_ms"] == pytest.approx(500.0)  # _run_hardware's


def test_vf_drake_hardware_reports_a_device_silence(tmp_path):
    """The device falls silent for 1 s (beyond the 0.5 s device timeout): a DEVICE_TIMEOUT ends
    the run, exit 3, and the JSON line's device_gaps holds the silence by the kernel's arrival
    stamps (ended by the next packet, or still open when the run stopped)."""
    for attempt in range(2):
        code, result, err = _run_hardware(tmp_path, duration=60.0, log=False,
                                          device_silence_after=1.0)
        if result["fault"] == "DEVICE_TIMEOUT" or attempt:
            break
        assert code == 3 and result["fault"] in STARVATION_FAULTS, (err, result)
    assert code == 3 and result["fault"] == "DEVICE_TIMEOUT", (err, result)
    assert "no valid device packet" in result["exit_reason"], result["exit_reason"]
    gaps = result["device_gaps"]
    assert gaps["timeout_ms"] == pytest.approx(500.0)
    assert (gaps["over_timeout"] >= 1 and gaps["max_ms"] > 500.0) or gaps["open_ms"] > 500.0, gaps
    assert result["measurement_gaps"]["max_ms"] < 2000.0  # the KRC kept sending


def test_vf_drake_hardware_refuses_a_start_inside_the_joint_margin():
    """A KRC whose joint 7 is 0.06 deg from its limit, inside safety.joint_margin (0.2 deg): the
    commands stay that far inside, so the run is refused at start with the joint named (before,
    it started and faulted at once, COMMAND_REJECTED 'command outside the joint limits')."""
    from vf_drake.apps.hardware import run_hardware
    from vf_drake.kinematics import Q_MAX

    q0 = list(emulators.Q0_DEFAULT)
    q0[6] = float(Q_MAX[6] - 0.001)
    krc = emulators.KrcEmulator(emulators.KrcEmulatorConfig(cycle=0.004, duration=30.0, q0=q0,
                                                            remote_port=_free_port()))
    krc.start()
    try:
        with pytest.raises(ValueError, match=r"joint 7 is at 169\.943 deg, within 0\.2 deg "
                                             r"\(safety\.joint_margin\) of its limit 170 deg"):
            run_hardware(duration=3.0, fri_host="127.0.0.1", fri_port=krc.config.remote_port,
                         haptic_port=0, krc_address="127.0.0.1", json=True)
    finally:
        krc.stop()
        krc.join(5.0)


def _free_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("flag, value", [
    ("--max-deviation", "nan"), ("--max-deviation", "0"), ("--max-deviation", "-0.1"),
    ("--max-deviation", "inf"), ("--fri-cycle", "0.0005"), ("--fri-cycle", "0.2"),
    ("--connect-timeout", "nan"), ("--start-timeout", "-1"), ("--device-workspace", "nan"),
    ("--force-limit", "0"), ("--command-timeout-ms", "300"), ("--device-timeout-ms", "inf")])
def test_vf_drake_hardware_refuses_bad_options_at_start(capsys, flag, value):
    """Refused before anything starts, in one line naming the option, exit 2."""
    from vf_drake.cli import main

    assert main(["hardware", "--fri-port", "0", "--haptic-port", "0", flag, value]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("vf-drake hardware: error: ")
    assert flag in err, err
