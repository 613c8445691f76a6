"""Masters and the master-to-slave mapping: clutch, deadman, run-time scale, rate limit, replay,
and the interactive Meshcat master driven headless."""

import time

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from vf_drake.masters import meshcat_master_for_scenario
from vf_drake.scenario import load_scenario
from vf_drake.systems.guard import ForceGuard
from vf_drake.systems.master import ReplayMaster, ScriptedMaster, write_master_csv
from vf_drake.systems.meshcat_master import BUTTONS, MeshcatMaster, SLIDERS
from vf_drake.systems.supervisor import CLUTCHED, DISABLED, ENABLED, Supervisor
from vf_drake.systems.teleop_mapping import TeleopMapping, with_teleop_mapping
from vf_drake.systems.trocar import TrocarSystem
from vf_drake.task import master_offset, master_rotation
from vf_drake.trocar import BUTTON_CLUTCH, BUTTON_DEADMAN, MasterMapping, TrocarConstraint

DT = 1e-3
ENG, CL, OFF = BUTTON_DEADMAN, BUTTON_DEADMAN | BUTTON_CLUTCH, 0


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


@pytest.fixture(scope="module")
def mapping(scenario):
    return MasterMapping(scale=scenario.master.scale, R_BM=master_rotation(scenario),
                         p_offset=master_offset(scenario))


@pytest.fixture(scope="module")
def trocar(scenario):
    s = scenario
    return TrocarConstraint(np.asarray(s.trocar.p_BC, dtype=float),
                            reference_axis=tuple(s.trocar.reference_axis), min_depth=s.trocar.min_depth)


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


def teleop(master, trocar, mapping, *, conditioned=False, force=(1.0, -2.0, 0.5), **tm_kwargs):
    """master -> [TeleopMapping] -> Supervisor, TrocarSystem -> ForceGuard (fixed force in); logs
    at 1 kHz.
    Returns (simulator, logs dict of (N, n) arrays getter, systems)."""
    b = DiagramBuilder()
    b.AddSystem(master)
    ctx = master.CreateDefaultContext()
    p0 = master.GetOutputPort("position").Eval(ctx)
    src = master
    tm = None
    if conditioned:
        tm = b.AddSystem(TeleopMapping(mapping.scale, p_M_initial=p0, period=DT, **tm_kwargs))
        for n in ("position", "psi", "buttons"):
            b.Connect(master.GetOutputPort(n), tm.GetInputPort(n))
        if master.HasOutputPort("scale"):
            b.Connect(master.GetOutputPort("scale"), tm.scale_input)
        src = tm
    tr = b.AddSystem(TrocarSystem(trocar, mapping, mapping.to_slave(p0), period=DT))
    for n in ("position", "psi"):
        b.Connect(src.GetOutputPort(n), tr.GetInputPort(n))
    sup = b.AddSystem(Supervisor(DT))
    b.Connect(src.GetOutputPort("buttons"), sup.buttons_input)
    b.Connect(src.GetOutputPort("position"), sup.position_input)
    b.Connect(tr.status_output, sup.trocar_status_input)
    b.Connect(sup.state_output, tr.state_input)
    guard = b.AddSystem(ForceGuard(6.0))
    b.Connect(sup.state_output, guard.state_input)
    b.Connect(guard.force_output, master.GetInputPort("force"))
    logs = {
        "ref": LogVectorOutput(tr.p_BT_desired_output, b, DT),
        "state": LogVectorOutput(sup.state_output, b, DT),
        "force": LogVectorOutput(guard.force_output, b, DT),
        "master": LogVectorOutput(master.GetOutputPort("position"), b, DT),
    }
    diagram = b.Build()
    sim = Simulator(diagram)
    root = sim.get_mutable_context()
    guard.force_input.FixValue(guard.GetMyContextFromRoot(root), np.asarray(force, dtype=float))
    sup_context = sup.GetMyContextFromRoot(root)
    sup.ik_status_input.FixValue(sup_context, [1.0, 0.0, 0.0])  # no IK, no guard here: all good
    sup.guard_status_input.FixValue(sup_context, [0.0, 1.0])

    def get():
        out = {}
        for k, lg in logs.items():
            log = lg.FindLog(sim.get_context())
            out[k] = log.data().T.copy()
            out["t"] = log.sample_times().copy()
        out["state"] = out["state"][:, 0].round().astype(int)
        return out

    return sim, get, {"trocar": tr, "teleop_mapping": tm, "guard": guard, "diagram": diagram}


def clutch_script():
    """Engaged, moving 1 cm in x_M; clutch held while moving 3 cm further; released, moving on."""
    t = np.array([0.0, 0.5, 0.6, 1.6, 1.7, 2.2])
    x = np.array([0.0, 0.01, 0.01, 0.04, 0.04, 0.05])
    p = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    buttons = np.array([ENG, ENG, CL, ENG, ENG, ENG])  # zero-order hold: clutch on [0.6, 1.6)
    return t, p, buttons


@pytest.mark.parametrize("conditioned", [False, True])
def test_clutch_holds_the_slave_and_reengages_without_a_jump(trocar, mapping, conditioned):
    t, p, buttons = clutch_script()
    sim, get, _ = teleop(ScriptedMaster(t, p, None, buttons), trocar, mapping, conditioned=conditioned)
    sim.AdvanceTo(2.7)  # the script ends at 2.2 s; the tremor filter settles
    log = get()
    tt, ref, master = log["t"], log["ref"], log["master"]
    during = (tt > 0.601) & (tt < 1.6)
    assert np.all(log["state"][during] == CLUTCHED)
    # the master moved 3 cm during the clutch ...
    assert np.ptp(master[(tt >= 0.6) & (tt <= 1.6), 0]) == pytest.approx(0.03, abs=1e-3)
    # ... and the slave reference stood still
    assert np.abs(ref[during] - ref[during][0]).max() < 1e-12
    # re-engaging moves it by less than 1 mm in one step, and it never jumps after
    steps = np.linalg.norm(np.diff(ref, axis=0), axis=1)
    after = tt[1:] >= 1.6
    assert steps[after].max() < 1e-3
    assert np.all(log["state"][tt > 1.63] == ENABLED)  # after ALIGNING
    # engaged motion maps with the scale: 1 cm before, 1 cm after (master) -> 2 cm slave each
    moved_after = np.linalg.norm(ref[-1] - ref[during][0])
    assert moved_after == pytest.approx(mapping.scale * 0.01, rel=0.05)


def test_deadman_holds_the_slave_and_sends_no_force(trocar, mapping):
    t = np.array([0.0, 0.3, 0.4, 1.0, 1.1, 1.4])
    x = np.array([0.0, 0.005, 0.005, 0.025, 0.025, 0.03])
    p = np.column_stack([np.zeros_like(x), x, np.zeros_like(x)])
    buttons = np.array([ENG, ENG, OFF, ENG, ENG, ENG])  # deadman released on [0.4, 1.0)
    sim, get, _ = teleop(ScriptedMaster(t, p, None, buttons), trocar, mapping)
    sim.AdvanceTo(1.4)
    log = get()
    tt, ref, force = log["t"], log["ref"], log["force"]
    released = (tt > 0.401) & (tt < 1.0)
    assert np.all(log["state"][released] == DISABLED)
    assert np.abs(ref[released] - ref[released][0]).max() < 1e-12
    assert np.abs(force[released]).max() == 0.0  # no force while the deadman is released
    engaged = (tt > 0.05) & (tt < 0.4)
    np.testing.assert_allclose(force[engaged], np.tile([1.0, -2.0, 0.5], (engaged.sum(), 1)))
    steps = np.linalg.norm(np.diff(ref, axis=0), axis=1)
    assert steps.max() < 1e-3  # re-engaging: no jump


def test_replay_master_has_the_same_button_semantics(trocar, mapping, tmp_path):
    t, p, buttons = clutch_script()
    f = tmp_path / "master.csv"
    write_master_csv(f, t, p, np.zeros_like(t), buttons)
    sim, get, _ = teleop(ReplayMaster.from_csv(f), trocar, mapping)
    sim.AdvanceTo(2.2)
    log = get()
    during = (log["t"] > 0.601) & (log["t"] < 1.6)
    assert np.all(log["state"][during] == CLUTCHED)
    assert np.abs(log["ref"][during] - log["ref"][during][0]).max() < 1e-12
    assert np.linalg.norm(np.diff(log["ref"], axis=0), axis=1).max() < 1e-3


def test_rate_limit_turns_a_master_jump_into_a_ramp(trocar, mapping):
    v_max = 0.1
    t = np.array([0.0, 0.2, 0.2005, 1.5])
    p = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.02], [0.0, 0.0, 0.02]])  # 2 cm jump
    sim, get, _ = teleop(ScriptedMaster(t, p), trocar, mapping, conditioned=True, max_speed=v_max)
    sim.AdvanceTo(1.5)
    log = get()
    steps = np.linalg.norm(np.diff(log["ref"], axis=0), axis=1)
    assert steps.max() <= v_max * DT * (1 + 1e-9)  # never faster than v_max
    np.testing.assert_allclose(log["ref"][-1] - log["ref"][0],
                               mapping.scale * (mapping.R_BM @ [0.0, 0.0, 0.02]), atol=1e-9)
    # without the teleop mapping the same jump reaches the slave in one step
    sim, get, _ = teleop(ScriptedMaster(t, p), trocar, mapping, conditioned=False)
    sim.AdvanceTo(0.5)
    assert np.linalg.norm(np.diff(get()["ref"], axis=0), axis=1).max() > 5e-3


def test_run_time_scale_changes_the_gain_without_moving_the_slave(trocar, mapping):
    """The scale input changes mid-motion: no jump at the change, then the new gain."""
    t = np.array([0.0, 2.0])
    p = np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]])  # 1 cm/s along x_M
    b = DiagramBuilder()
    master = b.AddSystem(ScriptedMaster(t, p))
    tm = b.AddSystem(TeleopMapping(mapping.scale, max_speed=1.0, period=DT))
    tr = b.AddSystem(TrocarSystem(trocar, mapping, mapping.to_slave(np.zeros(3)), period=DT))
    for n in ("position", "psi", "buttons"):
        b.Connect(master.GetOutputPort(n), tm.GetInputPort(n))
    for n in ("position", "psi"):
        b.Connect(tm.GetOutputPort(n), tr.GetInputPort(n))
    ref_log = LogVectorOutput(tr.p_BT_desired_output, b, DT)
    d = b.Build()
    sim = Simulator(d)
    root = sim.get_mutable_context()
    master.force_input.FixValue(master.GetMyContextFromRoot(root), np.zeros(3))
    tm_ctx = tm.GetMyContextFromRoot(root)
    tm.scale_input.FixValue(tm_ctx, [mapping.scale])
    tr.state_input.FixValue(tr.GetMyContextFromRoot(root), [float(ENABLED)])
    sim.AdvanceTo(1.0)
    tm.scale_input.FixValue(tm_ctx, [0.5])
    sim.AdvanceTo(2.0)
    ref = ref_log.FindLog(sim.get_context()).data().T
    tt = ref_log.FindLog(sim.get_context()).sample_times()
    speed = np.linalg.norm(np.diff(ref, axis=0), axis=1) / DT
    # (after the tremor filter's transient, ~0.3 s)
    assert speed[(tt[1:] > 0.3) & (tt[1:] < 0.99)].mean() == pytest.approx(mapping.scale * 0.01, rel=0.02)
    assert speed[(tt[1:] > 1.3) & (tt[1:] < 1.99)].mean() == pytest.approx(0.5 * 0.01, rel=0.02)
    assert speed.max() < 1.5 * mapping.scale * 0.01  # no jump at the change
    ctx = tm.GetMyContextFromRoot(sim.get_context())
    assert tm.scale_output.Eval(ctx)[0] == 0.5


def test_teleop_mapping_validates():
    with pytest.raises(ValueError):
        TeleopMapping(0.0)
    with pytest.raises(ValueError):
        TeleopMapping(2.0, scale_range=(3.0, 4.0))
    with pytest.raises(ValueError):
        TeleopMapping(2.0, max_speed=0.0)


# --- the interactive master ----------------------------------------------------------------


def _click(meshcat, name):
    """A browser click on a Meshcat button (the websocket message, msgpack by hand)."""
    def s(text):
        b = text.encode()
        assert len(b) < 32
        return bytes([0xA0 | len(b)]) + b

    before = meshcat.GetButtonClicks(name)
    meshcat._InjectWebsocketMessage(bytes([0x82]) + s("type") + s("button") + s("name") + s(name))
    for _ in range(100):
        if meshcat.GetButtonClicks(name) > before:
            return
        time.sleep(0.01)
    raise AssertionError("the click did not arrive")


def test_meshcat_master_sliders_drive_the_slave(meshcat, scenario, trocar, mapping):
    master = meshcat_master_for_scenario(meshcat, scenario, mapping)
    sim, get, systems = teleop(master, trocar, mapping, conditioned=True, force=(0.0, 3.0, 4.0))
    tr = systems["trocar"]
    root = sim.get_mutable_context()
    ref = lambda: tr.p_BT_desired_output.Eval(tr.GetMyContextFromRoot(root)).copy()  # noqa: E731
    sim.AdvanceTo(0.2)
    r0 = ref()
    # deadman released (the default): moving a slider does not move the slave
    meshcat.SetSliderValue(SLIDERS["x"], meshcat.GetSliderValue(SLIDERS["x"]) + 0.01)
    sim.AdvanceTo(0.5)
    np.testing.assert_array_equal(ref(), r0)
    assert meshcat.GetSliderValue(SLIDERS["force"]) == 0.0  # no force while disengaged
    # engage (the deadman key), then move x_M by 1 cm: the slave moves by scale R_BM dx
    _click(meshcat, BUTTONS["deadman"][0])
    sim.AdvanceTo(0.8)
    assert meshcat.GetSliderValue(SLIDERS["deadman"]) == 1.0
    r1 = ref()
    np.testing.assert_allclose(r1, r0, atol=1e-9)  # engaging re-registers: no jump
    meshcat.SetSliderValue(SLIDERS["x"], meshcat.GetSliderValue(SLIDERS["x"]) + 0.01)
    sim.AdvanceTo(2.0)  # 2 cm at the 5 cm/s rate limit, then the tremor filter settles
    np.testing.assert_allclose(ref() - r1, mapping.scale * (mapping.R_BM @ [0.01, 0.0, 0.0]), atol=1e-5)
    # the force display shows |force|
    assert meshcat.GetSliderValue(SLIDERS["force"]) == pytest.approx(5.0, abs=0.01)
    # the scale slider: half the scale, half the motion
    meshcat.SetSliderValue(SLIDERS["scale"], 1.0)
    sim.AdvanceTo(2.1)
    r2 = ref()
    meshcat.SetSliderValue(SLIDERS["y"], meshcat.GetSliderValue(SLIDERS["y"]) - 0.01)
    sim.AdvanceTo(3.0)
    np.testing.assert_allclose(ref() - r2, 1.0 * (mapping.R_BM @ [0.0, -0.01, 0.0]), atol=1e-5)
    # clutch: the master moves, the slave holds; on release no jump
    meshcat.SetSliderValue(SLIDERS["clutch"], 1.0)
    sim.AdvanceTo(3.1)
    r3 = ref()
    meshcat.SetSliderValue(SLIDERS["z"], meshcat.GetSliderValue(SLIDERS["z"]) + 0.03)
    sim.AdvanceTo(3.4)
    np.testing.assert_array_equal(ref(), r3)
    meshcat.SetSliderValue(SLIDERS["clutch"], 0.0)
    sim.AdvanceTo(3.6)
    np.testing.assert_allclose(ref(), r3, atol=1e-9)
    master.delete_controls()


def test_meshcat_master_in_the_teleop_diagram(meshcat, scenario):
    """The interactive master through `build_teleop_diagram` (wrapped with the teleop mapping):
    slider motion reaches the simulated robot's tip."""
    from vf_drake.diagram import build_teleop_diagram, make_simulator

    mapping = MasterMapping(scale=scenario.master.scale, R_BM=master_rotation(scenario),
                            p_offset=master_offset(scenario))
    interactive = meshcat_master_for_scenario(meshcat, scenario, mapping, deadman_initial=True)
    td = build_teleop_diagram(scenario, master=with_teleop_mapping(interactive, mapping.scale))
    sim = make_simulator(td)
    root = sim.get_mutable_context()
    fk = td["forward_kinematics"]
    tip = lambda: fk.p_BT_measured_output.Eval(fk.GetMyContextFromRoot(root)).copy()  # noqa: E731
    sim.AdvanceTo(0.3)
    p0 = tip()
    meshcat.SetSliderValue(SLIDERS["y"], meshcat.GetSliderValue(SLIDERS["y"]) - 0.005)
    sim.AdvanceTo(1.6)
    moved = tip() - p0
    expected = mapping.scale * (mapping.R_BM @ [0.0, -0.005, 0.0])  # 1 cm down in B
    np.testing.assert_allclose(moved, expected, atol=1.5e-3)
    interactive.delete_controls()


def test_meshcat_master_validates(meshcat):
    with pytest.raises(ValueError):
        MeshcatMaster(meshcat, period=0.0)
    with pytest.raises(ValueError):
        MeshcatMaster(meshcat, scale=10.0, scale_range=(0.5, 4.0))


def test_build_master_kinds(scenario, meshcat, tmp_path):
    from vf_drake.systems.master import ScriptedMaster as Plain
    from vf_drake.systems.surgeon import SimulatedSurgeon
    from vf_drake.masters import build_master
    from vf_drake.systems.teleop_mapping import ConditionedMaster

    s1 = build_master(scenario, "scripted", seed=3)
    assert isinstance(s1, ConditionedMaster) and isinstance(s1.device, SimulatedSurgeon)
    assert s1.subject.seed == 3 and s1.duration == s1.device.duration  # attributes forwarded
    assert build_master(scenario, "scripted", seed=3).subject == s1.subject
    assert build_master(scenario, "scripted", seed=4).subject != s1.subject
    path = build_master(scenario, "path")
    assert type(path.device) is Plain
    f = tmp_path / "m.csv"
    write_master_csv(f, [0.0, 1.0], np.zeros((2, 3)), [0.0, 0.0], [1, 1])
    assert isinstance(build_master(scenario, "replay", file=str(f)).device, ReplayMaster)
    interactive = build_master(scenario, "meshcat", meshcat=meshcat)
    assert isinstance(interactive.device, MeshcatMaster)
    interactive.device.delete_controls()
    for kind, kwargs in (("meshcat", {}), ("replay", {}), ("nonsense", {})):
        with pytest.raises(ValueError):
            build_master(scenario, kind, **kwargs)
    for m in (s1, path):
        for name in ("position", "psi", "buttons", "scale"):
            m.GetOutputPort(name)
        m.GetInputPort("force")


def test_tremor_filter_attenuates_10_hz_and_passes_slow_motion(trocar, mapping):
    t = np.arange(0.0, 2.0, 0.002)
    slow = 0.005 * t  # 5 mm/s in x_M
    tremor = 2e-4 * np.sin(2 * np.pi * 10.0 * t)  # 0.2 mm at 10 Hz in y_M
    p = np.column_stack([slow, tremor, np.zeros_like(t)])
    sim, get, _ = teleop(ScriptedMaster(t, p), trocar, mapping, conditioned=True)
    sim.AdvanceTo(2.0)
    log = get()
    late = log["t"] > 1.0
    y_B = mapping.R_BM @ [0.0, 1.0, 0.0]
    x_B = mapping.R_BM @ [1.0, 0.0, 0.0]
    d = log["ref"][late] - log["ref"][late].mean(axis=0)
    amp = np.abs(d @ y_B).max() / mapping.scale  # back at master scale
    assert amp < 2e-4 / 5  # at least 5x attenuation
    v = np.diff(log["ref"][late] @ x_B) / DT
    assert v.mean() == pytest.approx(mapping.scale * 0.005, rel=0.02)


def _pack(o) -> bytes:
    """The little of msgpack a Meshcat websocket message needs (maps, short strings, lists, floats)."""
    import struct

    if isinstance(o, dict):
        return bytes([0x80 | len(o)]) + b"".join(_pack(k) + _pack(v) for k, v in o.items())
    if isinstance(o, str):
        b = o.encode()
        return bytes([0xA0 | len(b)]) + b
    if isinstance(o, (list, tuple)):
        return bytes([0x90 | len(o)]) + b"".join(_pack(v) for v in o)
    if isinstance(o, int):
        return bytes([o])
    return b"\xcb" + struct.pack(">d", float(o))


def _gamepad(meshcat, buttons, axes):
    meshcat._InjectWebsocketMessage(_pack({"type": "gamepad", "name": "", "gamepad": {
        "index": 0, "button_values": [float(b) for b in buttons], "axes": [float(a) for a in axes]}}))
    for _ in range(100):
        pad = meshcat.GetGamepad()
        if pad.index is not None and list(pad.axes) == [float(a) for a in axes]:
            return
        time.sleep(0.01)
    raise AssertionError("the gamepad message did not arrive")


def test_meshcat_master_gamepad(trocar, mapping):
    meshcat = Meshcat()  # its own: the gamepad state stays with the instance
    master = MeshcatMaster(meshcat, scale=mapping.scale)
    sim, get, systems = teleop(master, trocar, mapping, conditioned=True)
    tr = systems["trocar"]
    root = sim.get_mutable_context()
    ref = lambda: tr.p_BT_desired_output.Eval(tr.GetMyContextFromRoot(root)).copy()  # noqa: E731
    sim.AdvanceTo(0.1)
    r0 = ref()
    # RB held (deadman) and the left stick half right: the handle moves along +x_M at 25 mm/s
    _gamepad(meshcat, [0, 0, 0, 0, 0, 1, 0, 0], [0.5, 0.0, 0.0, 0.0])
    sim.AdvanceTo(0.5)
    x = meshcat.GetSliderValue(SLIDERS["x"])
    assert x == pytest.approx(0.025 * 0.4, abs=2e-3)  # the slider follows the gamepad
    _gamepad(meshcat, [0, 0, 0, 0, 0, 1, 0, 0], [0.0, 0.0, 0.0, 0.0])
    sim.AdvanceTo(1.2)
    moved = ref() - r0
    # (engaged in the same poll as the first stick step: that one 0.5 mm step is not mapped)
    np.testing.assert_allclose(moved, mapping.scale * (mapping.R_BM @ [x, 0.0, 0.0]), atol=1.2e-3)
    assert np.linalg.norm(moved) > 0.015
    # RB released: the deadman drops, the slave holds while the stick moves the handle
    _gamepad(meshcat, [0] * 8, [0.0, 0.0, 0.0, 1.0])
    sim.AdvanceTo(1.5)
    r1 = ref()
    sim.AdvanceTo(1.8)
    np.testing.assert_array_equal(ref(), r1)
    assert meshcat.GetSliderValue(SLIDERS["y"]) < -0.005  # right stick down: y_M down
    assert int(get()["state"][-1]) == DISABLED
