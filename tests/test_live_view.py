"""The run in the browser: Meshcat follows `vf-drake simulate` live, records it, writes the HTML
replay, waits for the browser only from a terminal, and (with chromium) the page shows the arm."""

import os
import pty
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform

from meshcat_messages import html_animation, html_commands, transform
from vf_drake import cli, models
from vf_drake import visualization as vis
from vf_drake.apps.simulate import simulate
from vf_drake.scenario import load_scenario

ARM_BODIES = [f"lwr_link_{i}" for i in range(1, 8)]
INSTANTS = (0.5, 1.0)  # on the frames of both visualizers (64 Hz and 30 Hz)


def _paths():
    """Meshcat path -> (model instance, body) of the moving bodies MeshcatVisualizer draws."""
    out = {f"/drake/illustration/{models.LWR_MODEL}/{b}": (models.LWR_MODEL, b) for b in ARM_BODIES}
    out[f"/drake/illustration/{models.INSTRUMENT_MODEL}/{models.INSTRUMENT_LINK}"] = (
        models.INSTRUMENT_MODEL, models.INSTRUMENT_LINK)
    return out


def _plant_poses(td, root_context) -> dict:
    plant = td["station"].GetSubsystemByName("plant")
    context = plant.GetMyContextFromRoot(root_context)
    return {path: plant.EvalBodyPoseInWorld(
        context, plant.GetBodyByName(body, plant.GetModelInstanceByName(model))).GetAsMatrix4()
        for path, (model, body) in _paths().items()}


def test_meshcat_follows_the_plant_during_the_run():
    """At two instants of a run, the transforms Meshcat holds (what a browser gets) are the
    plant's body poses, the measured tip, its closest point and the elbow of the measured joints;
    they differ between the instants."""
    meshcat = Meshcat()
    seen = []

    def at_segment(td, root_context):
        t = root_context.get_time()
        if not any(abs(t - s) < 1e-9 for s in INSTANTS):
            return
        viz = td["vf_visualizer"]
        viz_context = viz.GetMyContextFromRoot(root_context)
        q = viz.q_input.Eval(viz_context)  # lwr.position_measured
        shown = {path: transform(meshcat, path) for path in _paths()}
        for name in ("tip", "closest_point", "elbow"):
            shown[name] = transform(meshcat, vis.PATHS[name])[:3, 3]
        plant = _plant_poses(td, root_context)
        plant["tip"] = viz.tip_position_input.Eval(viz_context)  # the measured tip, 1 kHz
        plant["closest_point"] = viz.closest_point_input.Eval(viz_context)
        plant["elbow"] = td.kinematics.points(q).elbow
        seen.append((t, shown, plant))

    result = simulate(load_scenario("default"), duration=INSTANTS[-1], meshcat=meshcat,
                      on_segment=at_segment)
    assert [t for t, _, _ in seen] == list(INSTANTS)
    for t, shown, plant in seen:
        for path in plant:
            np.testing.assert_allclose(shown[path], plant[path], atol=1e-9, err_msg=f"{path} at {t}")
    (_, first, _), (_, second, _) = seen
    for path in list(_paths())[1:] + ["tip", "closest_point", "elbow"]:
        assert np.max(np.abs(first[path] - second[path])) > 1e-5, path
    assert result.view.view == "work"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """`vf-drake simulate --log --html` and `vf-drake replay --html` of that log (in-process,
    standard input not a terminal: neither waits)."""
    folder = tmp_path_factory.mktemp("live")
    log, html, replay_html = folder / "run.npz", folder / "run.html", folder / "replay.html"
    assert cli.main(["simulate", "--duration", "0.4", "--log", str(log), "--html", str(html)]) == 0
    assert cli.main(["replay", str(log), "--html", str(replay_html), "--fps", "20"]) == 0
    return log, html, replay_html


# frames in 0.4 s: simulate records MeshcatVisualizer at 64 Hz and VfVisualizer at 30 Hz, replay
# everything at --fps 20
@pytest.mark.parametrize("which, link_frames, vf_frames", [(1, 25, 12), (2, 8, 8)])
def test_html_file_holds_the_animation(recorded, which, link_frames, vf_frames):
    html = recorded[which].read_text()
    assert html.startswith("<!DOCTYPE html>") or "<html" in html[:200]
    commands = html_commands(html)
    objects = {c["path"] for c in commands if c["type"] == "set_object"}
    assert any(p.startswith(vis.PATHS["surface"]) for p in objects)  # the tissue
    animation = html_animation(html)
    for path in list(_paths()) + [vis.PATHS["tip"], vis.PATHS["elbow"]]:
        times, positions = animation[path][".position"]
        assert len(times) >= (vf_frames if path.startswith(vis.ROOT) else link_frames), path
        assert times[-1] == pytest.approx(0.4, abs=0.06), path
    times, positions = animation[f"/drake/illustration/{models.LWR_MODEL}/lwr_link_4"][".position"]
    assert np.ptp(np.array(positions), axis=0).max() > 1e-4  # the arm moves in the recording
    # the camera on the work
    target = [c["value"] for c in commands if c["type"] == "set_target"]
    assert target, "no camera target"


def test_html_file_must_be_html(capsys):
    assert cli.main(["simulate", "--no-meshcat", "--duration", "0.1", "--html", "x.html"]) == 2
    assert cli.main(["simulate", "--duration", "0.1", "--html", "x.png"]) == 2
    assert "--html" in capsys.readouterr().err


def _vf_drake(args, *, tty: bool, stdin=None):
    """Start `vf-drake ARGS` in a subprocess; with tty, on a pseudo-terminal (stdin and stdout),
    as from a user's shell. Returns (process, read(): the output so far)."""
    command = [sys.executable, "-m", "vf_drake.cli", *args]
    # faulthandler: a SIGABRT makes the child print every thread's stack (a hang's diagnosis)
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONFAULTHANDLER="1")
    if not tty:
        p = subprocess.Popen(command, stdin=stdin if stdin is not None else subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
        return p, None
    master, slave = pty.openpty()
    p = subprocess.Popen(command, stdin=slave, stdout=slave, stderr=slave, env=env,
                         start_new_session=True)
    os.close(slave)
    chunks = []

    def read(until=None, timeout=0.0):
        end = time.monotonic() + timeout
        while True:
            ready, _, _ = select.select([master], [], [], max(0.0, min(0.2, end - time.monotonic())))
            if ready:
                try:
                    chunks.append(os.read(master, 65536).decode(errors="replace"))
                except OSError:  # the child closed the terminal
                    return "".join(chunks)
            text = "".join(chunks)
            if (until is not None and until in text) or time.monotonic() >= end:
                return text

    return p, read


def test_waits_for_the_browser_only_from_a_terminal(recorded):
    log = str(recorded[0])
    # from a terminal: the recording stays served until Ctrl-C
    p, read = _vf_drake(["replay", log], tty=True)
    try:
        out = read(until="press Ctrl-C to exit", timeout=120)
        assert "recording ready at http://" in out and "press Ctrl-C to exit" in out, out
        time.sleep(1.0)
        assert p.poll() is None, "exited instead of serving the recording"
        p.send_signal(signal.SIGINT)
        try:
            code = p.wait(timeout=30)
        except subprocess.TimeoutExpired:  # a hang after Ctrl-C: where every thread is
            p.send_signal(signal.SIGABRT)
            pytest.fail("vf-drake replay did not exit within 30 s of Ctrl-C; its stacks:\n"
                        + read(timeout=10.0)[-6000:])
        assert code == 0, read(timeout=1.0)[-3000:]
    finally:
        if p.poll() is None:
            p.kill()
    # --no-wait (simulate, on a terminal), --json (on a terminal), a pipe: exit at once
    for args, tty in ((["simulate", "--duration", "0.2", "--no-wait"], True),
                      (["replay", log, "--json"], True),
                      (["replay", log], False)):
        p, read = _vf_drake(args, tty=tty)
        try:
            assert p.wait(timeout=120) == 0, args
            out = read(timeout=0.5) if tty else p.stdout.read().decode()
            assert "not waiting" in out and "press Ctrl-C" not in out, (args, out)
        finally:
            if p.poll() is None:
                p.kill()


# --- the page itself, in headless chromium ---------------------------------------------------------


def _pixel(camera, target, p_W, size, fov_deg=75.0) -> np.ndarray:
    """Where Meshcat's perspective camera (vertical field of view 75 degrees, z up) at `camera`
    looking at `target` draws the world point p_W, in pixels (column, row)."""
    forward = (target - camera) / np.linalg.norm(target - camera)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    d = p_W - camera
    x, y, z = d @ right, d @ up, d @ forward
    f = 1.0 / np.tan(np.radians(fov_deg) / 2)
    w, h = size
    return np.array([(1 + f * x / z / (w / h)) * w / 2, (1 - f * y / z) * h / 2])


@pytest.mark.skipif(vis.find_chromium() is None,
                    reason="chromium is not installed (Debian: apt-get install -y chromium)")
def test_live_page_draws_the_arm_away_from_the_base(tmp_path):
    """Mid-run, the page `simulate` serves shows the arm's links where the plant has them: around
    the elbow the page differs from the same page with the arm hidden (the fixture drawings,
    which sit at the kinematic elbow too, hidden in both)."""
    from PIL import Image

    size = (640, 400)
    meshcat = Meshcat()
    shots = {}

    def at_segment(td, root_context):
        if shots or root_context.get_time() < 0.5 - 1e-9:
            return
        q = td["station"].GetOutputPort("lwr.position_measured").Eval(
            td["station"].GetMyContextFromRoot(root_context))
        c = td.constants
        camera, target = vis.camera_pose("work", RigidTransform(c["X_WB"]), c["trocar"],
                                         np.mean(c["control_points"], axis=0))
        X_WB = RigidTransform(c["X_WB"])
        points = td.kinematics.points(q)
        shots["elbow"] = _pixel(camera, target, X_WB.multiply(points.elbow), size)
        shots["base"] = _pixel(camera, target, X_WB.multiply(points.shoulder), size)
        meshcat.SetProperty(vis.ROOT, "visible", False)
        for name, arm_visible in (("arm", True), ("empty", False)):
            meshcat.SetProperty(f"/drake/illustration/{models.LWR_MODEL}", "visible", arm_visible)
            time.sleep(0.2)
            vis.capture_page(meshcat.web_url(), tmp_path / f"{name}.png", size)
            shots[name] = np.asarray(Image.open(tmp_path / f"{name}.png").convert("RGB"), float)
        meshcat.SetProperty(f"/drake/illustration/{models.LWR_MODEL}", "visible", True)

    simulate(load_scenario("default"), duration=0.6, meshcat=meshcat, on_segment=at_segment)
    u, v = np.round(shots["elbow"]).astype(int)
    assert 20 <= u < size[0] - 20 and 20 <= v < size[1] - 20, "the elbow is out of the picture"
    assert np.linalg.norm(shots["elbow"] - shots["base"]) > 60  # away from the base, on screen
    window = np.s_[v - 12 : v + 13, u - 12 : u + 13]
    changed = np.abs(shots["arm"][window] - shots["empty"][window]).max(axis=-1) > 30
    assert changed.mean() > 0.5, f"only {changed.mean():.0%} of the elbow region shows the arm"
