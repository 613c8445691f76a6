"""Benchmarks of `vf-drake bench NAME`: timing helpers shared by every benchmark.

Each benchmark module (ik, redundancy, surface, sim, loop, robustness, sweep) defines `run(**options) -> dict`, a
keyword-argument function (its options are those of `vf-drake bench NAME`, declared in
vf_drake/cli.py); it prints a human-readable table and returns the figures, which the CLI prints
as one JSON line with `--json`. Figures are medians and p99 over many calls, with ratios against the
baselines measured in the same run (this machine is shared and noisy: never assert on them in tests).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

BENCHMARKS = ("ik", "redundancy", "surface", "sim", "loop", "robustness", "hardware", "sweep")


@dataclass
class Timing:
    """Per-call wall times of one timed function, in seconds."""

    name: str
    samples: np.ndarray

    @property
    def median(self) -> float:
        return float(np.median(self.samples))

    @property
    def p99(self) -> float:
        return float(np.percentile(self.samples, 99))

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.median

    def as_dict(self) -> dict:
        return {
            "median_us": self.median * 1e6,
            "p99_us": self.p99 * 1e6,
            "rate_hz": self.rate_hz,
            "calls": int(self.samples.size),
        }


def time_calls(name: str, fn, args_list, repeat: int = 1, warmup: int = 3) -> Timing:
    """Time `fn(*args)` once per element of `args_list` (times `repeat`), after `warmup` calls."""
    for a in list(args_list)[:warmup]:
        fn(*a)
    clock = time.perf_counter
    out = []
    for _ in range(repeat):
        for a in args_list:
            t0 = clock()
            fn(*a)
            out.append(clock() - t0)
    return Timing(name, np.asarray(out))


def print_table(title: str, timings: list[Timing], reference: Timing | None = None) -> None:
    """Print median, p99, rate and the ratio of each timing to `reference` (slower / faster)."""
    print(f"\n{title}")
    print(f"  {'':34s} {'median':>11s} {'p99':>11s} {'rate':>11s} {'ratio':>9s}")
    for t in timings:
        ratio = "" if reference is None else f"{t.median / reference.median:8.1f}x"
        print(
            f"  {t.name:34s} {t.median * 1e6:9.1f}us {t.p99 * 1e6:9.1f}us "
            f"{_hz(t.rate_hz):>11s} {ratio:>9s}"
        )


def _hz(rate: float) -> str:
    return f"{rate / 1e3:.2f} kHz" if rate >= 1e3 else f"{rate:.0f} Hz"
