"""HAPTIC/1: packet layout, the HapticBridge over real loopback sockets, and the device emulator."""

import socket
import struct
import time

import numpy as np
import pytest
from conftest import wait_until

from vf_drake.hardware import emulators, haptic
from vf_drake.trocar import BUTTON_DEADMAN


def test_packet_layout_and_round_trip():
    assert haptic.DEVICE_SIZE == 48 and haptic.CONTROLLER_SIZE == 40
    assert struct.pack("<I", haptic.DEVICE_MAGIC) == b"VFH1"
    assert struct.pack("<I", haptic.CONTROLLER_MAGIC) == b"VFC1"
    d = haptic.DevicePacket(4294967295, 1.25, np.array([0.01, -0.02, 0.03]), 3)
    b = d.pack()
    assert len(b) == 48
    assert struct.unpack("<IIdddd II".replace(" ", ""), b) == (
        0x31484656, 4294967295, 1.25, 0.01, -0.02, 0.03, 3, 0)
    d2 = haptic.DevicePacket.unpack(b)
    assert (d2.seq, d2.t_device, d2.buttons) == (4294967295, 1.25, 3)
    np.testing.assert_array_equal(d2.position, [0.01, -0.02, 0.03])

    c = haptic.ControllerPacket(7, np.array([1.0, -2.0, 3.5]), haptic.FLAG_FORCE_ENABLED)
    b = c.pack()
    assert len(b) == 40
    assert struct.unpack("<IIdddII", b) == (0x31434656, 7, 1.0, -2.0, 3.5, 1, 0)
    c2 = haptic.ControllerPacket.unpack(b)
    assert c2.seq == 7 and c2.flags == 1
    np.testing.assert_array_equal(c2.force, [1.0, -2.0, 3.5])


def test_wrong_size_or_magic_rejected():
    with pytest.raises(ValueError, match="48"):
        haptic.DevicePacket.unpack(b"\0" * 40)
    with pytest.raises(ValueError, match="magic"):
        haptic.DevicePacket.unpack(b"\0" * 48)
    with pytest.raises(ValueError, match="40"):
        haptic.ControllerPacket.unpack(haptic.DevicePacket().pack())
    with pytest.raises(ValueError, match="magic"):
        haptic.ControllerPacket.unpack(b"VFH1" + b"\0" * 36)


def test_safe_force():
    f, bad = haptic.safe_force([3.0, 4.0, 0.0], 2.5)
    np.testing.assert_allclose(f, [1.5, 2.0, 0.0]) and not bad
    f, bad = haptic.safe_force([np.nan, 0.0, 1.0], 2.5)
    assert bad and np.all(f == 0.0)
    f, bad = haptic.safe_force([np.inf, 0.0, 1.0], 2.5)
    assert bad and np.all(f == 0.0)


@pytest.fixture
def device():
    """A HapticBridge on an ephemeral loopback port and a device socket talking to it."""
    bridge = haptic.HapticBridge("127.0.0.1", 0, force_limit=5.0, timeout=0.05)
    dev = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dev.bind(("127.0.0.1", 0))
    dev.settimeout(1.0)
    yield bridge, dev
    bridge.close()
    dev.close()


def _receive_force(dev) -> haptic.ControllerPacket:
    data, _ = dev.recvfrom(256)
    return haptic.ControllerPacket.unpack(data)


def test_bridge_state_force_limit_nan_and_timeout(device):
    bridge, dev = device
    s = bridge.state()
    assert not s.connected and s.buttons == 0
    assert bridge.send_force([1.0, 0.0, 0.0]) is None  # no device yet
    dev.sendto(haptic.DevicePacket(41, 0.5, [0.01, 0.02, 0.03], BUTTON_DEADMAN).pack(),
               bridge.address)
    assert bridge.poll(1.0) == 1
    s = bridge.state()
    assert s.connected and not s.fault and s.seq == 41 and s.buttons == BUTTON_DEADMAN
    np.testing.assert_array_equal(s.position, [0.01, 0.02, 0.03])

    bridge.send_force([0.0, 0.0, 10.0])
    c = _receive_force(dev)
    assert c.seq == 41 and c.flags == haptic.FLAG_FORCE_ENABLED
    np.testing.assert_allclose(c.force, [0.0, 0.0, 5.0])  # clipped to the 5 N limit
    bridge.send_force([np.nan, 1.0, 0.0])
    c = _receive_force(dev)
    assert np.all(c.force == 0.0) and c.flags & haptic.FLAG_FAULT
    assert bridge.stats.force_faults == 1 and bridge.stats.clipped == 1

    time.sleep(0.08)  # longer than the 50 ms timeout
    s = bridge.state()
    assert s.fault and not s.connected and s.buttons == 0  # deadman released: the slave holds
    np.testing.assert_array_equal(s.position, [0.01, 0.02, 0.03])
    bridge.send_force([1.0, 0.0, 0.0])
    c = _receive_force(dev)
    assert np.all(c.force == 0.0) and c.flags == haptic.FLAG_FAULT
    assert bridge.stats.timeouts == 1
    # the device comes back
    dev.sendto(haptic.DevicePacket(42, 0.6, [0.0, 0.0, 0.0], 3).pack(), bridge.address)
    bridge.poll(1.0)
    s = bridge.state()
    assert s.connected and not s.fault and s.buttons == 3


def test_bridge_counts_and_drops_malformed_packets(device):
    bridge, dev = device
    for junk in (b"", b"\1" * 47, b"\1" * 49, b"XXXX" + b"\0" * 44,
                 haptic.ControllerPacket().pack()):
        dev.sendto(junk, bridge.address)
    dev.sendto(haptic.DevicePacket(5, 0.0, [0.1, 0.0, 0.0], 1).pack(), bridge.address)
    assert bridge.poll(1.0) >= 0
    assert wait_until(lambda: (bridge.poll(0.0), bridge.stats.received)[1] == 1, 1.0)
    assert bridge.stats.dropped == 5
    assert bridge.state().seq == 5


def test_round_trip_with_the_device_emulator():
    bridge = haptic.HapticBridge("127.0.0.1", 0, force_limit=4.0, timeout=0.1)
    emu = emulators.HapticEmulator(emulators.HapticEmulatorConfig(
        remote_port=bridge.address[1], duration=0.6, radius=0.02, period=1.0))
    emu.start()
    t_end = time.monotonic() + 0.5
    positions = []
    while time.monotonic() < t_end:
        if bridge.poll(0.01):
            s = bridge.state()
            positions.append((s.t_device, s.position))
            bridge.send_force([0.0, 0.0, 1.0 + 10.0 * (len(positions) % 2)])
    # the emulator stops by itself
    stats = emu.join(3.0)
    bridge.close()
    assert stats is not None and 500 <= stats["sent"] <= 601
    assert len(positions) > 200
    for t, p in positions[::20]:  # the scripted circle
        np.testing.assert_allclose(
            p, 0.02 * np.array([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t), 0.0]), atol=1e-12)
    assert stats["received"] > 200 and stats["dropped"] == 0
    assert stats["nonfinite_forces"] == 0
    assert stats["force_max_n"] == pytest.approx(4.0)  # the bridge's limit
    assert stats["latency_mean_ms"] is not None and stats["latency_mean_ms"] < 20.0


def test_emulator_counts_malformed_packets_and_replays_a_csv(tmp_path):
    f = tmp_path / "master.csv"
    f.write_text("t,x,y,z,psi,buttons\n0,0,0,0,0,0\n0.1,0.01,0,0,0,1\n1,0.01,0.02,0,0,3\n")
    ctrl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ctrl.bind(("127.0.0.1", 0))
    ctrl.settimeout(1.0)
    emu = emulators.HapticEmulator(emulators.HapticEmulatorConfig(
        remote_port=ctrl.getsockname()[1], duration=0.3, master_file=str(f)))
    p, b = emu.sample(0.05)
    np.testing.assert_allclose(p, [0.005, 0.0, 0.0]) and b == 0
    emu.start()
    data, addr = ctrl.recvfrom(256)
    d = haptic.DevicePacket.unpack(data)
    ctrl.sendto(b"junk", addr)
    ctrl.sendto(haptic.DevicePacket().pack(), addr)
    ctrl.sendto(haptic.ControllerPacket(d.seq, [0.0, 1.0, 0.0], 1).pack(), addr)
    stats = emu.join(3.0)
    ctrl.close()
    assert stats["dropped"] == 2 and stats["received"] == 1
    np.testing.assert_allclose(stats["force_last"], [0.0, 1.0, 0.0])
