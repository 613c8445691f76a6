"""HAPTIC/1: packet layout, safe_force and the device emulator (the controller side, over real
sockets, is tested in test_io_process.py)."""

import socket
import struct

import numpy as np
import pytest

from vf_drake.hardware import emulators, haptic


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
