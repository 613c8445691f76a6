"""Meshcat drawing of the virtual-fixture scene: surface, control points, path, trocar, tip,
closest point, force arrow (eq 9) and the elbow circle (eqs 2-3).

Everything is drawn under one Meshcat folder, `/vf`, whose transform is the robot base pose X_WB
(`set_base_pose`), so that every helper takes positions in the robot base frame B, the frame the
whole control core works in. One path per thing (the `PATHS` constants). Static things (surface,
control points, path, trocar) are drawn once with `SetObject`/`SetTriangleMesh`/`SetLine`; moving
things (tip, closest point, force, elbow circle) have their object created once and are then moved
with `SetTransform`/`SetProperty` only, which take a `time_in_recording`: `VfVisualizer` passes the
context time, like Drake's `MeshcatVisualizer`, so a `meshcat.StartRecording()` ...
`meshcat.PublishRecording()` session plays the fixtures back beside the robot.

The browser's side of a run (`LiveView`): the camera on the work (`camera_pose`) with buttons for
the scene-wide view, the recording made while the browser follows live, Drake's `StaticHtml()`
replay file, serving until Ctrl-C; `capture_page` takes a screenshot with headless chromium.

Units: m, N; `force_scale` is the arrow length per newton [m/N].
"""

from __future__ import annotations

import asyncio
import base64
import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, MeshcatCone, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem
from tornado.websocket import websocket_connect

ROOT = "/vf"
PATHS = {
    "surface": f"{ROOT}/surface",
    "control_points": f"{ROOT}/control_points",
    "path": f"{ROOT}/path",
    "trocar": f"{ROOT}/trocar",
    "tip": f"{ROOT}/tip",
    "closest_point": f"{ROOT}/closest_point",
    "force": f"{ROOT}/force",
    "elbow_circle": f"{ROOT}/elbow_circle",
    "elbow": f"{ROOT}/elbow",
}

COLORS = {
    "surface": Rgba(0.1, 0.45, 0.95, 0.7),
    "control_points": Rgba(0.05, 0.15, 0.35, 1.0),
    "path": Rgba(0.9, 0.05, 0.05, 1.0),
    "trocar": Rgba(1.0, 0.8, 0.0, 1.0),
    "tip": Rgba(0.1, 0.75, 0.2, 1.0),
    "closest_point": Rgba(0.6, 0.1, 0.8, 1.0),
    "force": Rgba(0.95, 0.45, 0.0, 1.0),
    "elbow_circle": Rgba(0.1, 0.7, 0.3, 1.0),
    "elbow": Rgba(0.1, 0.8, 0.3, 0.45),  # a halo around the elbow joint
}

FORCE_SCALE = 0.02  # [m/N]: the paper's F_m = 4 N draws as an 8 cm arrow
FORCE_HIDE_BELOW = 1e-3  # [N]
_ARROW_RADIUS = 0.0025
_HEAD_LENGTH = 0.015
_HEAD_RADIUS = 0.0065
_CIRCLE_SEGMENTS = 96


def _as_points(points, name: str) -> np.ndarray:
    """(N,3) float array of finite points, else ValueError."""
    p = np.asarray(points, dtype=float)
    if p.ndim == 1 and p.size == 3:
        p = p.reshape(1, 3)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {np.shape(points)}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} contains NaN or inf")
    return p


def _as_vector3(v, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite 3-vector, got {v!r}")
    return v


def _translation(p) -> RigidTransform:
    return RigidTransform(np.asarray(p, dtype=float))


def _rotation_z_to(direction: np.ndarray) -> RotationMatrix:
    """A rotation whose +z axis is `direction` (unit)."""
    return RotationMatrix.MakeFromOneVector(direction, 2)


# --- static things -----------------------------------------------------------------------------


def set_base_pose(meshcat: Meshcat, X_WB: RigidTransform) -> None:
    """Place the `/vf` folder at the robot base pose: all helpers then draw in frame B."""
    meshcat.SetTransform(ROOT, X_WB)


def draw_surface(meshcat: Meshcat, vertices, faces, *, path: str = PATHS["surface"],
                 rgba: Rgba = COLORS["surface"], wireframe: bool = False) -> None:
    """The reconstructed target surface, (V,3) vertices in B and (F,3) triangle indices."""
    v = _as_points(vertices, "vertices")
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or f.size == 0:
        raise ValueError(f"faces must have shape (F, 3), got {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError("faces index outside the vertices")
    meshcat.SetTriangleMesh(path, v.T, f.astype(np.int32).T, rgba, wireframe)


def draw_control_points(meshcat: Meshcat, points, *, path: str = PATHS["control_points"],
                        radius: float = 0.0025, rgba: Rgba = COLORS["control_points"]) -> None:
    """The surface control points as small spheres, `path/0`, `path/1`, ..."""
    p = _as_points(points, "control points")
    meshcat.Delete(path)
    for i, p_i in enumerate(p):
        draw_sphere(meshcat, f"{path}/{i}", p_i, radius, rgba)


def draw_path(meshcat: Meshcat, points, *, path: str = PATHS["path"], tube_radius: float = 0.0012,
              rgba: Rgba = COLORS["path"]) -> None:
    """The target path through (N,3) points in B, as a tube of `tube_radius` [m] (WebGL draws
    lines 1 px wide whatever their width), or as a polyline when tube_radius is 0."""
    p = _as_points(points, "path")
    if len(p) < 2:
        raise ValueError("path needs at least 2 points")
    if tube_radius > 0:
        vertices, faces = _tube(p, tube_radius)
        meshcat.SetTriangleMesh(path, vertices.T, faces.T, rgba)
    else:
        meshcat.SetLine(path, p.T, 2.0, rgba)


def _tube(p: np.ndarray, radius: float, sides: int = 8):
    """Vertices (N*sides, 3) and faces of a tube of the given radius around the polyline p."""
    tangent = np.gradient(p, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    reference = np.where(np.abs(tangent[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    n = np.cross(tangent, reference)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    b = np.cross(tangent, n)
    a = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    ring = np.cos(a)[None, :, None] * n[:, None, :] + np.sin(a)[None, :, None] * b[:, None, :]
    vertices = (p[:, None, :] + radius * ring).reshape(-1, 3)
    i, k = np.meshgrid(np.arange(len(p) - 1), np.arange(sides), indexing="ij")
    v00 = i * sides + k
    v01 = i * sides + (k + 1) % sides
    v10 = v00 + sides
    v11 = v01 + sides
    faces = np.concatenate([np.stack([v00, v10, v11], -1), np.stack([v00, v11, v01], -1)])
    return vertices, faces.reshape(-1, 3).astype(np.int32)


def draw_trocar(meshcat: Meshcat, p_BC, *, path: str = PATHS["trocar"], radius: float = 0.008,
                rgba: Rgba = COLORS["trocar"]) -> None:
    """The trocar (incision) point C."""
    draw_sphere(meshcat, path, _as_vector3(p_BC, "trocar"), radius, rgba)


def draw_sphere(meshcat: Meshcat, path: str, p, radius: float, rgba: Rgba) -> None:
    """A sphere object at `path`, placed at p (in the parent folder's frame)."""
    meshcat.SetObject(path, Sphere(radius), rgba)
    meshcat.SetTransform(path, _translation(p))


# --- moving things: created once, moved at a time -----------------------------------------------


def create_force_arrow(meshcat: Meshcat, *, path: str = PATHS["force"],
                       rgba: Rgba = COLORS["force"]) -> None:
    """The arrow objects: a unit-length shaft (scaled along z) and a fixed-size head."""
    meshcat.SetObject(f"{path}/shaft/body", Cylinder(_ARROW_RADIUS, 1.0), rgba)
    meshcat.SetObject(f"{path}/head", MeshcatCone(_HEAD_LENGTH, _HEAD_RADIUS, _HEAD_RADIUS), rgba)
    meshcat.SetProperty(path, "visible", False)


def set_force_arrow(meshcat: Meshcat, p_start, force, *, path: str = PATHS["force"],
                    scale: float = FORCE_SCALE, hide_below: float = FORCE_HIDE_BELOW,
                    time: float | None = None) -> None:
    """Point the arrow from p_start along `force` [N], length |force| * scale [m]; hidden when
    |force| < hide_below. `create_force_arrow` must have been called."""
    p = _as_vector3(p_start, "arrow start")
    f = _as_vector3(force, "force")
    magnitude = float(np.linalg.norm(f))
    if magnitude < hide_below:
        meshcat.SetProperty(path, "visible", False, time)
        return
    length = max(magnitude * scale, _HEAD_LENGTH + 1e-4)
    shaft = length - _HEAD_LENGTH
    meshcat.SetTransform(path, RigidTransform(_rotation_z_to(f / magnitude), p), time)
    meshcat.SetTransform(f"{path}/shaft", _translation([0, 0, shaft / 2]), time)
    meshcat.SetProperty(f"{path}/shaft/body", "scale", [1.0, 1.0, shaft], time)
    # the cone's apex is at its origin and it opens along +z: flip it so the apex is the arrow tip
    meshcat.SetTransform(f"{path}/head", RigidTransform(RotationMatrix.MakeXRotation(np.pi),
                                                        [0, 0, length]), time)
    meshcat.SetProperty(path, "visible", True, time)


def create_elbow_circle(meshcat: Meshcat, *, path: str = PATHS["elbow_circle"],
                        elbow_path: str = PATHS["elbow"], line_width: float = 3.0,
                        rgba: Rgba = COLORS["elbow_circle"],
                        elbow_rgba: Rgba = COLORS["elbow"], elbow_radius: float = 0.08) -> None:
    """A unit circle in the xy plane of `path/ring` (scaled to rho) and the chosen-elbow sphere."""
    s = np.linspace(0.0, 2.0 * np.pi, _CIRCLE_SEGMENTS + 1)
    ring = np.vstack([np.cos(s), np.sin(s), np.zeros_like(s)])
    meshcat.SetLine(f"{path}/ring", ring, line_width, rgba)
    meshcat.SetObject(elbow_path, Sphere(elbow_radius), elbow_rgba)


def set_elbow_circle(meshcat: Meshcat, center, x_c, y_c, z_c, radius: float, elbow, *,
                     path: str = PATHS["elbow_circle"], elbow_path: str = PATHS["elbow"],
                     time: float | None = None) -> None:
    """Eq (2): the circle of centre C, radius rho, plane (x_c, y_c) normal z_c, and the elbow E."""
    R = np.column_stack([_as_vector3(x_c, "x_c"), _as_vector3(y_c, "y_c"), _as_vector3(z_c, "z_c")])
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
        raise ValueError("x_c, y_c, z_c must be orthonormal")
    if not np.isfinite(radius) or radius < 0:
        raise ValueError(f"radius must be finite and >= 0, got {radius}")
    X = RigidTransform(RotationMatrix(R), _as_vector3(center, "center"))
    meshcat.SetTransform(path, X, time)
    r = max(float(radius), 1e-6)
    meshcat.SetProperty(f"{path}/ring", "scale", [r, r, r], time)
    meshcat.SetTransform(elbow_path, _translation(_as_vector3(elbow, "elbow")), time)


def create_marker(meshcat: Meshcat, name: str, radius: float = 0.005) -> None:
    """A sphere for a moving point: name is "tip" or "closest_point" (or any `PATHS` key)."""
    meshcat.SetObject(PATHS[name], Sphere(radius), COLORS.get(name, Rgba(0.5, 0.5, 0.5, 1)))


def set_marker(meshcat: Meshcat, name: str, p, time: float | None = None) -> None:
    meshcat.SetTransform(PATHS[name], _translation(_as_vector3(p, name)), time)


# --- scene in one call ---------------------------------------------------------------------------


def draw_scene(meshcat: Meshcat, *, X_WB: RigidTransform | None = None, surface=None,
               control_points=None, path=None, trocar=None) -> None:
    """Draw the static things that are given. `surface` is either an object with `.mesh()`
    (vf_drake.surface) or a (vertices, faces) pair; all positions are in B."""
    if X_WB is not None:
        set_base_pose(meshcat, X_WB)
    if surface is not None:
        vertices, faces = surface.mesh() if hasattr(surface, "mesh") else surface
        draw_surface(meshcat, vertices, faces)
    if control_points is not None:
        draw_control_points(meshcat, control_points)
    if path is not None:
        draw_path(meshcat, path)
    if trocar is not None:
        draw_trocar(meshcat, trocar)


class VfVisualizer(LeafSystem):
    """Publish-only system drawing the tip, closest point, force arrow and elbow circle.

    Inputs (all in the robot base frame B, each optional: an unconnected input is not drawn):
      tip_position (3) [m], closest_point (3) [m], force (3) [N, frame B, eq 9],
      q (7) [rad] (elbow circle and elbow via `kinematics.elbow_circle(kinematics.forward(q))` and
      `kinematics.points(q).elbow`).
    Draws at `publish_period` (default 30 Hz) and at initialisation, at the context time (so a
    Meshcat recording plays it back). Works with no browser connected.
    """

    def __init__(self, meshcat: Meshcat, kinematics=None, *, X_WB: RigidTransform | None = None,
                 publish_period: float = 1.0 / 30.0, force_scale: float = FORCE_SCALE):
        super().__init__()
        if not publish_period > 0:
            raise ValueError(f"publish_period must be > 0, got {publish_period}")
        self._meshcat = meshcat
        self._kin = kinematics
        self._X_WB = RigidTransform() if X_WB is None else X_WB
        self._force_scale = float(force_scale)
        self.tip_position_input = self.DeclareVectorInputPort("tip_position", 3)
        self.closest_point_input = self.DeclareVectorInputPort("closest_point", 3)
        self.force_input = self.DeclareVectorInputPort("force", 3)
        self.q_input = self.DeclareVectorInputPort("q", 7)
        self.DeclarePeriodicPublishEvent(publish_period, 0.0, self._draw)
        self.DeclareInitializationPublishEvent(self._draw)
        self.DeclareForcedPublishEvent(self._draw)
        self._create_objects()

    def _create_objects(self) -> None:
        set_base_pose(self._meshcat, self._X_WB)
        create_marker(self._meshcat, "tip", 0.006)
        create_marker(self._meshcat, "closest_point", 0.005)
        create_force_arrow(self._meshcat)
        if self._kin is not None:
            create_elbow_circle(self._meshcat)

    @staticmethod
    def _value(port, context):
        return port.Eval(context) if port.HasValue(context) else None

    def _draw(self, context) -> None:
        t = context.get_time()
        tip = self._value(self.tip_position_input, context)
        closest = self._value(self.closest_point_input, context)
        force = self._value(self.force_input, context)
        q = self._value(self.q_input, context)
        if tip is not None:
            set_marker(self._meshcat, "tip", tip, t)
        if closest is not None:
            set_marker(self._meshcat, "closest_point", closest, t)
        if force is not None and tip is not None:
            set_force_arrow(self._meshcat, tip, force, scale=self._force_scale, time=t)
        if q is not None and self._kin is not None:
            self._draw_elbow_circle(q, t)

    def _draw_elbow_circle(self, q, t: float) -> None:
        try:
            c = self._kin.elbow_circle(self._kin.forward(q))
        except ValueError:  # no circle for this pose (the wrist out of the arm's reach)
            self._meshcat.SetProperty(PATHS["elbow_circle"], "visible", False, t)
            return
        elbow = self._kin.points(q).elbow
        set_elbow_circle(self._meshcat, c.center, c.x_c, c.y_c, c.z_c, c.radius, elbow, time=t)
        self._meshcat.SetProperty(PATHS["elbow_circle"], "visible", True, t)


# --- the run in the browser: camera, recording, replay file, screenshots -------------------------

# The camera on the work: the target 12 cm above the midpoint of the trocar C and the tissue O,
# seen from in front, to the right and above (a direction in B), near enough that the tissue fills
# the lower half and far enough that the whole arm stays in Meshcat's 75 degree field of view. The
# scene-wide view: the station from further out.
_WORK_VIEW = (np.array([0.9, -0.35, 0.5]), 0.65, 0.12)  # (direction in B, distance, lift [m])
_SCENE_VIEW = (np.array([0.55, -0.75, 0.45]), 2.0)
CAMERA_VIEWS = ("work", "scene")
CAMERA_BUTTONS = {  # view -> (button label, key)
    "work": ("camera: on the work (V)", "KeyV"),
    "scene": ("camera: whole scene (O)", "KeyO"),
}


def camera_pose(view: str, X_WB: RigidTransform, p_BC, p_BO) -> tuple[np.ndarray, np.ndarray]:
    """(camera, target) positions in the world W [m] for `view`: "work" looks at the instrument,
    the trocar C (p_BC) and the tissue O (p_BO) with the whole arm in the picture; "scene" at the
    whole station (tables, phantom, arm)."""
    p_C = _as_vector3(p_BC, "trocar")
    p_O = _as_vector3(p_BO, "tissue")
    if view == "work":
        direction, distance, lift = _WORK_VIEW
        target = 0.5 * (p_C + p_O) + [0.0, 0.0, lift]
    elif view == "scene":
        target, (direction, distance) = np.array([0.5 * p_O[0], 0.5 * p_O[1], 0.4]), _SCENE_VIEW
    else:
        raise ValueError(f"camera view must be one of {CAMERA_VIEWS}, got {view!r}")
    camera = target + distance * direction / np.linalg.norm(direction)
    return X_WB.multiply(camera), X_WB.multiply(target)


class LiveView:
    """The browser's side of a run: the camera on the work, buttons (and keys V, O) to switch to
    the scene-wide view and back, the grid hidden, a recording made while the browser follows the run live, the
    published animation, Drake's `StaticHtml()` replay file, and serving until Ctrl-C.

    X_WB: the robot base pose; p_BC, p_BO: the trocar and the tissue centre in B [m].
    Call `poll()` now and then (it switches the camera on a click), from the thread that made the
    Meshcat (Drake's rule).
    """

    def __init__(self, meshcat: Meshcat, X_WB: RigidTransform, p_BC, p_BO, *, camera: str = "work"):
        self.meshcat = meshcat
        self._poses = {view: camera_pose(view, X_WB, p_BC, p_BO) for view in CAMERA_VIEWS}
        self._clicks = {}
        for view, (label, key) in CAMERA_BUTTONS.items():
            meshcat.AddButton(label, key)  # (re)sets its click count to zero
            self._clicks[view] = 0
        self.set_camera(camera)
        # the floor grid at the table's height cuts through the scene (Controls > Scene > Grid)
        meshcat.SetProperty("/Grid", "visible", False)

    def set_camera(self, view: str) -> None:
        if view not in self._poses:
            raise ValueError(f"camera view must be one of {CAMERA_VIEWS}, got {view!r}")
        camera, target = self._poses[view]
        self.meshcat.SetCameraPose(camera, target)
        self.view = view

    def poll(self) -> None:
        """Switch the camera if one of its buttons was clicked since the last poll."""
        for view, (label, _) in CAMERA_BUTTONS.items():
            clicks = self.meshcat.GetButtonClicks(label)
            if clicks != self._clicks[view]:
                self._clicks[view] = clicks
                self.set_camera(view)

    def start_recording(self, frames_per_second: float = 64.0) -> None:
        """Record every timed `SetTransform`/`SetProperty` and send it to the browser at once (the
        live view); MeshcatVisualizer and VfVisualizer pass the context time."""
        self.meshcat.StartRecording(frames_per_second=frames_per_second,
                                    set_visualizations_while_recording=True)

    def publish(self) -> None:
        """Stop recording and publish the animation (Animations in Meshcat's controls)."""
        self.meshcat.StopRecording()
        self.meshcat.PublishRecording()

    def write_html(self, file) -> None:
        """Drake's `Meshcat.StaticHtml()`: one self-contained file that shows the scene and plays
        the published animation in any browser, with no server."""
        Path(file).write_text(self.meshcat.StaticHtml(), encoding="utf-8")

    def serve(self, message: str | None = None, stream=None) -> None:
        """Keep serving the page (and polling the camera buttons) until Ctrl-C. Ctrl-C works even
        in a process started with SIGINT ignored (a shell's background job inherits that: a
        script's `cmd &`), since the message asks for it; the handler before is restored."""
        stream = sys.stdout if stream is None else stream
        previous = signal.signal(signal.SIGINT, signal.default_int_handler)
        print(message or f"recording ready at {self.meshcat.web_url()}; press Ctrl-C to exit",
              file=stream, flush=True)
        try:
            while True:
                self.poll()
                time.sleep(0.1)
        except KeyboardInterrupt:
            print(file=stream, flush=True)
        finally:
            signal.signal(signal.SIGINT, previous)


def find_chromium() -> str | None:
    """The headless browser used for screenshots (Debian's `chromium`), or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


def capture_page(url: str, out, size=(1280, 800), *, settle: float = 2.0,
                 timeout: float = 120.0, script: str | None = None) -> None:
    """A PNG screenshot of the page at `url` (a Meshcat server, live or not, or an HTML file) with
    headless chromium (`--headless --no-sandbox --disable-gpu`), driven through the DevTools
    protocol: once the page is loaded and its Meshcat scene has stopped growing, wait `settle`
    seconds of wall time (a running page keeps changing, so no virtual-time budget), capture.
    `script`, if given, is JavaScript run on the loaded page before the settle time (e.g.
    `OPEN_CONTROLS`).
    RuntimeError if chromium is absent, fails or does not get there within `timeout` seconds;
    chromium and its helpers are stopped in every case."""
    browser = find_chromium()
    if browser is None:
        raise RuntimeError("chromium not found (Debian: apt-get install -y chromium)")
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        process = subprocess.Popen([
            browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--no-first-run", f"--user-data-dir={profile}", "--remote-debugging-port=0",
            f"--window-size={int(size[0])},{int(size[1])}", url,
        ], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        try:
            png = asyncio.run(asyncio.wait_for(
                _devtools_screenshot(profile, process, size, settle, script), timeout))
        except asyncio.TimeoutError:
            raise RuntimeError(f"chromium: no screenshot of {url} within {timeout} s") from None
        finally:
            os.killpg(process.pid, signal.SIGKILL)  # its own session: chromium and its helpers
            process.wait()
    with open(out, "wb") as f:
        f.write(png)


# What the page holds: -1 until it is loaded, then the number of objects in Meshcat's three.js
# scene (it grows while the server's messages, or a StaticHtml file's own, are applied).
_PAGE_OBJECTS = ("document.readyState !== 'complete' ? -1 : (typeof viewer === 'undefined' ? 0 : "
                 "(() => { let n = 0; viewer.scene.traverse(() => n++); return n; })())")


# JavaScript for capture_page: opens Meshcat's control panel (the sliders and buttons of a
# `--master meshcat` run), as a user's click on "Open Controls" does.
OPEN_CONTROLS = "viewer.gui.open()"


async def _devtools_screenshot(profile: str, process, size, settle: float,
                               script: str | None = None) -> bytes:
    """Chromium's DevTools protocol over its websocket (tornado's client): the viewport `size`,
    wait for the page, run `script` if any, `settle` seconds more, then Page.captureScreenshot."""
    port_file = os.path.join(profile, "DevToolsActivePort")
    while not os.path.exists(port_file) or not open(port_file).read().strip():
        if process.poll() is not None:
            raise RuntimeError(f"chromium exited ({process.returncode})")
        await asyncio.sleep(0.1)
    port = int(open(port_file).read().split()[0])
    while True:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json") as r:
            pages = [t for t in json.load(r) if t.get("type") == "page"]
        if pages:
            break
        await asyncio.sleep(0.1)
    connection = await websocket_connect(pages[0]["webSocketDebuggerUrl"], max_message_size=1 << 28)
    ids = itertools.count(1)

    async def call(method, **params):
        i = next(ids)
        await connection.write_message(json.dumps({"id": i, "method": method, "params": params}))
        while True:
            message = await connection.read_message()
            if message is None:
                raise RuntimeError("chromium closed the DevTools connection")
            reply = json.loads(message)
            if reply.get("id") == i:
                if "error" in reply:
                    raise RuntimeError(f"chromium: {method}: {reply['error']}")
                return reply["result"]

    try:
        await call("Emulation.setDeviceMetricsOverride", width=int(size[0]), height=int(size[1]),
                   deviceScaleFactor=1, mobile=False)
        counts = []  # loaded, and the scene's object count unchanged for 2 s
        while len(counts) < 5 or counts[-1] < 0 or len(set(counts[-5:])) > 1:
            result = await call("Runtime.evaluate", expression=_PAGE_OBJECTS, returnByValue=True)
            counts.append(result["result"].get("value", -1))
            await asyncio.sleep(0.5)
        if script is not None:
            result = await call("Runtime.evaluate", expression=script, returnByValue=True)
            if "exceptionDetails" in result:
                raise RuntimeError(f"chromium: the page's script failed: {result['exceptionDetails']}")
        await asyncio.sleep(settle)
        shot = await call("Page.captureScreenshot", format="png")
    finally:
        connection.close()
    return base64.b64decode(shot["data"])
