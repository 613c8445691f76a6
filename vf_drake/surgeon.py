"""A simulated surgeon holding the master device (numpy, scipy and numba; no pydrake).

The paper's master is a person holding a Novint Falcon who follows a path drawn on the tissue
while watching a 2D camera image (Sect. IV). This module models that person well enough to rerun
the user study (Table I) without one:

* Intent. The target path point at the current time (constant nominal speed, the whole path in
  about the paper's 66 s, after a short approach from above the path start), plus the errors of a
  surgeon who sees a 2D image and no depth, all expressed in the master frame M through the inverse
  of the master mapping p_BT = p_offset + lambda_p R_BM p_M:

      p_M_intent(t) = R_BM^T (p_B_path(t) + e_B(t) - p_offset) / lambda_p + r_M(t)

  e_B: perception error at slave scale, a depth error along the camera's viewing axis (a per-subject
  bias plus a smooth low-pass random process, slow and large) and a lateral error in the image
  plane (two faster, smaller ones); the processes are Ornstein-Uhlenbeck processes filtered once
  more by a first-order lag of the same time constant, so a misjudgment drifts at a bounded rate
  instead of jittering; r_M: physiological tremor (a narrow-band process at a
  per-subject frequency in 8-12 Hz), scaled so that the *handle* trembles by `tremor_rms`.
* Hand. A mass-spring-damper between the intent point and the device handle,
      m a = k (p_intent - p) - b v + clip(f_M, force_limit),
  so the virtual-fixture force displaces the handle as it would displace a real hand. The handle
  stays inside the device's workspace (a sphere; the component of the velocity leaving it is
  removed, as a mechanical stop would). Integrated with semi-implicit Euler at the haptic rate.
* Guidance yield. A person who feels the fixture pull also lets it guide her: the intent drifts
  along the felt force at `yield_rate` [m/s per N], leaking back toward what she sees with time
  constant `yield_tau`. With the depth bias and spread it is calibrated on the paper's Table I
  (see the table); yield_rate = 0 gives a pure impedance.

Randomness comes from ``numpy.random.default_rng(seed)`` at construction: every noise sequence is
pre-generated on a fixed time grid and interpolated by time, so a run depends only on the seed and
the inputs (same seed, same run), and a different seed gives a different subject (its own
stiffness, damping, mass, speed, depth bias, tremor frequency and noise).

Parameters (`SurgeonConfig`) and where each value comes from:

=====================  ==========  ==========================================================
field                  default     source
=====================  ==========  ==========================================================
task_time              66 s        paper Sect. V: 66 s (w/o feedback), 65.5 s (with VF)
task_time_spread       0.08        assumption: subjects' speeds differ by a few percent to 10 %
approach_time          3 s         assumption (the scripted master's default)
start_height           0.03 m      assumption (the scripted master's default), slave scale
view_axis              [0, 0, -1]  paper Fig. 4: the camera looks down into the abdomen (in B)
depth_bias             0.015 m     calibrated on Table I: the means and the standard errors of
depth_bias_spread      0.008 m       the distance from the surface (19.0 +- 3.6 mm without, 6.9 +-
depth_std              0.012 m       1.2 mm with feedback); a positive bias keeps a cautious
depth_scale_spread     0.5           subject above the tissue. A 2D image gives no depth (paper
depth_tau              3 s           Sect. IV: "no 3D vision"): errors of 1-2 cm varying over
                                     seconds; depth_scale_spread: log-normal spread of each
                                     subject's depth_std
lateral_std            0.0035 m    calibrated on Table I: the means and the standard errors of the
lateral_scale_spread   2.2           distance from the path (21.0 +- 3.8 mm without, 13.0 +- 5.5
lateral_tau            1 s           mm with feedback): in-plane errors of a few mm for most
                                     subjects, a few with large ones (log-normal spread of each
                                     subject's lateral_std)
tremor_rms             1.0e-4 m    physiological tremor: 8-12 Hz, RMS of the order of 0.1 mm at
tremor_freq            [8, 12] Hz    the hand-held tool tip (Riviere, Rader & Thakor, IEEE TBME
tremor_bandwidth       1 Hz          45(7) 1998; Elble & Koller, "Tremor", 1990)
hand_stiffness         300 N/m     hand/arm endpoint stiffness of a relaxed grip, a few hundred
hand_damping           10 N s/m      N/m and 5-15 N s/m (Mussa-Ivaldi, Hogan & Bizzi, J Neurosci
hand_mass              0.3 kg        5(10) 1985; Kuchenbecker, Park & Niemeyer, IMECE 2003);
                                     mass: hand plus the Falcon grip and arms (~0.2-0.5 kg)
impedance_spread       0.2         assumption: between-subject spread (log-normal, 20 %)
workspace_radius       0.05 m      Novint Falcon workspace 4 x 4 x 4 in (10.2 cm cube): its
workspace_center       [0, 0, 0]     inscribed sphere, centred on the device origin (frame M);
                                     (4 cm would clip the default path, +-4 cm in M at scale 2)
force_limit            9 N         Novint Falcon: over 2 lbf (8.9 N) peak force
yield_rate             2e-3 m/s/N  calibrated: with the fixture on, the mean distance from the
yield_tau              4 s           surface drops toward the paper's 6.9 mm (Table I)
psi                    0 rad       the Falcon has 3 DoF; the roll is not commanded
noise_rate             250 Hz      grid of the pre-generated noise (above the tremor band x 2)
=====================  ==========  ==========================================================

Lengths of the perception errors and of `start_height` are at slave scale (in B, what the camera
shows); the tremor and the device limits are at master scale (in M, the hand).

Calibration, not results: the last calibration step (lateral_std 0.004 m; 12 subjects over the
whole task, each in both conditions, ideal slave) gave distances from the path of 14.9 +- 9.1 mm
(mean +- between-subject sd) with and 24.3 +- 10.6 mm without the fixture, and from the surface
7.2 +- 3.5 and 18.8 +- 7.7 mm, against the paper's Table I as sd = s.e. sqrt(6): path 13.0 +- 13.5
and 21.0 +- 9.3, surface 6.9 +- 2.9 and 19.0 +- 8.8 mm; lateral_std was then lowered to 0.0035 m to
bring the path means down. README's Table I gives the study's figures with these defaults.
"""


import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.signal import lfilter

__all__ = ["SurgeonConfig", "SubjectParameters", "SurgeonModel", "path_timing"]


@dataclass
class SurgeonConfig:
    """Parameters of the simulated surgeon (see the module docstring for units and sources)."""

    task_time: float = 66.0
    task_time_spread: float = 0.08
    approach_time: float = 3.0
    start_height: float = 0.03
    view_axis: list[float] = field(default_factory=lambda: [0.0, 0.0, -1.0])
    depth_bias: float = 0.015
    depth_bias_spread: float = 0.008
    depth_std: float = 0.012
    depth_tau: float = 3.0
    lateral_std: float = 0.0035
    lateral_tau: float = 1.0
    tremor_rms: float = 1.0e-4
    tremor_freq: list[float] = field(default_factory=lambda: [8.0, 12.0])
    tremor_bandwidth: float = 1.0
    hand_stiffness: float = 300.0
    hand_damping: float = 10.0
    hand_mass: float = 0.3
    impedance_spread: float = 0.2
    depth_scale_spread: float = 0.5
    lateral_scale_spread: float = 2.2
    workspace_radius: float = 0.05
    workspace_center: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    force_limit: float = 9.0
    yield_rate: float = 2.0e-3
    yield_tau: float = 4.0
    psi: float = 0.0
    noise_rate: float = 250.0

    def validate(self, prefix: str = "surgeon") -> None:
        """Raise ValueError naming the field (``prefix.name``) for a value outside SURGEON_BOUNDS
        (plausible for a person holding a desktop haptic device), a zero view axis, a tremor band
        not within (0, 30] Hz or under half the noise rate."""
        for name, (lo, hi, unit, lo_open) in SURGEON_BOUNDS.items():
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not (ok and (v > lo if lo_open else v >= lo) and v <= hi):
                left = "(" if lo_open else "["
                raise ValueError(f"{prefix}.{name} must be in {left}{lo:g}, {hi:g}]{unit}, got {v!r}")
        a = np.asarray(self.view_axis, dtype=float)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9:
            raise ValueError(f"{prefix}.view_axis must be a non-zero 3-vector, got {self.view_axis!r}")
        c = np.asarray(self.workspace_center, dtype=float)
        if c.shape != (3,) or not np.all(np.isfinite(c)) or np.linalg.norm(c) > 0.5:
            raise ValueError(f"{prefix}.workspace_center must be 3 finite numbers within 0.5 m of the "
                             f"device origin, got {self.workspace_center!r}")
        f = np.asarray(self.tremor_freq, dtype=float)
        if f.shape != (2,) or not np.all(np.isfinite(f)) or not (0 < f[0] <= f[1] <= 30.0):
            raise ValueError(f"{prefix}.tremor_freq must be [low, high] with 0 < low <= high <= 30 Hz, "
                             f"got {self.tremor_freq!r}")
        if f[1] >= self.noise_rate / 2:
            raise ValueError(f"{prefix}.noise_rate must exceed twice the tremor frequency")


# (low, high, unit, low excluded) of each number of SurgeonConfig: a person at a desktop device.
SURGEON_BOUNDS = {
    "task_time": (0.0, 3600.0, " s", True),
    "task_time_spread": (0.0, 0.5, "", False),
    "approach_time": (0.0, 60.0, " s", False),
    "start_height": (0.0, 0.2, " m", False),
    "depth_bias": (-0.1, 0.1, " m", False),
    "depth_bias_spread": (0.0, 0.1, " m", False),
    "depth_std": (0.0, 0.1, " m", False),
    "depth_tau": (0.0, 60.0, " s", True),
    "lateral_std": (0.0, 0.05, " m", False),
    "lateral_tau": (0.0, 60.0, " s", True),
    "tremor_rms": (0.0, 0.005, " m", False),
    "tremor_bandwidth": (0.0, 10.0, " Hz", True),
    "hand_stiffness": (0.0, 5000.0, " N/m", True),
    "hand_damping": (0.0, 200.0, " N s/m", True),
    "hand_mass": (0.05, 5.0, " kg", False),
    "impedance_spread": (0.0, 1.0, "", False),
    "depth_scale_spread": (0.0, 5.0, "", False),
    "lateral_scale_spread": (0.0, 5.0, "", False),
    "workspace_radius": (0.0, 0.5, " m", True),
    "force_limit": (0.0, 50.0, " N", True),
    "yield_rate": (0.0, 0.1, " m/s/N", False),
    "yield_tau": (0.0, 600.0, " s", True),
    "psi": (-2 * math.pi, 2 * math.pi, " rad", False),
    "noise_rate": (0.0, 10000.0, " Hz", True),
}


@dataclass(frozen=True)
class SubjectParameters:
    """One subject of the population, drawn from a SurgeonConfig and a seed."""

    seed: int
    task_time: float  # [s]
    depth_bias: float  # [m, B], positive: above what the subject aims at (away along -view_axis)
    hand_stiffness: float  # [N/m]
    hand_damping: float  # [N s/m]
    hand_mass: float  # [kg]
    tremor_freq: float  # [Hz]
    depth_std: float = 0.0  # [m] this subject's depth error (depth_std x a log-normal factor)
    lateral_std: float = 0.0  # [m] this subject's lateral error (lateral_std x a log-normal factor)


def path_timing(path_B: np.ndarray, start_B: np.ndarray, approach_time: float, task_time: float):
    """Times (N+1,) and points (N+1, 3) of the nominal motion: start -> path[0] during
    approach_time, then the path at constant speed, arriving at approach_time + task_time."""
    seg = np.linalg.norm(np.diff(path_B, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t_path = approach_time + task_time * s / max(s[-1], 1e-12)
    if approach_time > 0:
        return np.concatenate([[0.0], t_path]), np.vstack([start_B, path_B])
    return t_path, path_B.copy()


def _ou(rng, n: int, dt: float, std: float, tau: float, dims: int) -> np.ndarray:
    """(n, dims) samples of a stationary Ornstein-Uhlenbeck process (exact discretisation)."""
    a = math.exp(-dt / tau)
    w = rng.standard_normal((n, dims))
    q = std * math.sqrt(1.0 - a * a)
    # x[k] = a x[k-1] + q w[k], x[0] = std w[0] (stationary start)
    x, _ = lfilter([q], [1.0, -a], w[1:], axis=0, zi=(a * std * w[0])[None, :])
    return np.vstack([std * w[:1], x])


def _smooth_lowpass(rng, n: int, dt: float, std: float, tau: float, dims: int) -> np.ndarray:
    """(n, dims) samples of a smooth low-pass random process of standard deviation `std` and
    correlation time ~ `tau`: an OU process filtered once more by a first-order lag of time constant
    tau (a critically damped second-order process), so that, unlike the OU process, it has a
    bounded rate (a person's misjudgment drifts, it does not jitter). Started stationary."""
    a = math.exp(-dt / tau)
    burn = int(math.ceil(5.0 * tau / dt))
    x = _ou(rng, n + burn, dt, 1.0, tau, dims)
    y, _ = lfilter([1.0 - a], [1.0, -a], x[1:], axis=0, zi=(a * x[0])[None, :])
    y = np.vstack([x[:1], y])
    # stationary std of y for a unit x: y = (1-a) q w / (1 - a L)^2, var = (1 + a^2) / (1 + a)^2
    ratio = math.sqrt(1.0 + a * a) / (1.0 + a)
    return y[burn:] * (std / ratio)


def _orthonormal_pair(n: np.ndarray):
    """Two unit vectors spanning the plane perpendicular to unit n."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


@njit(cache=True)
def _device_force(f, limit):
    """f with its norm clipped to `limit`; zero if not finite (numba: on the haptic path)."""
    n2 = f[0] * f[0] + f[1] * f[1] + f[2] * f[2]
    if not math.isfinite(n2):
        return np.zeros(3)
    n = math.sqrt(n2)
    return f * (limit / n) if n > limit else f.copy()


@njit(cache=True)
def _clip_workspace(p, v, center, radius):
    """In place: p back onto the workspace sphere if outside, and v without its outward part."""
    d = p - center
    r = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    if r <= radius:
        return
    nrm = d / r
    p[:] = center + nrm * radius
    vn = v[0] * nrm[0] + v[1] * nrm[1] + v[2] * nrm[2]
    if vn > 0.0:
        v -= vn * nrm


@njit(cache=True)
def _hand_step(x, intent_M, f_M, dt, hand, center, R_BM, scale, out):
    """One semi-implicit Euler step of the hand (SurgeonModel.step) into `out`.

    x: [p_M, v_M, y_B]; intent_M: the open-loop intent at t; hand: [k, b, m, force limit,
    workspace radius, yield rate, yield tau]."""
    k, b, m, limit, radius, rate, tau = hand[0], hand[1], hand[2], hand[3], hand[4], hand[5], hand[6]
    f = _device_force(f_M, limit)
    p, v, y = x[0:3], x[3:6], x[6:9]
    target = intent_M + (R_BM.T @ y) / scale  # the yield offset is in B: into M
    v_new = v + dt * (k * (target - p) - b * v + f) / m
    p_new = p + dt * v_new
    _clip_workspace(p_new, v_new, center, radius)
    # Guidance yield: the intent drifts along the felt force (in B), leaking back.
    y_new = y + dt * (rate * (R_BM @ f) - y / tau)
    out[0:3], out[3:6], out[6:9] = p_new, v_new, y_new


class SurgeonModel:
    """The simulated surgeon of one subject (see the module docstring).

    config: SurgeonConfig; path_B: (N, 3) target path in B [m]; mapping: the run's
    vf_drake.trocar.MasterMapping (scale, R_BM, p_offset) used to express the intent in M;
    seed: the subject; duration: how long the noise sequences last [s] (default: the task plus 30 s;
    after that the last values are held); step_rate [Hz]: the rate `step` is called at (the haptic
    rate), where the open-loop intent is tabulated (exact; other times are computed).

    State of the hand: a 9-vector [p_M (3), v_M (3), y_B (3)], handle position [m, M], velocity
    [m/s, M] and the guidance-yield offset of the intent [m, B].
    """

    STATE_SIZE = 9

    def __init__(self, config: SurgeonConfig, path_B, mapping, seed: int = 0,
                 duration: float | None = None, step_rate: float = 1000.0):
        config.validate()
        path_B = np.asarray(path_B, dtype=float)
        if path_B.ndim != 2 or path_B.shape[1] != 3 or path_B.shape[0] < 2:
            raise ValueError(f"path_B must be (N >= 2, 3), got {path_B.shape}")
        if not np.all(np.isfinite(path_B)):
            raise ValueError("path_B has NaN or inf")
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.config = c = config
        self.seed = int(seed)
        self._scale = float(mapping.scale)
        self._R_BM = np.asarray(mapping.R_BM, dtype=float)
        self._p_offset = np.asarray(mapping.p_offset, dtype=float)
        rng = np.random.default_rng(self.seed)

        # The subject: per-seed parameters (drawn first, so they do not depend on `duration`).
        spread = c.impedance_spread
        lognormal = lambda: math.exp(spread * rng.standard_normal()) if spread > 0 else 1.0  # noqa: E731
        self.subject = SubjectParameters(
            seed=self.seed,
            task_time=c.task_time * max(1.0 + c.task_time_spread * rng.standard_normal(), 0.5),
            depth_bias=c.depth_bias + c.depth_bias_spread * rng.standard_normal(),
            hand_stiffness=c.hand_stiffness * lognormal(),
            hand_damping=c.hand_damping * lognormal(),
            hand_mass=c.hand_mass * lognormal(),
            tremor_freq=float(rng.uniform(c.tremor_freq[0], c.tremor_freq[1])),
            depth_std=c.depth_std * math.exp(c.depth_scale_spread * rng.standard_normal()),
            lateral_std=c.lateral_std * math.exp(c.lateral_scale_spread * rng.standard_normal()),
        )
        sp = self.subject

        # Nominal motion (in B).
        self._view = np.asarray(c.view_axis, dtype=float) / np.linalg.norm(c.view_axis)
        self._up = -self._view  # away from the tissue, toward the camera
        self._lat = _orthonormal_pair(self._view)
        start = path_B[0] + c.start_height * self._up
        self._t_nom, self._p_nom = path_timing(path_B, start, c.approach_time, sp.task_time)
        self.task_end = float(self._t_nom[-1])

        # Pre-generated noise on a fixed grid, from the same generator.
        self.noise_duration = float(self.task_end + 30.0 if duration is None else duration)
        dt = 1.0 / c.noise_rate
        n = int(math.ceil(self.noise_duration / dt)) + 2
        self._dt_noise = dt
        self._depth = _smooth_lowpass(rng, n, dt, sp.depth_std, c.depth_tau, 1)[:, 0] if sp.depth_std > 0 else np.zeros(n)
        self._lateral = _smooth_lowpass(rng, n, dt, sp.lateral_std, c.lateral_tau, 2) if sp.lateral_std > 0 else np.zeros((n, 2))
        # Tremor: quadrature components of a narrow-band process (bandwidth ~ 1/(pi tau)).
        tau_tremor = 1.0 / (math.pi * c.tremor_bandwidth)
        self._tremor_iq = _ou(rng, n, dt, 1.0, tau_tremor, 6)
        self._tremor_phase = rng.uniform(0.0, 2.0 * math.pi, 3)
        # Intent tremor amplitude so the *handle* trembles by tremor_rms: divide by |H(j w)| of
        # the hand, H(s) = k / (m s^2 + b s + k).
        w = 2.0 * math.pi * sp.tremor_freq
        gain = sp.hand_stiffness / abs(complex(sp.hand_stiffness - sp.hand_mass * w * w, sp.hand_damping * w))
        self._tremor_intent_rms = c.tremor_rms / gain
        self._noise_index = np.arange(n, dtype=float)
        # The hand's numbers for the step kernel: k, b, m, force limit, radius, yield rate, tau.
        self._hand = np.array([sp.hand_stiffness, sp.hand_damping, sp.hand_mass, c.force_limit,
                               c.workspace_radius, c.yield_rate, c.yield_tau])
        self._ws_center = np.asarray(c.workspace_center, dtype=float)
        # The open-loop intent (everything but the yield) tabulated on the step_rate grid over the
        # noise duration: the hand step reads it instead of evaluating the terms at every tick.
        if not (math.isfinite(step_rate) and step_rate > 0):
            raise ValueError(f"step_rate must be finite and > 0, got {step_rate!r}")
        self._table_rate = float(step_rate)
        grid = np.arange(int(self.noise_duration * step_rate) + 1) / step_rate
        self._intent_table = self.intent_M(grid)

    # --- the intent --------------------------------------------------------------------------
    # Every term is a function of time evaluated with np.interp, so each accepts a time t [s] or an
    # array of times (then one row per time).

    def _interp_noise(self, a: np.ndarray, t):
        """The pre-generated noise `a` (on the grid k dt_noise) at time t, linearly interpolated,
        held at its ends."""
        x = np.asarray(t, dtype=float) / self._dt_noise
        if a.ndim == 1:
            return np.interp(x, self._noise_index, a)
        return np.stack([np.interp(x, self._noise_index, a[:, j]) for j in range(a.shape[1])], -1)

    def target_B(self, t) -> np.ndarray:
        """The point of the nominal motion at time t [s] (in B, m): approach, then the path."""
        tn, pn = self._t_nom, self._p_nom
        return np.stack([np.interp(t, tn, pn[:, j]) for j in range(3)], -1)

    def perception_error_B(self, t) -> np.ndarray:
        """Depth (bias + OU, along -view_axis) and lateral (OU, in the image plane) error [m, B]."""
        depth = self.subject.depth_bias + self._interp_noise(self._depth, t)
        lat = self._interp_noise(self._lateral, t)
        return (np.multiply.outer(depth, self._up) + np.multiply.outer(lat[..., 0], self._lat[0])
                + np.multiply.outer(lat[..., 1], self._lat[1]))

    def tremor_intent_M(self, t) -> np.ndarray:
        """The tremor part of the intent [m, M] (the handle's tremor is `tremor_rms` after the hand)."""
        iq = self._interp_noise(self._tremor_iq, t)
        ph = np.multiply.outer(2.0 * math.pi * self.subject.tremor_freq * np.asarray(t, float), np.ones(3))
        ph = ph + self._tremor_phase
        return self._tremor_intent_rms * (iq[..., 0:3] * np.cos(ph) + iq[..., 3:6] * np.sin(ph))

    def to_master(self, p_B) -> np.ndarray:
        """Inverse of the master mapping: the master position [m, M] that maps to p_B."""
        return (np.asarray(p_B, dtype=float) - self._p_offset) @ self._R_BM / self._scale

    def intent_M(self, t, yield_B=None) -> np.ndarray:
        """Where the hand aims at time t [m, M], with the guidance-yield offset yield_B [m, B]."""
        p_B = self.target_B(t) + self.perception_error_B(t)
        if yield_B is not None:
            p_B = p_B + yield_B
        return self.to_master(p_B) + self.tremor_intent_M(t)

    def _open_intent_M(self, t: float) -> np.ndarray:
        """intent_M(t) without the yield, from the table on the step_rate grid when t is on it
        (every tick of a Simulator run stepping at that rate), else computed."""
        x = t * self._table_rate
        k = int(round(x))
        if abs(x - k) < 1e-6 and 0 <= k < self._intent_table.shape[0]:
            return self._intent_table[k]
        return self.intent_M(t)

    # --- the device and the hand -------------------------------------------------------------

    def device_force(self, f_M) -> np.ndarray:
        """The force the device can display [N, M]: f_M with its norm clipped to force_limit
        (zero if it is not 3 finite numbers)."""
        f = np.asarray(f_M, dtype=float)
        if f.shape != (3,):
            return np.zeros(3)
        return _device_force(f, self.config.force_limit)

    def clip_workspace(self, p, v=None):
        """Handle position (and velocity) kept inside the workspace sphere (mechanical stop)."""
        p = np.asarray(p, dtype=float).copy()
        v_out = np.zeros(3) if v is None else np.asarray(v, dtype=float).copy()
        _clip_workspace(p, v_out, self._ws_center, self.config.workspace_radius)
        return p if v is None else (p, v_out)

    def initial_state(self) -> np.ndarray:
        """[p_M, v_M, y_B] at t = 0: the handle at the intent, at rest, no yield."""
        x = np.zeros(self.STATE_SIZE)
        x[0:3] = self.clip_workspace(self.intent_M(0.0))
        return x

    def step(self, x, t: float, f_M, dt: float) -> np.ndarray:
        """The state after dt [s] from state x at time t under the device force f_M [N, M]
        (semi-implicit Euler; the force is clipped to the device limit)."""
        x = np.asarray(x, dtype=float)
        f = np.asarray(f_M, dtype=float)
        if f.shape != (3,):
            f = np.zeros(3)
        return self.step_into(x, float(t), f, float(dt), np.empty(self.STATE_SIZE))

    def step_into(self, x, t: float, f_M, dt: float, out) -> np.ndarray:
        """`step` into out (STATE_SIZE,) without the input conversions: x, f_M float arrays of
        their sizes (the haptic-rate block). Returns out."""
        _hand_step(x, self._open_intent_M(t), f_M, dt, self._hand, self._ws_center, self._R_BM,
                   self._scale, out)
        return out

    def run(self, duration: float, force=None, dt: float = 1e-3):
        """Offline closed loop without Drake: (t (N,), p_M (N, 3)) for `force(t, p_M) -> f_M`
        (None: no force), stepping at dt from the initial state."""
        n = int(round(duration / dt)) + 1
        t = np.arange(n) * dt
        x = self.initial_state()
        out = np.empty((n, 3))
        for k in range(n):
            out[k] = x[0:3]
            f = np.zeros(3) if force is None else force(t[k], x[0:3])
            x = self.step(x, t[k], f, dt)
        return t, out
