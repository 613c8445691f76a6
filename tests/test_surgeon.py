"""The simulated surgeon: determinism per seed, a population of subjects, the hand, the device,
and the study's effect (closer to the surface with the fixture on)."""

import math

import numpy as np
import pytest

from vf_drake.scenario import load_scenario
from vf_drake.surgeon import SurgeonConfig, SurgeonModel
from vf_drake.task import control_points, master_offset, master_rotation, target_path
from vf_drake.trocar import MasterMapping


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("default")


@pytest.fixture(scope="module")
def mapping(scenario):
    return MasterMapping(
        scale=scenario.master.scale, R_BM=master_rotation(scenario), p_offset=master_offset(scenario)
    )


@pytest.fixture(scope="module")
def path(scenario):
    return target_path(scenario)


def quiet(**changes) -> SurgeonConfig:
    """A surgeon without perception errors, tremor or yield (the nominal motion and the hand)."""
    base = dict(depth_bias=0.0, depth_bias_spread=0.0, depth_std=0.0, lateral_std=0.0,
                tremor_rms=0.0, yield_rate=0.0, impedance_spread=0.0, task_time_spread=0.0)
    base.update(changes)
    return SurgeonConfig(**base)


# --- the numpy core -------------------------------------------------------------------------


def test_same_seed_same_run(path, mapping):
    a = SurgeonModel(SurgeonConfig(), path, mapping, seed=7)
    b = SurgeonModel(SurgeonConfig(), path, mapping, seed=7)
    assert a.subject == b.subject
    ta, pa = a.run(3.0)
    tb, pb = b.run(3.0)
    np.testing.assert_array_equal(pa, pb)


def test_different_seeds_different_subjects(path, mapping):
    models = [SurgeonModel(SurgeonConfig(), path, mapping, seed=s) for s in range(6)]
    subjects = [m.subject for m in models]
    for field in ("task_time", "depth_bias", "hand_stiffness", "hand_damping", "hand_mass",
                  "tremor_freq"):
        values = [getattr(s, field) for s in subjects]
        assert len(set(values)) == len(values), field
    assert all(8.0 <= s.tremor_freq <= 12.0 for s in subjects)
    runs = [m.run(2.0)[1] for m in models[:3]]
    assert np.abs(runs[0] - runs[1]).max() > 1e-4
    assert np.abs(runs[1] - runs[2]).max() > 1e-4


def test_nominal_motion_follows_the_path_in_the_task_time(path, mapping):
    cfg = quiet()
    m = SurgeonModel(cfg, path, mapping, seed=0)
    assert m.task_end == pytest.approx(cfg.approach_time + cfg.task_time)
    np.testing.assert_allclose(m.target_B(cfg.approach_time), path[0], atol=1e-12)
    np.testing.assert_allclose(m.target_B(m.task_end + 5.0), path[-1], atol=1e-12)
    np.testing.assert_allclose(m.target_B(0.0), path[0] + [0, 0, cfg.start_height], atol=1e-12)
    # the intent maps back onto the path through the master mapping
    t = cfg.approach_time + 0.4 * cfg.task_time
    np.testing.assert_allclose(mapping.to_slave(m.intent_M(t)), m.target_B(t), atol=1e-12)
    # the default population takes about the paper's 66 s along the path
    times = [SurgeonModel(SurgeonConfig(), path, mapping, seed=s).subject.task_time for s in range(20)]
    assert 60.0 < np.mean(times) < 72.0


def test_depth_error_is_larger_and_slower_than_the_lateral_one(path, mapping):
    m = SurgeonModel(SurgeonConfig(depth_bias=0.0, depth_bias_spread=0.0, depth_scale_spread=0.0,
                                   lateral_scale_spread=0.0), path, mapping, seed=3, duration=600.0)
    t = np.arange(0.0, 600.0, 0.05)
    e = np.array([m.perception_error_B(ti) for ti in t])
    depth, lateral = e[:, 2], e[:, :2]  # view axis -z in B: depth is vertical
    assert 0.010 < depth.std() < 0.025
    assert 0.002 < lateral.std(axis=0).min() and lateral.std(axis=0).max() < 0.007
    assert depth.std() > 2 * lateral.std(axis=0).max()

    def correlation_time(x):
        x = x - x.mean()
        ac = np.correlate(x[:4000], x[:4000], "full")[3999:]
        return 0.05 * int(np.argmax(ac < ac[0] / math.e))

    assert correlation_time(depth) > 1.5 * correlation_time(lateral[:, 0])
    # smooth: a person's misjudgment drifts, it does not jump
    assert np.abs(np.diff(depth)).max() / 0.05 < 0.05  # [m/s]


def test_subjects_errors_scale_log_normally(path, mapping):
    # each subject's depth and lateral error std: the config's times exp(spread N(0, 1))
    cfg = SurgeonConfig(depth_scale_spread=0.5, lateral_scale_spread=2.2)
    subjects = [SurgeonModel(cfg, path, mapping, seed=s, duration=5.0).subject for s in range(200)]
    for name, spread in (("depth_std", 0.5), ("lateral_std", 2.2)):
        z = np.log([getattr(p, name) / getattr(cfg, name) for p in subjects])
        assert abs(z.mean()) < 3 * spread / math.sqrt(200) and z.std() == pytest.approx(spread, rel=0.15)
    flat = SurgeonModel(SurgeonConfig(depth_scale_spread=0.0), path, mapping, seed=1, duration=5.0).subject
    assert flat.depth_std == SurgeonConfig().depth_std


def test_tremor_is_8_to_12_hz_and_sub_millimetre(path, mapping):
    cfg = quiet(tremor_rms=1.5e-4)
    m = SurgeonModel(cfg, path, mapping, seed=5)
    dt = 1e-3
    t, p = m.run(cfg.approach_time + 4.0, dt=dt)  # at the path start, then slowly along the path
    x = p[t > cfg.approach_time + 1.0]
    n = np.arange(len(x))
    x = x - np.array([np.polyval(np.polyfit(n, x[:, k], 3), n) for k in range(3)]).T  # detrend
    rms = np.sqrt((x**2).mean(axis=0))
    assert 0.3 * cfg.tremor_rms < rms.mean() < 2.5 * cfg.tremor_rms
    assert np.abs(x).max() < 1e-3  # sub-millimetre
    spectrum = np.abs(np.fft.rfft(x[:, 0]))
    f = np.fft.rfftfreq(len(x), dt)
    peak = f[np.argmax(spectrum[1:]) + 1]
    assert 7.0 < peak < 13.0
    assert abs(peak - m.subject.tremor_freq) < 1.5


def test_hand_is_an_impedance(path, mapping):
    """A constant device force F displaces the handle by F / k at rest (the hand's stiffness)."""
    cfg = quiet(approach_time=0.0)
    m = SurgeonModel(cfg, path, mapping, seed=0)
    F = np.array([0.0, 1.5, 0.0])
    x = m.initial_state()
    x0 = x.copy()
    for k in range(3000):  # at t = 0 the intent stays at the path start
        x = m.step(x, 0.0, F, 1e-3)
    np.testing.assert_allclose(x[0:3] - x0[0:3], F / cfg.hand_stiffness, atol=1e-5)
    assert np.abs(x[3:6]).max() < 1e-4


def test_device_force_and_workspace_limits(path, mapping):
    m = SurgeonModel(SurgeonConfig(), path, mapping, seed=0)
    f = m.device_force([30.0, 0.0, 40.0])
    assert np.linalg.norm(f) == pytest.approx(9.0)
    np.testing.assert_allclose(f / 9.0, [0.6, 0.0, 0.8])
    np.testing.assert_array_equal(m.device_force([np.nan, 0, 0]), np.zeros(3))
    p, v = m.clip_workspace(np.array([0.1, 0.0, 0.0]), np.array([1.0, 1.0, 0.0]))
    np.testing.assert_allclose(p, [0.05, 0.0, 0.0])
    np.testing.assert_allclose(v, [0.0, 1.0, 0.0])
    # a huge force never pushes the handle out of the workspace
    x = m.initial_state()
    for k in range(2000):
        x = m.step(x, 0.001 * k, [0.0, 50.0, 0.0], 1e-3)
        assert np.linalg.norm(x[0:3]) <= 0.05 + 1e-12


def test_config_validation(path, mapping):
    for bad in (dict(hand_stiffness=0.0), dict(task_time=-1.0), dict(tremor_freq=[12.0, 8.0]),
                dict(view_axis=[0.0, 0.0, 0.0]), dict(depth_std=float("nan")),
                dict(force_limit=0.0)):
        with pytest.raises(ValueError):
            SurgeonModel(SurgeonConfig(**bad), path, mapping)
    with pytest.raises(ValueError):
        SurgeonModel(SurgeonConfig(), path[:1], mapping)
    with pytest.raises(ValueError):
        SurgeonModel(SurgeonConfig(), path, mapping, seed=-1)


def test_config_loads_from_yaml():
    from pydrake.common.yaml import yaml_load_typed

    cfg = yaml_load_typed(schema=SurgeonConfig, data="{hand_stiffness: 250.0, tremor_freq: [9.0, 11.0]}")
    assert cfg.hand_stiffness == 250.0 and cfg.tremor_freq == [9.0, 11.0]
    assert cfg.task_time == 66.0


def _offline_distance(model, surface, fixture, mapping, vf: bool, dt=2e-3):
    """Mean |distance| from the surface along the task, with an ideal slave (tip = mapping(p_M))."""
    hint = [None]
    d = []

    def force(t, p_M):
        p_B = mapping.to_slave(p_M)
        cp = surface.closest_point(p_B, hint=hint[0])
        hint[0] = cp.hint
        if t > model.config.approach_time:
            d.append(abs(cp.distance))
        return mapping.force_to_master(fixture.force(p_B, cp.point)) if vf else np.zeros(3)

    model.run(model.task_end, force, dt=dt)
    return float(np.mean(d))


def test_population_reproduces_the_study_offline(scenario, path, mapping):
    """Ideal slave, full task: with the fixture the same subjects stay closer to the surface, in
    the range of the paper's Table I (19.0 mm w/o, 6.9 mm with feedback)."""
    from vf_drake.fixtures import GuidanceFixture
    from vf_drake.surface import reconstruct

    surface = reconstruct(control_points(scenario))
    fixture = GuidanceFixture(scenario.virtual_fixture.f_max, scenario.virtual_fixture.d_f)
    off, on = [], []
    for seed in range(3):
        off.append(_offline_distance(SurgeonModel(SurgeonConfig(), path, mapping, seed), surface,
                                     fixture, mapping, False, dt=4e-3))
        on.append(_offline_distance(SurgeonModel(SurgeonConfig(), path, mapping, seed), surface,
                                    fixture, mapping, True, dt=4e-3))
    assert all(a < b for a, b in zip(on, off))
    assert 0.008 < np.mean(off) < 0.030
    assert 0.003 < np.mean(on) < 0.012
    assert np.mean(off) / np.mean(on) > 1.8


# --- the LeafSystem ------------------------------------------------------------------------


def _run_system(scenario, mapping, seed, duration, force=(0.0, 0.0, 0.0), config=None):
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput

    from vf_drake.masters import simulated_surgeon_for_path

    b = DiagramBuilder()
    surgeon = b.AddSystem(simulated_surgeon_for_path(scenario, mapping, seed=seed, config=config))
    log = LogVectorOutput(surgeon.position_output, b, 1e-3)
    d = b.Build()
    sim = Simulator(d)
    ctx = sim.get_mutable_context()
    surgeon.force_input.FixValue(surgeon.GetMyContextFromRoot(ctx), np.asarray(force, dtype=float))
    sim.AdvanceTo(duration)
    return surgeon, log.FindLog(ctx).data().T.copy()


def test_system_master_interface_and_determinism(scenario, mapping):
    from vf_drake.systems.master import deadman, clutch

    s1, a = _run_system(scenario, mapping, 4, 1.0)
    _, b = _run_system(scenario, mapping, 4, 1.0)
    _, c = _run_system(scenario, mapping, 5, 1.0)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-5
    ctx = s1.CreateDefaultContext()
    s1.force_input.FixValue(ctx, np.zeros(3))
    for name, size in (("position", 3), ("psi", 1), ("buttons", 1)):
        assert s1.GetOutputPort(name).size() == size
    assert s1.GetInputPort("force").size() == 3
    buttons = s1.GetOutputPort("buttons").Eval(ctx)[0]
    assert deadman(buttons) and not clutch(buttons)
    assert s1.duration == pytest.approx(s1.model.task_end)
    # the system steps exactly as the numpy core does
    model = SurgeonModel(s1.model.config, s1.model._p_nom[1:], mapping, seed=4)
    t, p = model.run(0.5)
    np.testing.assert_allclose(a[:400], p[:400], atol=1e-12)


def test_system_hand_yields_to_the_device_force(scenario, mapping):
    cfg = quiet()
    _, free = _run_system(scenario, mapping, 0, 1.0, config=cfg)
    _, pushed = _run_system(scenario, mapping, 0, 1.0, force=(0.0, -3.0, 0.0), config=cfg)
    np.testing.assert_allclose(pushed[-1] - free[-1], [0.0, -3.0 / cfg.hand_stiffness, 0.0], atol=2e-4)


def test_surgeon_with_fixture_ends_closer_to_the_surface(scenario):
    """The whole teleoperation diagram (robot, IK, surface generator, fixture) with the same
    subject twice, fixture off and on, on a shortened task; the surgeon drives it through the
    teleop mapping (rate limit), as every master should."""
    from vf_drake.diagram import build_teleop_diagram, make_simulator, read_log
    from vf_drake.masters import simulated_surgeon_for_path
    from vf_drake.systems.teleop_mapping import with_teleop_mapping

    # smaller depth errors than the defaults: the reachable space above the middle of the default
    # path is only ~30 mm (joint 4 limit), and this test is about the fixture, not reachability
    cfg = SurgeonConfig(task_time=10.0, approach_time=1.5, depth_bias=0.008, depth_bias_spread=0.0,
                        depth_std=0.008, depth_scale_spread=0.0, lateral_scale_spread=0.0)
    result = {}
    for vf in (False, True):
        mapping = MasterMapping(scale=scenario.master.scale, R_BM=master_rotation(scenario),
                                p_offset=master_offset(scenario))
        surgeon = simulated_surgeon_for_path(scenario, mapping, seed=0, config=cfg)
        master = with_teleop_mapping(surgeon, mapping.scale, max_speed=0.1)
        td = build_teleop_diagram(scenario, master=master, vf_enabled=vf)
        sim = make_simulator(td)
        sim.AdvanceTo(surgeon.duration)
        log = read_log(td, sim.get_context())
        late = log["t"] > cfg.approach_time + 1.0
        result[vf] = (np.abs(log["distance_to_surface"][late]).mean(), log)
    d_off, log_off = result[False]
    d_on, log_on = result[True]
    assert log_off["ik_ok"].mean() > 0.95 and log_on["ik_ok"].mean() > 0.95
    assert np.abs(log_off["force"]).max() == 0.0
    assert np.linalg.norm(log_on["force"], axis=1).max() > 0.5
    assert d_on < 0.75 * d_off
    # and over the last 2 s too ("ends closer")
    end = log_on["t"] > log_on["t"][-1] - 2.0
    assert np.abs(log_on["distance_to_surface"][end]).mean() < np.abs(
        log_off["distance_to_surface"][end]).mean()


def test_the_scenario_s_surgeon_config_drives_the_simulated_surgeon(mapping):
    from vf_drake.masters import simulated_surgeon_for_path

    s = load_scenario(data="master: {surgeon: {hand_stiffness: 123.0, tremor_rms: 2.0e-4}}")
    model = simulated_surgeon_for_path(s, mapping, seed=0).model
    assert model.config.hand_stiffness == 123.0 and model.config.tremor_rms == 2.0e-4
    assert model.config.hand_damping == SurgeonConfig().hand_damping  # the rest: the defaults


def test_step_is_exact_on_and_off_its_tabulated_grid(path, mapping):
    """The open-loop intent is tabulated at step_rate for speed; a step at any other time is
    computed, so the hand's step does not depend on the table."""
    a = SurgeonModel(SurgeonConfig(), path, mapping, seed=4, step_rate=1000.0)
    b = SurgeonModel(SurgeonConfig(), path, mapping, seed=4, step_rate=2000.0)
    x = a.initial_state()
    f = np.array([0.3, -0.2, 0.5])
    for t in (0.0, 0.0105, 3.2, 41.0125):  # on both grids, on b's only, ...
        np.testing.assert_allclose(a.step(x, t, f, 1e-3), b.step(x, t, f, 1e-3), rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match="step_rate"):
        SurgeonModel(SurgeonConfig(), path, mapping, seed=4, step_rate=0.0)
