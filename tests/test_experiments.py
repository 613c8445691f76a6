"""Experiments: the footprint areas (Table II), the study statistics (Table I), small end-to-end runs."""

import json
import math

import numpy as np
import pytest

from vf_drake.experiments import footprint as fp
from vf_drake.experiments import study as st
from vf_drake.task import make_trocar


# --- areas on hand-made motions -------------------------------------------------------------------


def test_translating_segment_sweeps_a_rectangle():
    # A segment of length 0.5 along y moving 1 m along x sweeps a 1 x 0.5 rectangle.
    x = np.linspace(0.0, 1.0, 11)
    A = np.c_[x, np.zeros_like(x)]
    B = A + [0.0, 0.5]
    area, geom = fp.swept_area(A, B)
    assert area == pytest.approx(0.5, rel=1e-12)
    assert geom.bounds == pytest.approx((0.0, 0.0, 1.0, 0.5))


def test_segment_moving_along_itself_and_standing_still_sweeps_nothing():
    x = np.linspace(0.0, 1.0, 11)
    A = np.c_[x, np.zeros_like(x)]
    assert fp.swept_area(A, A + [0.2, 0.0])[0] == pytest.approx(0.0, abs=1e-15)
    S = np.zeros((5, 2))
    E = np.tile([0.3, 0.1], (5, 1))
    assert fp.swept_area(S, E)[0] == pytest.approx(0.0, abs=1e-15)


def test_rotating_segment_sweeps_a_sector_and_overlaps_count_once():
    th = np.linspace(0.0, math.pi / 2, 201)
    S = np.zeros((th.size, 2))
    E = 0.4 * np.c_[np.cos(th), np.sin(th)]
    area, _ = fp.swept_area(S, E)
    assert area == pytest.approx(0.25 * math.pi * 0.4**2, rel=1e-4)  # quarter disc
    back = np.concatenate([th, th[::-1], th])  # back and forth: the same sector
    area2, _ = fp.swept_area(np.zeros((back.size, 2)), 0.4 * np.c_[np.cos(back), np.sin(back)])
    assert area2 == pytest.approx(area, rel=1e-9)


def test_thick_static_segment_is_a_stadium():
    r, L = 0.05, 0.3
    A = np.zeros((3, 2))
    B = np.tile([L, 0.0], (3, 1))
    area, _ = fp.swept_area(A, B, radius=r)
    assert area == pytest.approx(2 * r * L + math.pi * r * r, rel=2e-3)  # polygonal circle caps


def test_footprint_areas_of_a_hand_made_arm():
    # Shoulder on the axis, the elbow sweeping a quarter circle of radius 0.2, the rest fixed in place
    # relative to the elbow: elbow area = quarter disc; total >= elbow area (thickened links).
    th = np.linspace(0.0, math.pi / 2, 101)
    E = np.c_[0.2 * np.cos(th), 0.2 * np.sin(th), np.full_like(th, 0.7)]
    S = np.tile([0.0, 0.0, 0.31], (th.size, 1))
    Wr = E + [0.2, 0.0, -0.3]
    F = Wr + [0.0, 0.0, -0.08]
    T = F + [0.1, 0.0, -0.5]
    P = np.stack([S, E, Wr, F, T], axis=1)
    a = fp.footprint_areas(P, link_radius=0.0, tool_radius=0.0, min_step=0.0)
    assert a["elbow_fan_m2"] == pytest.approx(0.25 * math.pi * 0.04, rel=1e-3)
    # the hull of the elbow's track: the quarter disc minus the triangle under its chord
    assert a["elbow_m2"] == pytest.approx(0.25 * math.pi * 0.04 - 0.5 * 0.04, rel=1e-3)
    b = fp.footprint_areas(P, link_radius=0.05, tool_radius=0.005)
    assert b["total_m2"] > b["elbow_fan_m2"] > b["elbow_m2"] > 0
    assert b["elbow_fan_m2"] == pytest.approx(a["elbow_fan_m2"], rel=2e-3)  # thinning keeps the sweep
    # the elbow's disc along its track: a quarter annulus of width 2r plus two half-disc caps
    r, R = 0.05, 0.2
    assert b["elbow_disc_m2"] == pytest.approx(0.25 * math.pi * ((R + r) ** 2 - (R - r) ** 2) + math.pi * r * r,
                                               rel=2e-3)
    assert math.isnan(fp.footprint_areas(P, total=False)["total_m2"])
    with pytest.raises(ValueError):
        fp.footprint_areas(P[:, :4])


def test_thin_samples_keeps_ends_and_moving_samples():
    P = np.zeros((10, 2, 3))
    P[5:, 1, 0] = 0.01
    idx = fp.thin_samples(P, 1e-3)
    assert idx[0] == 0 and idx[-1] == 9 and 5 in idx and len(idx) == 3


# --- statistics ---------------------------------------------------------------------------------


def test_enhancement_is_the_papers_formula():
    assert st.enhancement(13.0, 21.0) == pytest.approx(61.538, abs=1e-3)
    assert st.enhancement(6.9, 19.0) == pytest.approx(175.362, abs=1e-3)
    # The paper's 61.1 % and 175.7 % are within the rounding of its one-decimal means ...
    for (w, wo), paper in (((13.0, 21.0), 61.1), ((6.9, 19.0), 175.7)):
        lo = st.enhancement(w + 0.05, wo - 0.05)
        hi = st.enhancement(w - 0.05, wo + 0.05)
        assert lo <= paper <= hi
    # ... and not of the other normalisation, (without - with) / without.
    assert 100 * (21.0 - 13.0) / 21.0 == pytest.approx(38.1, abs=0.1)


def test_group_stats_against_scipy():
    from scipy import stats

    rng = np.random.default_rng(1)
    a = rng.normal(13.0, 5.0, 6)
    b = rng.normal(21.0, 4.0, 6)
    g = st.group_stats(a, b, paired=True)
    assert g["with_mean"] == pytest.approx(a.mean())
    assert g["without_sem"] == pytest.approx(b.std(ddof=1) / math.sqrt(6))
    assert g["p"] == g["p_student"] == pytest.approx(stats.ttest_ind(a, b).pvalue)
    assert g["p_welch"] == pytest.approx(stats.ttest_ind(a, b, equal_var=False).pvalue)
    assert g["p_mannwhitney"] == pytest.approx(st.mannwhitney_exact_p(int(g["U"]), 6, 6))
    assert g["p_paired"] == pytest.approx(stats.ttest_rel(a, b).pvalue)
    assert g["enhancement_pct"] == pytest.approx(100 * (b.mean() - a.mean()) / a.mean())
    same = st.group_stats([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert same["p"] == pytest.approx(1.0) and same["enhancement_pct"] == 0.0
    with pytest.raises(ValueError):
        st.group_stats([1.0], [1.0, 2.0])


def test_exact_mann_whitney_p_values():
    # n = 6 + 6 without ties: 924 rank arrangements; U = 0 is the 2 most extreme of them.
    assert st.mannwhitney_exact_p(0, 6, 6) == pytest.approx(2 / 924)
    assert st.mannwhitney_exact_p(18, 6, 6) == pytest.approx(1.0)
    assert st.mannwhitney_exact_p(6, 6, 6) == pytest.approx(0.0649, abs=5e-5)
    with pytest.raises(ValueError):
        st.mannwhitney_exact_p(37, 6, 6)


def test_the_papers_table_one_gives_its_p_values_with_the_tests_that_fit():
    r = st.paper_p_values()
    # distance from the path: p = 0.065 is the exact Mann-Whitney U at U = 6, not a t-test (0.26)
    assert r["path"]["fits"] == ["mannwhitney"] and r["path"]["mannwhitney_U"] == 6
    assert round(r["path"]["mannwhitney"], 3) == 0.065
    assert r["path"]["student"] == pytest.approx(0.259, abs=1e-3)
    # distance from the surface: p = 0.019 is Welch's t (0.0185), not Student's (0.0097)
    assert r["surface"]["fits"] == ["welch"]
    assert r["surface"]["welch"] == pytest.approx(0.0185, abs=1e-4)
    assert r["surface"]["student"] == pytest.approx(0.0097, abs=1e-4)


def test_power_analysis_of_known_populations():
    rng = np.random.default_rng(3)
    far = st.power_analysis(rng.normal(0.0, 1.0, 200), rng.normal(3.0, 1.0, 200), replicates=400, n_max=12)
    assert far["power"]["student"] > 0.95 and far["n_for_target"]["welch"] <= 6
    same = rng.normal(0.0, 1.0, 200)
    null = st.power_analysis(same, same, replicates=1000, n_max=8)
    assert null["power"]["student"] == pytest.approx(0.05, abs=0.025)  # the test's size
    assert null["n_for_target"]["student"] is None
    # a medium effect (d = 1): about 35 % at 6 + 6 and 17 subjects a group for 80 % (t-test)
    mid = st.power_analysis(rng.normal(0.0, 1.0, 4000), rng.normal(1.0, 1.0, 4000), replicates=2000, n_max=25)
    assert mid["power"]["student"] == pytest.approx(0.35, abs=0.05)
    assert 15 <= mid["n_for_target"]["student"] <= 19
    with pytest.raises(ValueError):
        st.power_analysis([1.0], [1.0, 2.0])


def test_power_analysis_of_a_small_pool_is_computed_without_precision_loss():
    # A plain bootstrap from 4 subjects often repeats one value in a whole group (zero variance:
    # scipy's "catastrophic cancellation"); the smoothed bootstrap never does and keeps the pool's
    # mean and variance.
    import warnings

    pool = np.array([11.0, 13.5, 14.0, 19.0])
    draws = st.smoothed_bootstrap(pool, (200_000,), np.random.default_rng(0))
    assert draws.mean() == pytest.approx(pool.mean(), abs=0.05)
    assert draws.var() == pytest.approx(pool.var(), rel=0.03)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = st.power_analysis(pool, pool + 6.0, replicates=200, n_max=5)
        same = st.group_stats([66.0, 66.0, 66.0], [66.0, 66.0, 66.0])  # runs cut short: no test
    assert 0.0 < r["power"]["welch"] <= 1.0
    assert all(math.isnan(same[k]) for k in ("p_student", "p_welch", "p_mannwhitney"))


def test_study_json_carries_the_three_p_values_and_the_power(capsys):
    from vf_drake import cli

    assert cli.main(["study", "--fast", "--subjects", "4", "--duration", "3", "--design", "between",
                     "--workers", "1", "--power-replicates", "50", "--json"]) == 0
    out = capsys.readouterr().out
    assert "Student's t, Welch's t, Mann-Whitney U (exact)" in out and "ttest_ind" not in out

    def no_nan(token):
        raise AssertionError(f"{token} in the JSON")

    res = json.loads(out.strip().splitlines()[-1], parse_constant=no_nan)
    for k in ("path", "surface"):
        g = res["between"][k]
        assert all(0.0 <= g[f"p_{t}"] <= 1.0 for t in st.TESTS)
        assert set(res["power"][k]["power"]) == set(st.TESTS) and set(res["power"][k]["n_for_target"]) == set(st.TESTS)
    assert res["paper_tests"]["path"]["fits"] == ["mannwhitney"]
    assert res["inputs"]["given"]["task_time_s"] == 66.0


def test_bench_ik_small_run(capsys):
    from vf_drake import cli

    assert cli.main(["bench", "ik", "--paths", "1", "--ticks", "20", "--slow-poses", "3", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["ticks"] == 19 and res["slow_ticks"] == 3
    assert cli.main(["bench", "ik", "--ticks", "2"]) == 2
    assert "--ticks must be an integer >= 3" in capsys.readouterr().err


def test_task_time_on_a_straight_path():
    path = np.c_[np.linspace(0, 0.1, 11), np.zeros(11), np.zeros(11)]
    t = np.linspace(0, 12, 1201)
    x = np.clip((t - 2.0) / 8.0, 0, 1) * 0.1  # starts at 2 s, reaches the end at 10 s
    tip = np.c_[x, np.full_like(x, 0.01), np.zeros_like(x)]
    assert st.task_time(t, tip, path, 2.0) == pytest.approx(0.99 * 8.0, abs=0.11)


# --- small end-to-end runs ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def scenario():
    from vf_drake.scenario import load_scenario

    return load_scenario("default")


def test_fast_run_feedback_pulls_the_tip_to_the_surface(scenario):
    w = st.run_metrics(st.run_fast(scenario, seed=2, vf=True, duration=15.0))
    wo = st.run_metrics(st.run_fast(scenario, seed=2, vf=False, duration=15.0))
    assert wo["max_force_N"] == 0.0
    assert 0 < w["max_force_N"] <= scenario.virtual_fixture.f_max + 1e-9
    assert w["distance_to_surface_mm"] < wo["distance_to_surface_mm"]


def test_small_study_reports_both_designs(scenario):
    res = st.study(scenario, subjects=4, seed=0, duration=6.0, mode="fast", design="both", workers=1,
                   power_replicates=50)
    assert len(res["runs"]) == 8 and len(res["vf_group"]) == 2
    # each group's figures from the runs themselves (numpy means, scipy's Welch test)
    from scipy import stats as scipy_stats

    runs = {(r["subject"], r["vf"]): r for r in res["runs"]}
    groups = {"between": ([(i, True) for i in res["vf_group"]],
                          [(i, False) for i in range(4) if i not in res["vf_group"]]),
              "within": ([(i, True) for i in range(4)], [(i, False) for i in range(4)])}
    for d, (with_keys, without_keys) in groups.items():
        for k, field in (("path", "distance_to_path_mm"), ("surface", "distance_to_surface_mm")):
            a = np.array([runs[key][field] for key in with_keys])
            b = np.array([runs[key][field] for key in without_keys])
            g = res[d][k]
            assert g["with_mean"] == pytest.approx(a.mean(), rel=1e-12)
            assert g["without_mean"] == pytest.approx(b.mean(), rel=1e-12)
            assert g["p_welch"] == pytest.approx(scipy_stats.ttest_ind(a, b, equal_var=False).pvalue, rel=1e-9)
    assert "p_paired" in res["within"]["surface"]
    assert res["example"] is not None
    assert res["power"]["pool"] == "within" and res["power"]["path"]["pool_with"] == 4
    assert 0.0 <= res["power"]["path"]["power"]["mannwhitney"] <= 1.0
    assert "task_time_s" in res["inputs"]["given"] and "depth_bias" in res["inputs"]["calibrated"]
    text = st.format_table(res)
    assert "Enhancement" in text and "175.7" in text and "Welch" in text and "Mann-Whitney" in text
    with pytest.raises(ValueError):
        st.study(scenario, subjects=2, mode="fast")
    with pytest.raises(ValueError):
        st.study(scenario, mode="slow")


def test_footprint_on_a_short_path(scenario):
    from vf_drake.task import target_path

    c = target_path(scenario)[0]
    th = np.linspace(0.0, 2 * math.pi, 500)
    tip = c + 0.01 * np.c_[np.cos(th), np.sin(th), np.zeros_like(th)]
    res = fp.footprint(scenario, tip)
    assert set(res["methods"]) == set(fp.METHODS)
    assert res["eq1"] == "paper" and res["psi"] == 0.0 and res["min_tilt_deg"] > fp.MIN_TILT_DEG
    assert res["elbow_target_m"] == pytest.approx(scenario.ik.attractor)
    assert "clamping" in res["pseudo_inverse_limits"] and "hull" in res["elbow_region"]
    for m, r in res["methods"].items():
        assert r["completed"], m
        assert r["ok_rate"] == 1.0 and r["joint_limit_violations"] == 0 and r["velocity_violations"] == 0, m
        assert r["tip_error_max_mm"] < 0.5, m
        assert 0 < r["elbow_cm2"] < r["total_cm2"] and 0 < r["elbow_fan_cm2"] < r["total_cm2"]
    assert res["methods"]["min_space"]["elbow_pct"] == 0.0
    # The paper's claim (min_space has the smallest elbow area) is reported, not asserted: the
    # sensitivity study counts where it holds.
    done = {m: r["elbow_cm2"] for m, r in res["methods"].items() if r["completed"]}
    assert res["min_space_smallest_elbow"] == ("min_space" in done and done["min_space"] == min(done.values()))
    assert 500 < res["methods"]["min_space"]["total_cm2"] < 3000
    assert "pseudo-inverse" in fp.format_table(res) and "completed" in fp.format_table(res)
    # The poses of eq (1) as written: the instrument axis through the trocar, the roll psi about it
    # from R_a(alpha) taking z0 to z7.
    poses, form, _ = fp.tip_poses(make_trocar(scenario), tip[:3], psi=0.3, eq1="paper")
    z7 = (tip[0] - np.asarray(scenario.trocar.p_BC)) / np.linalg.norm(tip[0] - np.asarray(scenario.trocar.p_BC))
    from vf_drake.trocar import rot_z, rotation_between

    assert poses[0][:3, :3] == pytest.approx(rotation_between([0, 0, 1], z7) @ rot_z(0.3), abs=1e-12)
    below = np.asarray(scenario.trocar.p_BC) + [0.0, 0.0, -0.1]  # straight down: eq (1) undefined
    assert fp.tip_poses(make_trocar(scenario), below[None], eq1="auto")[1] == "reference_axis"
    with pytest.raises(ValueError, match="vertical"):
        fp.tip_poses(make_trocar(scenario), below[None], eq1="paper")
    # A motionless tip: no elbow area for the arm-angle resolvers.
    still = fp.footprint(scenario, np.tile(c, (20, 1)))
    assert still["methods"]["joint_velocity"]["elbow_cm2"] == pytest.approx(0.0, abs=1e-6)


def test_limited_pseudo_inverse_keeps_the_joint_limits(scenario):
    # Start joint 7 at 1 degree from its limit and ask for a roll that drives it across: the plain
    # damped step crosses the limit, the baseline holds it and keeps the tip on the pose.
    from vf_drake.kinematics import LwrKinematics
    from vf_drake.redundancy import PseudoInverseIK
    from vf_drake.trocar import rot_z

    kin = LwrKinematics()
    q0 = np.array([0.2, 0.5, -0.1, 1.3, 0.1, -0.9, kin.q_max[6] - math.radians(1.0)])
    X0 = kin.forward(q0)
    poses = np.array([X0 @ np.block([[rot_z(a), np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])
                      for a in np.linspace(0.0, 0.3, 100)])
    plain = PseudoInverseIK(kin, dt=0.004).run(q0, poses)
    assert plain[:, 6].max() > kin.q_max[6]
    Q = fp.limited_pseudo_inverse(kin, q0, poses, dt=0.004)
    assert np.all(Q <= kin.q_max) and np.all(Q >= kin.q_min)
    assert np.abs(np.diff(np.vstack([q0, Q]), axis=0)).max(axis=0) == pytest.approx(
        np.minimum(np.abs(np.diff(np.vstack([q0, Q]), axis=0)).max(axis=0), kin.qd_max * 0.004))
    tip_err = np.linalg.norm(kin.forward_batch(Q)[:, :3, 3] - poses[:, :3, 3], axis=1)
    assert tip_err.max() < 1e-3
    check, _ = fp.execution_check(kin, plain, None, poses[:, :3, 3], [0, 0, 0], q0, 0.004)
    assert check["joint_limit_violations"] > 0 and not check["completed"]


def test_footprint_sweep_at_a_small_size(scenario, tmp_path):
    res = fp.sweep(scenario, subjects=2, duration=3.0, source="surgeon", elbow_x=(0.0,), elbow_dz=(0.0,), eps_theta=(0.1,),
                   eta_deg=(30.0,), branches=((6,),))
    factors = [r["factor"] for r in res["cases"]]
    assert factors[0] == "default" and {"elbow_target", "eps_theta", "subject"} <= set(factors)
    s = res["summary"]
    assert s["cases"] == len(res["cases"]) == len(factors)
    assert s["holds"] == sum(r["min_space_smallest"] for r in res["cases"])
    assert s["holds_disc"] == sum(fp.smallest_is_min_space(r["methods"], "elbow_disc_cm2") for r in res["cases"])
    assert len(s["fails"]) == s["cases"] - s["holds"]
    on_axis = next(r for r in res["cases"] if r["factor"] == "elbow_target")
    assert on_axis["elbow_target_m"][:2] == [0.0, 0.0]
    text = fp.format_sweep(res)
    assert f"smallest elbow area in {s['holds']} of {s['cases']} cases" in text
    # a case that cannot run (here the -q6 branch has no configuration within the limits) is listed
    # with its reason, never dropped silently
    assert res["skipped"] and all(k["reason"] for k in res["skipped"])
    for k in res["skipped"]:
        assert f"skipped: {k['reason']}" in text
    assert f"{len(res['skipped'])} case(s) skipped" in text
    assert fp.plot_sweep(res, str(tmp_path)).endswith(".png")


@pytest.mark.slow
def test_diagram_mode_study_runs_on_the_real_diagram(scenario):
    # The real teleoperation diagram with the simulated surgeon, a few seconds per run.
    res = st.study(scenario, subjects=4, seed=1, duration=4.0, mode="diagram", design="between", workers=1)
    assert len(res["runs"]) == 4
    for r in res["runs"]:
        assert np.isfinite(r["distance_to_path_mm"]) and np.isfinite(r["distance_to_surface_mm"])
        assert "ik_failures" in r


def test_study_whose_runs_failed_says_why(monkeypatch, scenario):
    from vf_drake.experiments.runs import failed_row

    monkeypatch.setattr(st, "run_many", lambda specs, **kw: [failed_row(s, "RuntimeError: boom") for s in specs])
    with pytest.raises(ValueError, match=r"4 of 4 runs failed, the first .*RuntimeError: boom"):
        st.study(scenario, subjects=4, mode="fast", design="between", power_replicates=0)
