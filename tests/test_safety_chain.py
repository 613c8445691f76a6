"""The whole master-to-command chain on hostile master streams (issue 12): property-based tests
(hypothesis, a few examples each, short runs) on the real diagram, and the issue's probes.

For any stream: the commands are finite, within the joint limits and within the velocity limits
for all joints together; the force is at most f_max, and zero outside ENABLED; with the deadman
released the command stays constant; the tip reference never goes below the forbidden region,
the measured tip at most its margin (1 mm) beyond; the RCM error stays at or below 1 mm.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vf_drake.bench.robustness import stream_B  # the bench's hostile streams, as inputs
from vf_drake.diagram import build_teleop_diagram, make_simulator, read_log
from vf_drake.fixtures import ForbiddenRegion
from vf_drake.kinematics import LwrKinematics
from vf_drake.scenario import load_scenario
from vf_drake.systems.master import ScriptedMaster, to_master_frame
from vf_drake.systems.supervisor import ENABLED
from vf_drake.systems.teleop_mapping import with_teleop_mapping
from vf_drake.surface import reconstruct
from vf_drake.task import control_points, make_mapping, make_trocar

SCENARIO = load_scenario()
KIN = LwrKinematics(tool_length=SCENARIO.robot.tool_length)
RATE = 1000.0


def _run(t, p_B, buttons, duration):
    """The stream (in B) through the teleop mapping and the whole diagram; the log."""
    s = SCENARIO
    mapping = make_mapping(s)
    device = ScriptedMaster(t, to_master_frame(mapping, p_B), np.zeros(len(t)), buttons)
    master = with_teleop_mapping(device, mapping.scale, period=1.0 / s.rates.reference_hz,
                                 max_speed=s.master.max_speed)
    td = build_teleop_diagram(s, master=master)
    sim = make_simulator(td)
    sim.AdvanceTo(duration)
    return td, read_log(td, sim.get_context())


def _measure(s, log):
    """The run's RCM error (trocar to the measured instrument axis, by the kinematics), how far the
    tip reference and the measured tip went below the reconstructed surface (along the reference
    plane's normal, the forbidden region's measure of depth) [mm], and the state transitions."""
    X = np.array([KIN.forward(q) for q in log["q_measured"]])
    d = np.asarray(s.trocar.p_BC) - X[:, :3, 3]
    rcm = np.linalg.norm(d - np.einsum("ni,ni->n", d, X[:, :3, 2])[:, None] * X[:, :3, 2], axis=1)
    region = ForbiddenRegion(reconstruct(control_points(s)), make_trocar(s), s.safety.max_penetration,
                             s.safety.workspace_radius)
    return {
        "rcm_error_max_mm": rcm.max() * 1e3,
        "reference_penetration_max_mm": max(region.depth_below(log["tip_reference"]).max(), 0.0) * 1e3,
        "penetration_max_mm": max(region.depth_below(log["tip_measured"]).max(), 0.0) * 1e3,
        "transitions": int(np.count_nonzero(np.diff(log["state"]))),
    }


def check_chain(td, log):
    s = td.scenario
    q = log["q_command"]
    assert np.isfinite(q).all() and np.isfinite(log["force"]).all()
    assert np.all(q >= KIN.q_min - 1e-12) and np.all(q <= KIN.q_max + 1e-12)
    # velocity limits, all joints together: the command changes at the reference ticks only
    dt = 1.0 / s.rates.reference_hz
    assert np.all(np.abs(np.diff(q, axis=0)) <= KIN.qd_max * dt * (1 + 1e-9))
    f = np.linalg.norm(log["force"], axis=1)
    enabled = log["state"] == ENABLED
    assert f.max() <= s.virtual_fixture.f_max * s.virtual_fixture.force_scale + 1e-9
    assert np.all(f[~enabled] == 0.0)
    # outside ENABLED the command is frozen (from the row after the one where it left ENABLED)
    idle = ~enabled[1:] & ~enabled[:-1]
    assert np.abs(np.diff(q, axis=0))[idle].max(initial=0.0) == 0.0
    m = _measure(s, log)
    assert m["reference_penetration_max_mm"] <= s.safety.max_penetration * 1e3 + 1e-6
    assert m["penetration_max_mm"] <= s.safety.max_penetration * 1e3 + 1.0
    assert m["rcm_error_max_mm"] <= 1.0
    return m


_segment = st.tuples(
    st.sampled_from(["hold", "jump", "dive", "shake", "noise", "storm"]),
    st.floats(0.05, 0.25),  # duration [s]
    st.floats(0.0, 1.0),  # size
    st.integers(0, 2**16),  # seed
)


def _stream(segments):
    """A hostile stream in B from hypothesis' segments (1 kHz samples)."""
    p0 = stream_B(SCENARIO, "jumps", 0.0)[1][0]
    ts, ps, bs, t0 = [], [], [], 0.0
    for kind, length, size, seed in segments:
        rng = np.random.default_rng(seed)
        n = max(int(length * RATE), 2)
        t = t0 + np.arange(n) / RATE
        p = np.tile(p0, (n, 1))
        b = np.ones(n)
        if kind == "jump":
            d = rng.normal(size=3)
            p = p + size * d / np.linalg.norm(d)
        elif kind == "dive":
            p[:, 2] = np.linspace(p0[2], p0[2] - 2.3 * size, n)
        elif kind == "shake":
            p = p + 0.02 * size * np.sin(2 * np.pi * 40.0 * (t - t0))[:, None] * rng.normal(size=3)
        elif kind == "noise":
            p = p + rng.normal(scale=0.01 * size, size=(n, 3))
        elif kind == "storm":
            b = rng.choice([0.0, 1.0, 3.0], size=n)
        ts.append(t), ps.append(p), bs.append(b)
        t0 = t[-1] + 1.0 / RATE
    return np.concatenate(ts), np.vstack(ps), np.concatenate(bs)


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(st.lists(_segment, min_size=2, max_size=4))
def test_any_hostile_stream_keeps_the_chain_safe(segments):
    t, p, b = _stream(segments)
    td, log = _run(t, p, b, float(t[-1]) + 0.2)
    check_chain(td, log)


@pytest.mark.parametrize("kind", ["dive", "deadman_storm"])
def test_adversarial_streams_of_the_robustness_bench(kind):
    """Two of `vf-drake bench robustness`'s streams, shortened (the bench runs 3 s each)."""
    t, p, b = stream_B(SCENARIO, kind, duration=1.2)
    td, log = _run(t, p, b, 1.2)
    m = check_chain(td, log)
    if kind == "dive":  # the master went 2 m deep: the reference stopped at the bound
        assert m["reference_penetration_max_mm"] == pytest.approx(SCENARIO.safety.max_penetration * 1e3,
                                                                  abs=0.05)
    else:
        assert m["transitions"] > 10


def test_with_the_deadman_released_the_arm_does_not_move():
    """The probe of issue 12: the IK no longer resolves redundancy while disengaged."""
    p0 = stream_B(SCENARIO, "jumps", 0.0)[1][0]
    t = np.array([0.0, 0.3, 0.301, 1.5])
    p = np.array([p0, p0, p0 + [0.02, 0.01, -0.01], p0 + [0.03, -0.02, -0.01]])
    td, log = _run(t, p, np.array([1.0, 0.0, 0.0, 0.0]), 1.5)
    released = log["t"] > 0.31
    assert np.all(log["state"][released] != ENABLED)
    assert np.ptp(log["q_command"][released], axis=0).max() == 0.0
    assert np.ptp(log["eta"][released]) == 0.0
    assert np.ptp(log["q_measured"][log["t"] > 0.8], axis=0).max() < 1e-4


def test_a_log_row_holds_signals_of_one_instant():
    """tip_measured is the tip of the row's q_measured, and the closest point and force are of
    that tip (the probe: tip_measured lagged q_measured by one sample)."""
    p0 = stream_B(SCENARIO, "jumps", 0.0)[1][0]
    t = np.array([0.0, 0.2, 0.6])
    p = np.array([p0, p0, p0 + [0.01, 0.01, -0.015]])
    td, log = _run(t, p, np.ones(3), 0.6)
    tips = np.array([KIN.forward(q)[:3, 3] for q in log["q_measured"]])
    np.testing.assert_allclose(log["tip_measured"], tips, atol=1e-12)
    cp = np.array([td.surface.closest_point(x).point for x in log["tip_measured"][::25]])
    np.testing.assert_allclose(log["closest_point"][::25], cp, atol=1e-9)


def test_a_stream_that_starts_with_a_jump_builds_and_runs_safely():
    """A master file whose first sample is 1 m away (out of the arm's reach) builds: the arm starts
    at robot.seed_q's trocar-consistent start, the trocar re-registers the master there and the
    rate limits bring the reference; the chain stays safe (the probe: build_teleop_diagram refused,
    "no initial configuration reaches the initial tip reference")."""
    t, p, b = _stream([("jump", 0.3, 1.0, 7), ("hold", 0.3, 0.0, 0)])
    assert np.linalg.norm(p[0] - p[-1]) == pytest.approx(1.0)
    td, log = _run(t, p, b, float(t[-1]))
    tip0 = KIN.forward(td.q_initial)[:3, 3]
    seed_tip = KIN.forward(np.asarray(SCENARIO.robot.seed_q))[:3, 3]
    assert np.linalg.norm(tip0 - seed_tip) < 1e-6
    m = check_chain(td, log)
    assert np.any(log["state"] == ENABLED) and m["transitions"] >= 2


def test_an_unreachable_start_is_one_line_naming_the_fields():
    s = load_scenario(data="robot: {seed_q: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}")
    p0 = stream_B(SCENARIO, "jumps", 0.0)[1][0]
    t = np.array([0.0, 0.1])
    p = np.tile(p0 + [1.0, 0.0, 0.0], (2, 1))
    mapping = make_mapping(s)
    device = ScriptedMaster(t, to_master_frame(mapping, p), np.zeros(2), np.ones(2))
    with pytest.raises(ValueError, match=r"robot\.seed_q.*robot\.initial_q") as e:
        build_teleop_diagram(s, master=device)
    assert "\n" not in str(e.value)
