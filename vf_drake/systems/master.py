"""Master devices (the paper's Sect. II-A): the surgeon's 3-DoF handle, as Drake systems.

The master interface (every master system, scripted, replayed, simulated or real, has exactly these
ports, so that `build_teleop_diagram` can take any of them):

  outputs  position (3)  tip command in the master frame M [m]
           psi      (1)  roll of the instrument about its axis z7 [rad]
           buttons  (1)  bit mask as a float: bit 0 (1) deadman / engaged, bit 1 (2) clutch
  input    force    (3)  force to display to the surgeon, in M [N]

A master that reacts to the force (a simulated surgeon, a real device) declares its own state;
the two here only play a recorded or scripted motion and ignore the force input.

  ScriptedMaster(t, p_M, psi, buttons)   piecewise-linear motion through samples (buttons held)
  ReplayMaster.from_csv(file)            a CSV of columns t,x,y,z,psi,buttons in M
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from vf_drake.trocar import BUTTON_CLUTCH, BUTTON_DEADMAN, MAX_BUTTONS  # noqa: F401 (the master interface's bits)


CSV_COLUMNS = ("t", "x", "y", "z", "psi", "buttons")


def deadman(buttons: float) -> bool:
    """True if bit 0 (deadman / engage) of a buttons value is set."""
    return bool(int(round(buttons)) & BUTTON_DEADMAN)


def clutch(buttons: float) -> bool:
    """True if bit 1 (clutch) of a buttons value is set."""
    return bool(int(round(buttons)) & BUTTON_CLUTCH)


class ScriptedMaster(LeafSystem):
    """A master that plays samples (t_i, p_M_i, psi_i, buttons_i), ignoring the force input.

    position and psi are interpolated linearly between samples, buttons held from the last sample
    (zero-order hold); before the first and after the last sample the end values are held.
    t: (N,) strictly increasing [s]; p_M: (N, 3) [m, frame M]; psi: (N,) [rad]; buttons: (N,) ints.
    """

    def __init__(self, t, p_M, psi=None, buttons=None, task_start: float = 0.0):
        super().__init__()
        # When the task proper starts [s] (after an approach); metrics leave the time before out.
        self.task_start = float(task_start)
        t = np.asarray(t, dtype=float).reshape(-1)
        p_M = np.asarray(p_M, dtype=float)
        n = t.size
        psi = np.zeros(n) if psi is None else np.asarray(psi, dtype=float).reshape(-1)
        buttons = (
            np.full(n, BUTTON_DEADMAN, dtype=float)
            if buttons is None
            else np.asarray(buttons, dtype=float).reshape(-1)
        )
        if n < 1:
            raise ValueError("a master script needs at least one sample")
        if p_M.shape != (n, 3) or psi.shape != (n,) or buttons.shape != (n,):
            raise ValueError(
                f"master samples disagree: t {t.shape}, p_M {p_M.shape} (want ({n}, 3)), "
                f"psi {psi.shape}, buttons {buttons.shape}"
            )
        for name, a in (("t", t), ("position", p_M), ("psi", psi), ("buttons", buttons)):
            if not np.isfinite(a).all():
                raise ValueError(f"master samples: {name} has NaN or inf")
        if n > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("master samples: t must be strictly increasing")
        if np.any(buttons < 0) or np.any(buttons > MAX_BUTTONS) or np.any(buttons != np.round(buttons)):
            raise ValueError(f"master samples: buttons must be whole numbers in [0, {MAX_BUTTONS}]")
        self._t, self._p, self._psi, self._buttons = t, p_M, psi, buttons
        self.force_input = self.DeclareVectorInputPort("force", 3)
        ticket = {self.time_ticket()}
        self.position_output = self.DeclareVectorOutputPort(
            "position", 3, self._calc_position, prerequisites_of_calc=ticket
        )
        self.psi_output = self.DeclareVectorOutputPort(
            "psi", 1, self._calc_psi, prerequisites_of_calc=ticket
        )
        self.buttons_output = self.DeclareVectorOutputPort(
            "buttons", 1, self._calc_buttons, prerequisites_of_calc=ticket
        )

    @property
    def duration(self) -> float:
        """Time of the last sample [s]."""
        return float(self._t[-1])

    def sample(self, time: float):
        """(p_M (3,), psi, buttons) at `time`, as the output ports give them."""
        t = self._t
        if time <= t[0] or t.size == 1:
            return self._p[0].copy(), float(self._psi[0]), float(self._buttons[0])
        if time >= t[-1]:
            return self._p[-1].copy(), float(self._psi[-1]), float(self._buttons[-1])
        i = int(np.searchsorted(t, time, side="right")) - 1
        s = (time - t[i]) / (t[i + 1] - t[i])
        p = (1.0 - s) * self._p[i] + s * self._p[i + 1]
        psi = (1.0 - s) * self._psi[i] + s * self._psi[i + 1]
        return p, float(psi), float(self._buttons[i])

    def _index(self, time: float) -> tuple[int, float]:
        t = self._t
        if time <= t[0] or t.size == 1:
            return 0, 0.0
        if time >= t[-1]:
            return t.size - 2, 1.0
        i = int(np.searchsorted(t, time, side="right")) - 1
        return i, (time - t[i]) / (t[i + 1] - t[i])

    def _calc_position(self, context, output: BasicVector) -> None:
        if self._t.size == 1:
            output.SetFromVector(self._p[0])
            return
        i, s = self._index(context.get_time())
        output.SetFromVector((1.0 - s) * self._p[i] + s * self._p[i + 1])

    def _calc_psi(self, context, output: BasicVector) -> None:
        if self._t.size == 1:
            output.SetAtIndex(0, self._psi[0])
            return
        i, s = self._index(context.get_time())
        output.SetAtIndex(0, (1.0 - s) * self._psi[i] + s * self._psi[i + 1])

    def _calc_buttons(self, context, output: BasicVector) -> None:
        time = context.get_time()
        i = 0 if self._t.size == 1 else int(np.searchsorted(self._t, time, side="right")) - 1
        output.SetAtIndex(0, self._buttons[min(max(i, 0), self._t.size - 1)])


class ReplayMaster(ScriptedMaster):
    """A master replaying a CSV with columns t,x,y,z,psi,buttons (frame M, SI units)."""

    @classmethod
    def from_csv(cls, path) -> "ReplayMaster":
        t, p, psi, buttons = read_master_csv(path)
        return cls(t, p, psi, buttons)


def read_master_csv(path):
    """Read a master CSV (header t,x,y,z,psi,buttons) -> (t (N,), p_M (N,3), psi (N,), buttons (N,)).

    A UTF-8 byte-order mark is accepted. Every value must be a finite number, t strictly
    increasing, buttons a whole number in [0, MAX_BUTTONS]; a ValueError names the file, the row
    (1 is the header) and the column of the first that is not."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"master file not found: {path}")
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except UnicodeDecodeError as e:
        raise ValueError(f"master file {path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    if not rows:
        raise ValueError(f"master file {path} is empty")
    header = [h.strip() for h in rows[0]]
    if header != list(CSV_COLUMNS):
        raise ValueError(
            f"master file {path}: header must be {','.join(CSV_COLUMNS)}, got {','.join(header)}"
        )
    data = []
    for i, r in enumerate(rows[1:], start=2):
        if not r or all(not v.strip() for v in r):
            continue
        if len(r) != len(CSV_COLUMNS):
            raise ValueError(f"master file {path}, row {i}: {len(r)} values, expected {len(CSV_COLUMNS)}")
        values = []
        for name, v in zip(CSV_COLUMNS, r):
            try:
                x = float(v)
            except ValueError:
                raise ValueError(f"master file {path}, row {i}, column {name}: not a number: {v!r}") from None
            if not math.isfinite(x):
                raise ValueError(f"master file {path}, row {i}, column {name}: not finite: {v!r}")
            values.append(x)
        b = values[-1]
        if not (b == math.floor(b) and 0 <= b <= MAX_BUTTONS):
            raise ValueError(f"master file {path}, row {i}, column buttons: must be a whole number "
                             f"in [0, {MAX_BUTTONS}] (bit 0 deadman, bit 1 clutch), got {v!r}")
        if data and values[0] <= data[-1][0]:
            raise ValueError(f"master file {path}, row {i}, column t: must increase, got {values[0]!r} "
                             f"after {data[-1][0]!r}")
        data.append(values)
    if not data:
        raise ValueError(f"master file {path}: needs at least one row of 6 numbers")
    data = np.array(data, dtype=float)
    return data[:, 0], data[:, 1:4], data[:, 4], data[:, 5]


def write_master_csv(path, t, p_M, psi, buttons) -> None:
    """Write a master CSV (the inverse of `read_master_csv`)."""
    t = np.asarray(t, dtype=float).reshape(-1)
    p_M = np.asarray(p_M, dtype=float).reshape(-1, 3)
    psi = np.asarray(psi, dtype=float).reshape(-1)
    buttons = np.asarray(buttons).reshape(-1)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CSV_COLUMNS)
        for i in range(t.size):
            w.writerow([f"{t[i]:.6f}", *(f"{v:.9g}" for v in p_M[i]), f"{psi[i]:.9g}", int(buttons[i])])


def to_master_frame(mapping, p_BT):
    """Master positions (N, 3) or (3,) [m, M] that `mapping` maps onto the slave positions p_BT [m, B]."""
    p = np.asarray(p_BT, dtype=float)
    R_BM = np.asarray(mapping.R_BM, dtype=float)
    return (p - np.asarray(mapping.p_offset, dtype=float)) @ R_BM / float(mapping.scale)


