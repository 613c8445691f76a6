"""Interactive master (`--master meshcat`): drive the simulated system from a browser.

Implements the master interface of vf_drake.systems.master, plus a run-time `scale` output for
vf_drake.systems.teleop_mapping.TeleopMapping:

  outputs  position (3) [m, M], psi (1) [rad], buttons (1) (bit 0 deadman, bit 1 clutch),
           scale (1) the motion scale lambda_p chosen on the "scale" slider [-]
  input    force (3) the force the fixture would push [N, M]: shown as an arrow on the master
           gizmo and as the number on the read-only "VF force [N]" slider (a person without a
           haptic device still sees what the fixture would do); may be left unconnected

Controls (the Meshcat "Controls" panel; keyboard keys act when the Meshcat tab has focus):

  slider            keys (-/+)     meaning
  master x [m]      A / D          handle position in M (Falcon convention: y up, z toward you)
  master y [m]      F / R
  master z [m]      W / S
  psi [rad]         Q / E          roll of the instrument about its axis
  scale             - / =          motion scale lambda_p (slave m per master m), live
  deadman           Space toggles  1: engaged, the slave follows; 0: the slave holds, no force
  clutch            C toggles      1: the master moves, the slave holds; re-registers on release
  VF force [N]      (display)      |force| of the fixture

A gamepad (Meshcat.GetGamepad, after pressing a button in the browser) drives the handle in rate
mode: left stick x / y -> master x / z, right stick y -> master y, right stick x -> psi; RB (button
5) held is the deadman, LB (button 4) held the clutch. The sliders follow the gamepad.

The sliders are the single source of the command: a periodic discrete update (`period`, 50 Hz by
default) reads them (and the gamepad), writes the discrete state the outputs are computed from,
and moves the sliders to where the gamepad took the handle. In a headless test, set slider values
with `meshcat.SetSliderValue(name, value)` and advance the simulator.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.geometry import Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from vf_drake.trocar import BUTTON_CLUTCH, BUTTON_DEADMAN
from vf_drake.visualization import create_force_arrow, set_force_arrow

SLIDERS = {
    "x": "master x [m]",
    "y": "master y [m]",
    "z": "master z [m]",
    "psi": "psi [rad]",
    "scale": "scale",
    "deadman": "deadman",
    "clutch": "clutch",
    "force": "VF force [N]",
}
BUTTONS = {"deadman": ("toggle deadman (Space)", "Space"), "clutch": ("toggle clutch (C)", "KeyC")}
KEYS = {"x": ("KeyA", "KeyD"), "y": ("KeyF", "KeyR"), "z": ("KeyW", "KeyS"), "psi": ("KeyQ", "KeyE"),
        "scale": ("Minus", "Equal")}
GAMEPAD_DEADMAN, GAMEPAD_CLUTCH = 5, 4  # RB, LB (standard mapping)

# state layout: p (3), psi, deadman, clutch, scale, clicks deadman, clicks clutch
_P, _PSI, _DEAD, _CLUTCH, _SCALE, _CD, _CC = slice(0, 3), 3, 4, 5, 6, 7, 8
_SIZE = 9


def _add_slider(meshcat: Meshcat, name, lo, hi, step, value, keys=("", "")) -> None:
    if name in meshcat.GetSliderNames():
        meshcat.DeleteSlider(name)
    meshcat.AddSlider(name, lo, hi, step, value, keys[0], keys[1])


class MeshcatMaster(LeafSystem):
    """The master driven by Meshcat sliders, keys and a gamepad (see the module docstring).

    meshcat: the Meshcat; scale: the initial motion scale (the trocar mapping's); scale_range;
    workspace_radius: half range of the x, y, z sliders [m] (the Falcon's ~5 cm); step: slider
    resolution [m]; p_M_initial, psi_initial: initial slider values; deadman_initial: start engaged;
    period: polling period [s]; gamepad_speed: handle speed at full stick [m/s]; gizmo: X_WG, where
    the master gizmo (workspace, handle, force arrow) is drawn, with G's axes those of M as the
    slave sees them (e.g. R_WB R_BM), None: no gizmo; force_scale: arrow length per newton [m/N].
    """

    def __init__(self, meshcat: Meshcat, *, scale: float = 2.0, scale_range=(0.25, 8.0),
                 workspace_radius: float = 0.05, step: float = 5e-4, p_M_initial=(0.0, 0.0, 0.0),
                 psi_initial: float = 0.0, deadman_initial: bool = False, period: float = 0.02,
                 gamepad_speed: float = 0.05, gizmo: RigidTransform | None = None,
                 force_scale: float = 0.01, prefix: str = "/master"):
        super().__init__()
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period must be > 0, got {period}")
        lo, hi = (float(v) for v in scale_range)
        if not (0 < lo <= scale <= hi):
            raise ValueError(f"scale {scale} must lie in scale_range {scale_range}")
        p0 = np.asarray(p_M_initial, dtype=float)
        R = float(workspace_radius)
        if p0.shape != (3,) or not np.all(np.isfinite(p0)):
            raise ValueError(f"p_M_initial must be 3 finite numbers, got {p_M_initial!r}")
        self._meshcat = meshcat
        self._period = float(period)
        self._R = R
        self._gamepad_speed = float(gamepad_speed)
        self._gizmo = gizmo
        self._force_scale = float(force_scale)
        self._prefix = prefix
        p0 = np.clip(p0, -R, R)

        for k, axis in enumerate("xyz"):
            _add_slider(meshcat, SLIDERS[axis], -R, R, step, float(p0[k]), KEYS[axis])
        _add_slider(meshcat, SLIDERS["psi"], -math.pi, math.pi, 0.01, float(psi_initial), KEYS["psi"])
        _add_slider(meshcat, SLIDERS["scale"], lo, hi, 0.05, float(scale), KEYS["scale"])
        _add_slider(meshcat, SLIDERS["deadman"], 0, 1, 1, 1.0 if deadman_initial else 0.0)
        _add_slider(meshcat, SLIDERS["clutch"], 0, 1, 1, 0.0)
        _add_slider(meshcat, SLIDERS["force"], 0.0, 20.0, 0.01, 0.0)
        for name, key in BUTTONS.values():
            meshcat.AddButton(name, key)  # (re)sets the click count to zero

        x0 = np.zeros(_SIZE)
        x0[_P] = [meshcat.GetSliderValue(SLIDERS[a]) for a in "xyz"]
        x0[_PSI] = meshcat.GetSliderValue(SLIDERS["psi"])
        x0[_DEAD] = 1.0 if deadman_initial else 0.0
        x0[_SCALE] = meshcat.GetSliderValue(SLIDERS["scale"])
        self._x0 = x0

        self.force_input = self.DeclareVectorInputPort("force", 3)
        self._state = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self.DeclarePeriodicPublishEvent(self._period, 0.0, self._publish)
        ticket = {self.discrete_state_ticket(self._state)}
        self.position_output = self.DeclareVectorOutputPort(
            "position", 3, self._calc_position, prerequisites_of_calc=ticket)
        self.psi_output = self.DeclareVectorOutputPort(
            "psi", 1, self._calc_psi, prerequisites_of_calc=ticket)
        self.buttons_output = self.DeclareVectorOutputPort(
            "buttons", 1, self._calc_buttons, prerequisites_of_calc=ticket)
        self.scale_output = self.DeclareVectorOutputPort(
            "scale", 1, self._calc_scale, prerequisites_of_calc=ticket)
        if gizmo is not None:
            self._create_gizmo()

    # --- reading the browser -----------------------------------------------------------------

    def _update(self, context, discrete_state) -> None:
        m = self._meshcat
        x = context.get_discrete_state(self._state).get_value()
        new = x.copy()
        p = np.array([m.GetSliderValue(SLIDERS[a]) for a in "xyz"])
        psi = m.GetSliderValue(SLIDERS["psi"])
        dead = m.GetSliderValue(SLIDERS["deadman"]) > 0.5
        clutch = m.GetSliderValue(SLIDERS["clutch"]) > 0.5
        # toggle buttons (keys Space, C): flip the slider on every new click
        for which, cidx in (("deadman", _CD), ("clutch", _CC)):
            clicks = m.GetButtonClicks(BUTTONS[which][0])
            if clicks != int(x[cidx]):
                if (clicks - int(x[cidx])) % 2 == 1:
                    flipped = not (dead if which == "deadman" else clutch)
                    m.SetSliderValue(SLIDERS[which], 1.0 if flipped else 0.0)
                    if which == "deadman":
                        dead = flipped
                    else:
                        clutch = flipped
                new[cidx] = clicks
        # gamepad, rate mode
        pad = m.GetGamepad()
        if pad.index is not None:
            axes = list(pad.axes) + [0.0] * 4
            buttons = list(pad.button_values) + [0.0] * 8
            dz = lambda a: 0.0 if abs(a) < 0.1 else a  # noqa: E731  (dead zone)
            v = self._gamepad_speed * np.array([dz(axes[0]), -dz(axes[3]), dz(axes[1])])
            if np.any(v != 0):
                p = np.clip(p + v * self._period, -self._R, self._R)
                for k, a in enumerate("xyz"):
                    m.SetSliderValue(SLIDERS[a], float(p[k]))
            if dz(axes[2]) != 0:
                psi = float(np.clip(psi + 1.0 * dz(axes[2]) * self._period, -math.pi, math.pi))
                m.SetSliderValue(SLIDERS["psi"], psi)
            dead = dead or buttons[GAMEPAD_DEADMAN] > 0.5
            clutch = clutch or buttons[GAMEPAD_CLUTCH] > 0.5
        new[_P] = p
        new[_PSI] = psi
        new[_DEAD] = 1.0 if dead else 0.0
        new[_CLUTCH] = 1.0 if clutch else 0.0
        new[_SCALE] = m.GetSliderValue(SLIDERS["scale"])
        discrete_state.get_mutable_vector(self._state).SetFromVector(new)

    # --- showing the force -------------------------------------------------------------------

    def _create_gizmo(self) -> None:
        m, pre = self._meshcat, self._prefix
        m.SetTransform(pre, self._gizmo)
        m.SetObject(f"{pre}/workspace", Sphere(self._R), Rgba(0.6, 0.6, 0.9, 0.12))
        m.SetObject(f"{pre}/handle", Sphere(0.005), Rgba(0.2, 0.2, 0.9, 1.0))
        create_force_arrow(m, path=f"{pre}/force")

    def _publish(self, context) -> None:
        if not self.force_input.HasValue(context):
            return
        f = np.asarray(self.force_input.Eval(context), dtype=float)
        if not np.all(np.isfinite(f)):
            f = np.zeros(3)
        m = self._meshcat
        m.SetSliderValue(SLIDERS["force"], float(min(np.linalg.norm(f), 20.0)))
        if self._gizmo is not None:
            p = context.get_discrete_state(self._state).get_value()[_P]
            m.SetTransform(f"{self._prefix}/handle", RigidTransform(p))
            set_force_arrow(m, p, f, path=f"{self._prefix}/force", scale=self._force_scale)

    # --- outputs -----------------------------------------------------------------------------

    def _calc_position(self, context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[_P])

    def _calc_psi(self, context, output: BasicVector) -> None:
        output.SetAtIndex(0, context.get_discrete_state(self._state).get_value()[_PSI])

    def _calc_buttons(self, context, output: BasicVector) -> None:
        x = context.get_discrete_state(self._state).get_value()
        b = (BUTTON_DEADMAN if x[_DEAD] > 0.5 else 0) | (BUTTON_CLUTCH if x[_CLUTCH] > 0.5 else 0)
        output.SetAtIndex(0, float(b))

    def _calc_scale(self, context, output: BasicVector) -> None:
        output.SetAtIndex(0, context.get_discrete_state(self._state).get_value()[_SCALE])

    def delete_controls(self) -> None:
        """Remove this master's sliders and buttons from the Meshcat."""
        for name in SLIDERS.values():
            if name in self._meshcat.GetSliderNames():
                self._meshcat.DeleteSlider(name)
        for name, _ in BUTTONS.values():
            if name in self._meshcat.GetButtonNames():
                self._meshcat.DeleteButton(name)
