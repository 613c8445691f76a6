"""Fig 3 (eq 9 force profiles) and the IK update-rate comparison of Sect. V.

    fig3(out_dir)            # docs/fig3.png: f(delta) for several (F_m, d_F), drawn by
                             # vf_drake.bench.surface.plot (the surface benchmark's force_profile.png)
    rates = ik_rates()       # rates [Hz] of the IK methods on the same poses (vf_drake.bench.ik)
    print(format_rates(rates))

The paper's figures: its closed-form IK with the 1-D search cycles at up to 2.94 kHz (C++, 1.6 GHz
PC); iterative approaches were limited to 750 Hz and Kapoor et al.'s method to 111 Hz.
"""

from __future__ import annotations

import os
import shutil
import tempfile

from vf_drake.bench import ik as bench_ik
from vf_drake.bench.surface import plot as surface_plot
from vf_drake.scenario import load_scenario
from vf_drake.surface import reconstruct
from vf_drake.task import control_points, target_path


PAPER_HZ = {
    "closed-form IK + arm-angle search (paper, C++)": 2940.0,
    "iterative IK (paper)": 750.0,
    "Kapoor et al. [7] (paper)": 111.0,
}


def fig3(out_dir: str, name: str = "fig3.png", scenario="default") -> str:
    """Fig 3: eq (9) for several (F_m, d_F) couples. Calls the surface benchmark's plot (which
    draws the profiles as force_profile.png) and copies that figure to out_dir/name."""
    s = load_scenario(scenario) if isinstance(scenario, str) else scenario
    os.makedirs(out_dir, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        files = surface_plot(reconstruct(control_points(s)), target_path(s), tmp)
        src = next(f for f in files if f.endswith("force_profile.png"))
        out = os.path.join(out_dir, name)
        shutil.copyfile(src, out)
    return out


def ik_rates(paths: int = 2, ticks: int = 100, slow_poses: int = 30, seed: int = 0) -> dict:
    """Update rates [Hz] (1 / median time per call) of the IK methods on the same poses, from
    vf_drake.bench.ik.measure (small sizes by default). Returns {"rows": [(name, rate_hz,
    median_us)], "paper_hz": PAPER_HZ, "ik": the benchmark's figures}."""

    a = bench_ik.measure(paths=paths, ticks=ticks, slow_poses=slow_poses, seed=seed, quiet=True)
    names = {"paper_method_nelder_mead": "the paper's method: closed form + Nelder-Mead on the arm angle",
             "solve_min_space": "solve() min_space: closed form + compiled arm-angle search",
             "pinv_iterated": "pseudo-inverse IK iterated to convergence",
             "drake_ik": f"Drake InverseKinematics ({a['drake_ik']['solver']})",
             "inverse": "closed-form inverse() at one arm angle (eqs 2-4)"}
    rows = [(name, a[k]["rate_hz"], a[k]["median_us"]) for k, name in names.items()]
    return {"rows": rows, "paper_hz": PAPER_HZ, "ik": a}


def format_rates(rates: dict) -> str:
    lines = ["IK update rates (1 / median time per call; Python + numba on this machine vs the paper's C++)"]
    for name, hz in rates["paper_hz"].items():
        lines.append(f"  {name:58s} {_hz(hz):>12s}")
    for name, hz, us in rates["rows"]:
        lines.append(f"  {name:58s} {_hz(hz):>12s}  ({us:8.1f} us)")
    return "\n".join(lines)


def _hz(rate: float) -> str:
    return f"{rate / 1e3:.2f} kHz" if rate >= 1e3 else f"{rate:.0f} Hz"

