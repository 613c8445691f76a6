"""Meshcat drawing of the virtual-fixture scene, with no browser connected."""

import msgpack
import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from meshcat_messages import html_animation
from meshcat_messages import transform as _transform
from meshcat_messages import visible as _visible
from vf_drake import visualization as vis
from vf_drake.kinematics import LwrKinematics
from vf_drake.station import StationConfig

Q0 = np.array(StationConfig().q0)


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


@pytest.fixture(autouse=True)
def clean(meshcat):
    meshcat.Delete()
    yield


def _animated_paths(meshcat, paths) -> dict:
    """How many keyframes each path has in the published animation (read from StaticHtml)."""
    animation = html_animation(meshcat.StaticHtml())
    return {p: sum(len(times) for times, _ in animation.get(p, {}).values()) for p in paths}


def _patch(n=6):
    s = np.linspace(-0.05, 0.05, n)
    x, y = np.meshgrid(s, s)
    v = np.column_stack([0.575 + x.ravel(), y.ravel(), 0.28 + 0.01 * np.cos(10 * x.ravel())])
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            faces += [[a, a + 1, a + n], [a + 1, a + n + 1, a + n]]
    return v, np.array(faces)


def test_draw_static_things(meshcat):
    v, f = _patch()
    path = v[::5]
    vis.draw_scene(meshcat, X_WB=RigidTransform([0.1, 0, 0]), surface=(v, f), control_points=v[::3],
                   path=path, trocar=[0.5, 0.0, 0.4])
    for name in ("surface", "control_points", "path", "trocar"):
        assert meshcat.HasPath(vis.PATHS[name]), name
    assert meshcat.HasPath(f"{vis.PATHS['control_points']}/0")
    assert np.allclose(_transform(meshcat, vis.ROOT)[:3, 3], [0.1, 0, 0])
    assert np.allclose(_transform(meshcat, vis.PATHS["trocar"])[:3, 3], [0.5, 0.0, 0.4])


def test_draw_scene_takes_a_surface_object(meshcat):
    class FakeSurface:
        def mesh(self):
            return _patch()

    vis.draw_scene(meshcat, surface=FakeSurface())
    assert meshcat.HasPath(vis.PATHS["surface"])


def test_force_arrow_scaled_and_hidden(meshcat):
    vis.create_force_arrow(meshcat)
    assert not _visible(meshcat, vis.PATHS["force"])
    vis.set_force_arrow(meshcat, [0.5, 0, 0.3], [0.0, 0.0, 2.0], scale=0.02)
    assert _visible(meshcat, vis.PATHS["force"])
    X = _transform(meshcat, vis.PATHS["force"])
    assert np.allclose(X[:3, 3], [0.5, 0, 0.3]) and np.allclose(X[:3, 2], [0, 0, 1])
    head = _transform(meshcat, f"{vis.PATHS['force']}/head")
    assert np.allclose(head[:3, 3], [0, 0, 0.04])  # 2 N * 0.02 m/N
    vis.set_force_arrow(meshcat, [0.5, 0, 0.3], [1.0, -2.0, 0.5])
    assert np.allclose(_transform(meshcat, vis.PATHS["force"])[:3, 2],
                       np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5]))
    vis.set_force_arrow(meshcat, [0.5, 0, 0.3], [0.0, 0.0, 1e-6])
    assert not _visible(meshcat, vis.PATHS["force"])


def test_elbow_circle(meshcat):
    kin = LwrKinematics()
    c = kin.elbow_circle(kin.forward(Q0))
    vis.create_elbow_circle(meshcat)
    vis.set_elbow_circle(meshcat, c.center, c.x_c, c.y_c, c.z_c, c.radius, kin.points(Q0).elbow)
    assert meshcat.HasPath(vis.PATHS["elbow_circle"]) and meshcat.HasPath(vis.PATHS["elbow"])
    X = _transform(meshcat, vis.PATHS["elbow_circle"])
    assert np.allclose(X[:3, 3], c.center) and np.allclose(X[:3, 2], c.z_c)
    assert np.allclose(_transform(meshcat, vis.PATHS["elbow"])[:3, 3], kin.points(Q0).elbow)


@pytest.mark.parametrize("call", [
    lambda m: vis.draw_surface(m, np.zeros((3, 2)), [[0, 1, 2]]),
    lambda m: vis.draw_surface(m, np.zeros((3, 3)), [[0, 1, 3]]),
    lambda m: vis.draw_path(m, [[0, 0, np.nan], [1, 1, 1]]),
    lambda m: vis.draw_trocar(m, [0, 0]),
    lambda m: vis.set_force_arrow(m, [0, 0, 0], [np.inf, 0, 0]),
    lambda m: vis.set_elbow_circle(m, [0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 0, 1], 0.1, [0, 0, 0]),
])
def test_invalid_input_raises(meshcat, call):
    with pytest.raises(ValueError):
        call(meshcat)


def _visualizer_diagram(meshcat, tip, closest, force, q, publish_period=1 / 30):
    builder = DiagramBuilder()
    viz = builder.AddSystem(vis.VfVisualizer(meshcat, LwrKinematics(),
                                             publish_period=publish_period))
    for port, value in ((viz.tip_position_input, tip), (viz.closest_point_input, closest),
                        (viz.force_input, force), (viz.q_input, q)):
        if value is not None:
            builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(), port)
    return builder.Build(), viz


def test_vf_visualizer_draws_and_records(meshcat):
    kin = LwrKinematics()
    tip = kin.forward(Q0)[:3, 3]
    closest = tip - [0, 0, 0.05]
    diagram, _ = _visualizer_diagram(meshcat, tip, closest, [0, 0, 3.0], Q0)
    simulator = Simulator(diagram)
    meshcat.StartRecording(frames_per_second=30.0)
    simulator.AdvanceTo(0.2)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    for name in ("tip", "closest_point", "force", "elbow_circle", "elbow"):
        assert meshcat.HasPath(vis.PATHS[name]), name
    assert np.allclose(_transform(meshcat, vis.PATHS["tip"])[:3, 3], tip)
    assert np.allclose(_transform(meshcat, vis.PATHS["closest_point"])[:3, 3], closest)
    assert _visible(meshcat, vis.PATHS["force"])
    assert np.allclose(_transform(meshcat, vis.PATHS["elbow"])[:3, 3], kin.points(Q0).elbow)
    animation = meshcat.get_mutable_recording()
    assert animation.frame(0.2) == 6
    recorded = _animated_paths(meshcat, [vis.PATHS[n] for n in ("tip", "force", "elbow_circle")])
    assert all(recorded.values()), recorded
    meshcat.DeleteRecording()


def test_vf_visualizer_with_unconnected_inputs(meshcat):
    diagram, _ = _visualizer_diagram(meshcat, [0.5, 0, 0.3], None, None, None)
    Simulator(diagram).AdvanceTo(0.1)
    assert meshcat.HasPath(vis.PATHS["tip"])


def test_vf_visualizer_rejects_bad_period(meshcat):
    with pytest.raises(ValueError):
        vis.VfVisualizer(meshcat, publish_period=0.0)


def _camera_position(meshcat) -> np.ndarray:
    """The camera position last set, back in Drake's z-up world (Meshcat stores three.js y-up)."""
    x, y, z = msgpack.unpackb(meshcat._GetPackedProperty("/Cameras/default/rotated/<object>",
                                                         "position"))["value"]
    return np.array([x, -z, y])


def test_live_view_camera_and_its_buttons(meshcat):
    """The camera starts on the work; a click on a camera button (as the browser sends it)
    switches the view at the next poll."""
    X_WB = RigidTransform([0.1, 0.0, 0.0])
    view = vis.LiveView(meshcat, X_WB, [0.5, 0.0, 0.4], [0.6, 0.0, 0.288])
    work, _ = vis.camera_pose("work", X_WB, [0.5, 0.0, 0.4], [0.6, 0.0, 0.288])
    scene, _ = vis.camera_pose("scene", X_WB, [0.5, 0.0, 0.4], [0.6, 0.0, 0.288])
    assert view.view == "work" and np.allclose(_camera_position(meshcat), work)
    assert not _visible(meshcat, "/Grid")

    def click(view_name):
        label = vis.CAMERA_BUTTONS[view_name][0]
        meshcat._InjectWebsocketMessage(msgpack.packb({"type": "button", "name": label}))
        meshcat.Flush()

    click("scene")
    view.poll()
    assert view.view == "scene" and np.allclose(_camera_position(meshcat), scene)
    view.poll()  # no new click: no change
    click("work")
    view.poll()
    assert view.view == "work" and np.allclose(_camera_position(meshcat), work)
    with pytest.raises(ValueError):
        view.set_camera("side")
    meshcat.DeleteAddedControls()
