"""FRI 1.0: the packet codec (sizes, offsets, round trips, rejection) and the quality rule (the
remote, over real sockets, is tested in test_io_process.py)."""

import collections
import struct
import sys

import numpy as np
import pytest

from vf_drake.hardware import emulators, fri

Q0 = np.array(emulators.Q0_DEFAULT)


def _measurement(seq=0, q=Q0, state=fri.InterfaceState.MON, cycle=0.002, t=0.0):
    m = fri.MeasurementPacket()
    m.header.send_seq = seq
    m.intf.state = state
    m.intf.quality = fri.Quality.PERFECT
    m.intf.desired_msr_sample_time = cycle
    m.intf.timestamp = t
    m.data.msr_jnt_pos = np.asarray(q, dtype=float)
    return m


def _filled_measurement():
    rng = np.random.default_rng(0)
    m = _measurement(seq=65535, state=fri.InterfaceState.CMD)
    m.header.refl_seq = 1234
    m.krl = fri.KrlData(rng.normal(size=16), np.arange(-8, 8), 0xBEEF, 0)
    m.intf = fri.InterfaceStatus(1.5, fri.InterfaceState.CMD, fri.Quality.INVALID, 0.002, 0.004, 0.5,
                                 fri.InterfaceStatistics(0.99, 0.0003, 0.00001, 0.01, 4000000000))
    m.robot = fri.RobotState(0x7F, fri.ControlStrategy.JNT_IMP, 3, 4, rng.normal(size=7))
    d = m.data
    for name, n in fri.ROBOT_DATA_SIZES:
        v = rng.normal(size=n)
        if name == "jacobian":
            v = v.reshape(6, 7)
        if name == "mass_matrix":
            v = v.reshape(7, 7)
        setattr(d, name, v)
    return m


# --- codec ------------------------------------------------------------------------------------------


def test_sizes_and_offsets():
    assert fri.MEASUREMENT_SIZE == 916 and fri.COMMAND_SIZE == 376
    assert (fri.KRL_OFFSET, fri.INTERFACE_STATE_OFFSET, fri.ROBOT_STATE_OFFSET,
            fri.ROBOT_DATA_OFFSET, fri.ROBOT_COMMAND_OFFSET) == (8, 140, 180, 216, 140)
    m = _filled_measurement()
    b = m.pack()
    assert len(b) == 916
    assert struct.unpack_from("<4H", b, 0) == (65535, 1234, 916, 0x2006)
    assert struct.unpack_from("<f", b, 8)[0] == pytest.approx(m.krl.real_data[0], rel=1e-6)
    assert struct.unpack_from("<i", b, 8 + 64)[0] == -8
    assert struct.unpack_from("<HH", b, 8 + 128) == (0xBEEF, 0)
    ts, state, quality = struct.unpack_from("<fHH", b, 140)
    assert (ts, state, quality) == (1.5, 2, 0xFFFF)  # INVALID -1 is 0xFFFF as uint16
    assert struct.unpack_from("<I", b, 140 + 36)[0] == 4000000000  # missCounter, last of the block
    assert struct.unpack_from("<4H", b, 180) == (0x7F, 3, 3, 4)
    assert struct.unpack_from("<f", b, 216)[0] == pytest.approx(m.data.msr_jnt_pos[0], rel=1e-6)
    assert struct.unpack_from("<f", b, 912)[0] == pytest.approx(m.data.gravity[-1], rel=1e-6)
    jac_offset = 216 + 4 * (7 + 12 + 7 + 7 + 12 + 12 + 7 + 7 + 6)
    assert struct.unpack_from("<f", b, jac_offset + 4 * 8)[0] == pytest.approx(
        m.data.jacobian[1, 1], rel=1e-6)  # row-major

    c = fri.CommandPacket(fri.Header(7, 65535), cmd=fri.RobotCommand(
        fri.CmdFlag.JNTPOS | fri.CmdFlag.JNTSTIFF, jnt_pos=np.arange(7) * 0.1))
    b = c.pack()
    assert len(b) == 376
    assert struct.unpack_from("<4H", b, 0) == (7, 65535, 376, 0x1005)
    assert struct.unpack_from("<I", b, 140)[0] == 0x0011
    assert struct.unpack_from("<7f", b, 144) == pytest.approx(np.arange(7) * 0.1, rel=1e-6)


def test_round_trips():
    m = _filled_measurement()
    m2 = fri.MeasurementPacket.unpack(m.pack())
    assert m2.header == fri.Header(65535, 1234, 916, 0x2006)
    assert m2.intf.state == fri.InterfaceState.CMD and m2.intf.quality == fri.Quality.INVALID
    assert m2.intf.stats.miss_counter == 4000000000
    assert m2.robot.control == fri.ControlStrategy.JNT_IMP and m2.robot.power == 0x7F
    np.testing.assert_array_equal(m2.krl.int_data, np.arange(-8, 8))
    assert m2.krl.bool_data == 0xBEEF
    for name, _ in fri.ROBOT_DATA_SIZES:
        a, b = getattr(m.data, name), getattr(m2.data, name)
        assert b.shape == np.shape(a)
        np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-6)
    assert m2.pack() == m.pack()  # float32 values survive exactly

    cmd = fri.RobotCommand(fri.CmdFlag.JNTPOS, jnt_pos=Q0, jnt_stiffness=np.full(7, 1000.0))
    c = fri.CommandPacket(fri.Header(1, 2), fri.KrlData(int_data=np.arange(16)), cmd)
    c2 = fri.CommandPacket.unpack(c.pack())
    assert c2.header == fri.Header(1, 2, 376, 0x1005)
    assert c2.cmd.cmd_flags == fri.CmdFlag.JNTPOS
    np.testing.assert_allclose(c2.cmd.jnt_pos, Q0, rtol=1e-6)
    np.testing.assert_array_equal(c2.cmd.jnt_stiffness, 1000.0)
    assert c2.pack() == c.pack()


def test_wrong_packets_rejected():
    good = _measurement().pack()
    with pytest.raises(ValueError, match="916"):
        fri.MeasurementPacket.unpack(good[:-1])
    with pytest.raises(ValueError, match="916"):
        fri.MeasurementPacket.unpack(good + b"\0")
    with pytest.raises(ValueError, match="datagramId"):
        fri.MeasurementPacket.unpack(struct.pack("<4H", 0, 0, 916, 0x1005) + good[8:])
    with pytest.raises(ValueError, match="packetSize"):
        fri.MeasurementPacket.unpack(struct.pack("<4H", 0, 0, 900, 0x2006) + good[8:])
    with pytest.raises(ValueError, match="376"):
        fri.CommandPacket.unpack(good)
    cmd = fri.CommandPacket().pack()
    with pytest.raises(ValueError, match="datagramId"):
        fri.CommandPacket.unpack(struct.pack("<4H", 0, 0, 376, 0x2006) + cmd[8:])
    with pytest.raises(ValueError, match="7 values"):
        fri.CommandPacket(cmd=fri.RobotCommand(jnt_pos=np.zeros(6))).pack()


def test_enumerations_and_sequence_counters():
    assert [f.value for f in (fri.CmdFlag.JNTPOS, fri.CmdFlag.JNTTRQ, fri.CmdFlag.JNTSTIFF,
                              fri.CmdFlag.JNTDAMP, fri.CmdFlag.CARTPOS, fri.CmdFlag.TCPFT,
                              fri.CmdFlag.CARTSTIFF, fri.CmdFlag.CARTDAMP)] == [
        0x1, 0x4, 0x10, 0x20, 0x100, 0x400, 0x1000, 0x2000]
    assert [s.value for s in fri.InterfaceState] == [-1, 0, 1, 2]
    assert [q.value for q in fri.Quality] == [-1, 0, 1, 2, 3]
    assert [c.value for c in fri.ControlStrategy] == [0, 1, 2, 3]
    assert fri.next_seq(0) == 1 and fri.next_seq(65535) == 0
    assert fri.CommandPacket(fri.Header(65536, 65537)).pack()[:4] == struct.pack("<HH", 0, 1)


def test_quality_rule():
    assert fri.quality_from(1.0, 0.0003, 0.002) == fri.Quality.PERFECT
    assert fri.quality_from(0.97, 0.0003, 0.002) == fri.Quality.OK
    assert fri.quality_from(0.9, 0.0003, 0.002) == fri.Quality.BAD
    assert fri.quality_from(0.5, 0.0003, 0.002) == fri.Quality.UNACCEPTABLE
    assert fri.quality_from(1.0, 0.003, 0.002) == fri.Quality.BAD  # answers later than a cycle


def test_pack_joint_command_is_the_codec():
    q = np.linspace(-1.0, 1.0, 7)
    fast = fri.pack_joint_command(65537, 3, q.tolist())
    assert fast == fri.CommandPacket(fri.Header(1, 3), cmd=fri.RobotCommand(jnt_pos=q)).pack()
    buf = fri.command_buffer()
    assert fri.pack_joint_command(65537, 3, q, out=buf) is buf and bytes(buf) == fast


def test_measurement_view_reads_the_codec_in_place():
    m = fri.MeasurementPacket()
    m.header.send_seq = 65535
    m.intf = fri.InterfaceStatus(timestamp=1.5, state=fri.InterfaceState.CMD,
                                 quality=fri.Quality.INVALID, desired_msr_sample_time=0.004,
                                 desired_cmd_sample_time=0.001)
    m.data.msr_jnt_pos = np.linspace(-1.0, 1.0, 7)
    m.data.msr_jnt_trq = np.arange(7.0)
    data = m.pack()
    view = fri.MeasurementView()
    view.buffer[: len(data)] = data
    view.parse(len(data))
    assert (view.send_seq, view.state, view.quality) == (65535, fri.InterfaceState.CMD, -1)
    assert (view.timestamp, view.desired_cmd_sample_time) == (1.5, np.float32(0.001))
    np.testing.assert_allclose(view.msr_jnt_pos, m.data.msr_jnt_pos, atol=1e-7)
    np.testing.assert_array_equal(view.msr_jnt_trq, m.data.msr_jnt_trq)
    for bad in (len(data) - 1, len(data) + 4):
        with pytest.raises(ValueError, match="916 bytes"):
            view.parse(bad)
    view.buffer[6:8] = struct.pack("<H", fri.COMMAND_ID)
    with pytest.raises(ValueError, match="datagramId"):
        view.parse(len(data))


def test_krc_emulator_writes_and_reads_the_packets_it_would_pack():
    """The KRC emulator's measurement written in place (one packed buffer, the changing fields
    rewritten each cycle) is the packet MeasurementPacket.pack gives, and its reading of an
    answer is CommandPacket.unpack's."""
    emu = emulators.KrcEmulator(emulators.KrcEmulatorConfig(cycle=0.001))
    try:
        st = {"last_refl": 7, "answer_rate": 0.5, "latency": 2e-4, "jitter": 1e-5, "missed": 3}
        buf = emulators._MeasurementBuffer(emu._measurement(0, 0.0, st))
        q_cart = None
        for k, (state, quality) in enumerate([(fri.InterfaceState.MON, fri.Quality.BAD),
                                              (fri.InterfaceState.CMD, fri.Quality.PERFECT)]):
            emu.state, emu.quality = state, quality
            emu.q = emu.q + 0.01 * (k + 1)
            emu.q_cmd = emu.q + 0.002
            st = dict(st, last_refl=65535 - k, answer_rate=0.9 + 0.05 * k, missed=k)
            got = bytes(emu._pack_measurement(buf, 65534 + k, 0.001 * k, st, q_cart))
            q_cart = emu.q
            assert got == emu._measurement(65534 + k, 0.001 * k, st).pack()
    finally:
        emu._sock.close()
    cmd = fri.CommandPacket()
    cmd.header.send_seq, cmd.header.refl_seq = 65535, 12
    cmd.cmd.jnt_pos = np.linspace(-1.0, 1.0, 7)
    data = cmd.pack()
    send_seq, refl_seq, flags, q = emulators.parse_answer(data)
    p = fri.CommandPacket.unpack(data)
    assert (send_seq, refl_seq, flags) == (p.header.send_seq, p.header.refl_seq, p.cmd.cmd_flags)
    np.testing.assert_array_equal(q, p.cmd.jnt_pos)
    for bad in (data[:-1], data[:6] + struct.pack("<H", fri.MEASUREMENT_ID) + data[8:]):
        with pytest.raises(ValueError):
            emulators.parse_answer(bad)


def _deep_size(obj, seen=None) -> int:
    """The bytes of obj and of everything it holds (containers, attributes, numpy buffers)."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    size = sys.getsizeof(obj)  # (a numpy array's includes its buffer)
    if isinstance(obj, dict):
        size += sum(_deep_size(k, seen) + _deep_size(v, seen) for k, v in obj.items())
    elif isinstance(obj, (list, tuple, set, collections.deque)):
        size += sum(_deep_size(x, seen) for x in obj)
    elif hasattr(obj, "__dict__"):
        size += _deep_size(vars(obj), seen)
    return size


def _drive_krc_statistics(n: int, kept: int = 100):
    """KrcRunStatistics fed the events of n emulator cycles (an answer in most, a miss in every
    7th, an interface transition every 5th, a send period each), and the raw values."""
    rng = np.random.default_rng(1)
    stats = emulators.KrcRunStatistics(kept=kept)
    lat = rng.gamma(4.0, 5e-5, n)  # [s]
    periods = 1e-3 + rng.normal(0.0, 2e-5, n)
    for k in range(n):
        if k % 7:
            stats.answer(float(lat[k]), lat[k] <= 1e-3)
        else:
            stats.miss(1e-3 * k)
        if k % 5 == 0:
            stats.transition(1e-3 * k, "CMD" if k % 10 else "MON")
        stats.periods.add(float(periods[k]))
    return stats, lat[np.arange(n) % 7 != 0], periods


def test_krc_emulator_statistics_do_not_grow_with_the_run():
    """The KRC emulator's whole-run figures (KrcEmulator.run's latency, answer-rate and period
    keys) take the same memory after 10x the cycles (an hour at 1 kHz kept every latency in a
    list before), and are the figures of the raw values: the latency percentiles within their
    histogram's bin, mean, standard deviation and maximum exact; the first `kept` misses and
    transitions listed, all of them counted."""
    n = 2000
    short, lat, periods = _drive_krc_statistics(n)
    long, _, _ = _drive_krc_statistics(10 * n)
    assert _deep_size(long) == _deep_size(short)
    f = short.figures(sent=n)
    bin_ms = f["latency_bin_ms"]
    assert bin_ms == pytest.approx(0.01)
    for p in (50, 99):
        assert abs(f[f"latency_p{p}_ms"] - 1e3 * np.percentile(lat, p)) <= bin_ms
    assert f["latency_mean_ms"] == pytest.approx(1e3 * lat.mean(), rel=1e-12)
    assert f["latency_max_ms"] == pytest.approx(1e3 * lat.max(), rel=1e-12)
    assert f["answer_rate"] == pytest.approx(lat.size / n)
    assert f["answer_rate_in_cycle"] == pytest.approx(np.count_nonzero(lat <= 1e-3) / n)
    assert f["period_mean_ms"] == pytest.approx(1e3 * periods.mean(), rel=1e-12)
    assert f["period_jitter_ms"] == pytest.approx(1e3 * periods.std(), rel=1e-9)
    assert f["period_max_ms"] == pytest.approx(1e3 * periods.max(), rel=1e-12)
    assert len(short.misses) == len(short.transitions) == 100
    assert short.n_transitions == n // 5 and long.n_transitions == 10 * n // 5
    assert short.transitions[1] == (0.005, "CMD") and short.misses[1] == pytest.approx(0.007)
    empty = emulators.KrcRunStatistics().figures(sent=0)
    assert empty["latency_p50_ms"] is None and empty["latency_max_ms"] is None
    assert empty["period_mean_ms"] == empty["period_max_ms"] == 0.0
