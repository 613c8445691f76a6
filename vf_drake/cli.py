"""The `vf-drake` command: simulate, replay, hardware, emulators, experiments and benchmarks.

Each subcommand is a row of `_COMMANDS`: the module whose functions declare its options and run
it; the work itself lives in the package modules. `--json` prints one
JSON object as the last line of standard output.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys


# Subcommands, in the order of `vf-drake --help`: name, module, its argument and run functions,
# help, description.
_COMMANDS = (
    ("simulate", "vf_drake.simulate", "add_simulate_arguments", "run_simulate",
     "simulate the teleoperation (Fig. 1) with the LWR 4+ in Meshcat and print the metrics",
     "Simulate the teleoperation diagram: master, trocar (eq 1), redundancy-resolving IK, the "
     "simulated LWR 4+ station, forward kinematics, surface generator and virtual fixture (eq 9). "
     "With no options: the default scenario, the simulated surgeon over the whole path, recorded "
     "in Meshcat."),
    ("replay", "vf_drake.simulate", "add_replay_arguments", "run_replay",
     "show a simulation or hardware log (.npz) in Meshcat", None),
    ("hardware", "vf_drake.hardware.run", "add_hardware_arguments", "run_hardware",
     "teleoperate a real LWR 4+ (KUKA FRI 1.0) from a haptic master (HAPTIC/1), realtime",
     "The teleoperation diagram with the FRI station and the HAPTIC/1 master at realtime rate "
     "1.0. Waits for the KRC's and the device's first packets; the robot starts at its measured "
     "joints."),
    ("emulate-krc", "vf_drake.hardware.emulators", "add_emulate_krc_arguments", "run_emulate_krc",
     "a KUKA KRC emulator speaking FRI 1.0 to the remote (loopback by default)",
     "Send FRI 1.0 measurement packets every cycle to the remote, rate its answers, go from "
     "monitor to command mode once they are PERFECT, follow the commanded joints, print the "
     "statistics."),
    ("emulate-haptic", "vf_drake.hardware.emulators", "add_emulate_haptic_arguments",
     "run_emulate_haptic", "a haptic device emulator speaking HAPTIC/1 (loopback by default)",
     "Send HAPTIC/1 device packets at 1 kHz (a scripted circle or a master CSV), receive the "
     "forces, print the statistics."),
    ("footprint", "vf_drake.experiments.footprint", "add_arguments", "run",
     "Table II / Fig 6: floor area covered by the arm under costs (7), (5), (6) and the pseudo-inverse",
     "Recompute the joint vectors of one tip trajectory (a log's tip_reference, or a simulated "
     "surgeon with VF) four times from the same initial joint vector and print the elbow and "
     "total areas in the x0y0 plane beside the paper's Table II."),
    ("study", "vf_drake.experiments.study", "add_arguments", "run",
     "Table I / Fig 5: the user study with simulated surgeons, with and without VF",
     "Simulated subjects (seeds) follow the target path with and without the virtual fixture, on "
     "the real diagram (default, ~15 s per ~66 s run here) or --fast (ideal slave); distances from "
     "the path and the surface, t-tests and enhancement beside the paper's Table I."),
    ("sweep", "vf_drake.experiments.sweep", "add_arguments", "run",
     "parameter sweeps: a grid of scenario overrides x simulated subjects x VF on/off, on Dask",
     "Run every grid point of SPEC.yaml (scenario fields by their YAML path) for every subject "
     "and condition on an embedded Dask LocalCluster or --scheduler's cluster; one row per run in "
     "--out (Parquet or CSV, resumable), a summary per grid point (means, standard errors, "
     "p-values) and a plot of each metric against each swept parameter."),
)


def _add_command(sub, name, module_name, add_arguments, run, help, description) -> None:
    module = importlib.import_module(module_name)
    p = sub.add_parser(name, help=help, description=description or help)
    getattr(module, add_arguments)(p)
    p.set_defaults(func=getattr(module, run))


def _add_bench(sub) -> None:
    from vf_drake.bench import BENCHMARKS

    p = sub.add_parser("bench", help="benchmarks: " + ", ".join(BENCHMARKS))
    bsub = p.add_subparsers(dest="benchmark", required=True)
    for name in BENCHMARKS:
        module = importlib.import_module(f"vf_drake.bench.{name}")
        bp = bsub.add_parser(name, help=(module.__doc__ or "").strip().splitlines()[0])
        bp.add_argument("--json", action="store_true", help="print the figures as one JSON line")
        module.add_arguments(bp)
        bp.set_defaults(func=module.run)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vf-drake",
        description="Haptic teleoperation of a redundant surgical robot with virtual fixtures.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for command in _COMMANDS:
        _add_command(sub, *command)
    _add_bench(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
    except ValueError as e:
        message = " ".join(str(e).split())  # one line, whatever the message holds
        print(f"vf-drake {args.command}: error: {message}", file=sys.stderr)
        return 2
    if getattr(args, "json", False) and result is not None:
        print(json.dumps(_null_nan(result), default=_to_json, allow_nan=False))
    # a run that ended in a fault (vf-drake hardware): its exit code and the reason
    code = result.get("exit_code", 0) if isinstance(result, dict) else 0
    if code:
        print(f"vf-drake {args.command}: {result.get('exit_reason', 'failed')}", file=sys.stderr)
    return int(code)


def _null_nan(x):
    """The result with NaN and infinities as None (JSON null), through dicts, lists and tuples."""
    if isinstance(x, float):
        return x if x == x and abs(x) != float("inf") else None
    if isinstance(x, dict):
        return {k: _null_nan(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_null_nan(v) for v in x]
    return x


def _to_json(x):
    import numpy as np

    if isinstance(x, np.generic):
        return _null_nan(x.item())
    if isinstance(x, np.ndarray):
        return _null_nan(x.tolist())
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


if __name__ == "__main__":
    sys.exit(main())
