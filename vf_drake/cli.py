"""The `vf-drake` command: simulate, replay, hardware, emulators, experiments and benchmarks.

All of the command line lives here: each subcommand is a row of `COMMANDS` (its name, the
keyword-argument function that does the work, help) and a function of this module that declares
its options. An option's dest is the function's keyword and its default the function's (or, for
the emulators, their config's), so defaults have one home. `--json` prints one JSON object as the
last line of standard output (NaN written as null).

Only the chosen subcommand's module is imported (pydrake, numba and the kernels take seconds), so
`vf-drake --help` and every subcommand start without loading the others.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import json
import math
import sys
from typing import NamedTuple


class Command(NamedTuple):
    name: str
    target: str  # "module:function", called with the options as keyword arguments
    arguments: str  # the function of this module that declares the options
    help: str
    description: str | None = None


# Subcommands, in the order of `vf-drake --help` (`bench` is added after them).
COMMANDS = (
    Command("simulate", "vf_drake.apps.simulate:run_simulate", "_simulate_arguments",
            "simulate the teleoperation (Fig. 1) with the LWR 4+ in Meshcat and print the metrics",
            "Simulate the teleoperation diagram: master, trocar (eq 1), redundancy-resolving IK, the "
            "simulated LWR 4+ station, forward kinematics, surface generator and virtual fixture (eq 9). "
            "With no options: the default scenario, the simulated surgeon over the whole path, recorded "
            "in Meshcat."),
    Command("replay", "vf_drake.apps.simulate:run_replay", "_replay_arguments",
            "show a simulation or hardware log (.npz) in Meshcat"),
    Command("hardware", "vf_drake.apps.hardware:run_hardware", "_hardware_arguments",
            "teleoperate a real LWR 4+ (KUKA FRI 1.0) from a haptic master (HAPTIC/1), realtime",
            "The teleoperation diagram with the FRI station and the HAPTIC/1 master at realtime rate "
            "1.0. Waits for the KRC's and the device's first packets; the robot starts at its measured "
            "joints."),
    Command("emulate-krc", "vf_drake.apps.emulators:run_emulate_krc", "_emulate_krc_arguments",
            "a KUKA KRC emulator speaking FRI 1.0 to the remote (loopback by default)",
            "Send FRI 1.0 measurement packets every cycle to the remote, rate its answers, go from "
            "monitor to command mode once they are PERFECT, follow the commanded joints, print the "
            "statistics."),
    Command("emulate-haptic", "vf_drake.apps.emulators:run_emulate_haptic", "_emulate_haptic_arguments",
            "a haptic device emulator speaking HAPTIC/1 (loopback by default)",
            "Send HAPTIC/1 device packets at 1 kHz (a scripted circle or a master CSV), receive the "
            "forces, print the statistics."),
    Command("footprint", "vf_drake.experiments.footprint:run", "_footprint_arguments",
            "Table II / Fig 6: floor area covered by the arm under costs (7), (5), (6) and the pseudo-inverse",
            "Recompute the joint vectors of one tip trajectory (a log's tip_reference, or a simulated "
            "surgeon with VF) four times from the same initial joint vector and print the elbow and "
            "total areas in the x0y0 plane beside the paper's Table II."),
    Command("study", "vf_drake.experiments.study:run", "_study_arguments",
            "Table I / Fig 5: the user study with simulated surgeons, with and without VF",
            "Simulated subjects (seeds) follow the target path with and without the virtual fixture, on "
            "the real diagram (default, ~15 s per ~66 s run here) or --fast (ideal slave); distances from "
            "the path and the surface, t-tests and enhancement beside the paper's Table I. The runs go "
            "to a Dask cluster (embedded, or --scheduler)."),
    Command("sweep", "vf_drake.experiments.sweep:run", "_sweep_arguments",
            "parameter sweeps: a grid of scenario overrides x simulated subjects x VF on/off, on Dask",
            "Run every grid point of SPEC.yaml (scenario fields by their YAML path) for every subject "
            "and condition on an embedded Dask LocalCluster or --scheduler's cluster; one row per run in "
            "--out (Parquet or CSV, resumable), a summary per grid point (means, standard errors, "
            "p-values) and a plot of each metric against each swept parameter."),
)
BENCH_MODULE = "vf_drake.bench"


# --- options of each subcommand ---------------------------------------------------------------


def _scenario_option(p) -> None:
    p.add_argument("--scenario", metavar="NAME|FILE",
                   help="scenario name (models/scenarios) or YAML file (default: %(default)s)")


def _json_option(p, what: str = "the results") -> None:
    p.add_argument("--json", action="store_true", help=f"print {what} as one JSON line (last)")


def _simulate_arguments(p) -> None:
    # the cost and master tables (import the resolver and the scenario: this subcommand only)
    from vf_drake.scenario import MASTER_KINDS
    from vf_drake.task import COSTS

    _scenario_option(p)
    p.add_argument("--duration", type=float, metavar="S",
                   help="simulated time [s] (default: the whole task of the master)")
    p.add_argument("--master", choices=MASTER_KINDS,
                   help="scripted: the simulated surgeon (subject --seed); path: the plain "
                   "path-tracing master; meshcat: drive it from the browser (sliders, keys, "
                   "gamepad; real time, until Ctrl-C); replay: a CSV (--master-file)")
    p.add_argument("--master-file", metavar="CSV",
                   help="master CSV, columns t,x,y,z,psi,buttons in frame M (bit 0 deadman, bit 1 clutch)")
    p.add_argument("--cost", choices=COSTS, help="redundancy cost (default: the scenario's, min_space)")
    p.add_argument("--no-vf", dest="vf", action="store_false",
                   help="no force feedback (eq 9 still logged)")
    p.add_argument("--meshcat", dest="meshcat", action="store_true",
                   help="show and record the run in Meshcat (default)")
    p.add_argument("--no-meshcat", dest="meshcat", action="store_false", help="no Meshcat")
    p.add_argument("--realtime-rate", type=float, metavar="R",
                   help="target real-time rate (default %(default)s: as fast as possible); the browser "
                   "follows the run live at any rate")
    p.add_argument("--seed", type=int, help="random seed")
    p.add_argument("--log", metavar="FILE.npz", help="write the run's signals")
    _json_option(p, "the metrics")
    _browser_options(p)


def _replay_arguments(p) -> None:
    p.add_argument("file", metavar="FILE.npz", help="a log written by `vf-drake simulate --log`")
    p.add_argument("--fps", type=float, help="frames per second of the recording (default %(default)s)")
    _json_option(p, "the log's metrics")
    _browser_options(p)


def _browser_options(p) -> None:
    """--camera, --html and --no-wait, shared by simulate and replay."""
    p.add_argument("--camera", choices=("work", "scene"),
                   help="Meshcat's first view: work (default: instrument, trocar, tissue, with the "
                   "whole arm) or scene (the whole station); buttons in Meshcat's controls (keys "
                   "V, O) switch between them")
    p.add_argument("--html", metavar="FILE",
                   help="write the recording as one self-contained HTML file (Drake's "
                   "Meshcat.StaticHtml) that plays the run in any browser without a server")
    p.add_argument("--no-wait", dest="wait", action="store_false",
                   help="exit when done; by default, from a terminal, Meshcat keeps serving the "
                   "recording until Ctrl-C (non-interactive runs, --json or pipes, never wait)")


# The I/O process's limits and timeouts of `vf-drake hardware` (flag, metavar, help): the FRI
# side's, then the device's.
_HARDWARE_LIMITS = (
    ("--command-timeout-ms", "MS", "hold without a fresh command from the diagram for this long"),
    ("--fault-timeout-ms", "MS", "no fresh command or KRC measurement for this long is a fault"),
    ("--max-deviation", "RAD", "no command further than this from the measured joints"),
    ("--connect-timeout", "S", "wait this long for the KRC's and the device's first packets"),
    ("--start-timeout", "S", "wait this long for the KRC's command mode before starting"),
    ("--device-workspace", "M", "device positions beyond this on any axis of M are a fault"),
    ("--device-timeout-ms", "MS", "no valid device packet for this long is a fault"),
)


def _hardware_arguments(p) -> None:
    _scenario_option(p)
    p.add_argument("--duration", type=float, metavar="S", help="run time [s] (default %(default)s)")
    p.add_argument("--fri-host", help="the PC's address on the KRC's network (default %(default)s: "
                   "all interfaces)")
    p.add_argument("--fri-port", type=int, help="the FRI remote port (default %(default)s)")
    p.add_argument("--krc-address", metavar="HOST[:PORT]",
                   help="answer only this KRC (default: the first sender of a valid measurement)")
    p.add_argument("--fri-cycle", type=float, metavar="S",
                   help="the KRC's FRI cycle [s] (default %(default)s; 0.001 to 0.1); a measurement "
                        "claiming another is a fault")
    for flag, metavar, what in _HARDWARE_LIMITS[:5]:
        p.add_argument(flag, type=float, metavar=metavar, help=f"{what} (default %(default)s)")
    p.add_argument("--haptic-host", help="the HAPTIC/1 address (default %(default)s)")
    p.add_argument("--haptic-port", type=int, help="the HAPTIC/1 port (default %(default)s)")
    p.add_argument("--haptic-address", metavar="HOST[:PORT]",
                   help="accept only this device bridge (default: the first valid sender)")
    for flag, metavar, what in _HARDWARE_LIMITS[5:]:
        p.add_argument(flag, type=float, metavar=metavar, help=f"{what} (default %(default)s)")
    p.add_argument("--force-limit", type=float, metavar="N",
                   help="norm limit of the force sent to the device (default: safety.max_force)")
    p.add_argument("--rt-priority", type=int,
                   help="SCHED_FIFO priority of the I/O process (default %(default)s; 0: do not ask)")
    p.add_argument("--io-cpu", type=int,
                   help="CPU of the I/O process (default %(default)s: the last one allowed)")
    p.add_argument("--cpu-wakeup-latency-us", type=float, metavar="US",
                   help="hold the CPUs' wake-up latency at this bound while the I/O process runs "
                        "(PM QoS /dev/cpu_dma_latency; default %(default)s: idle CPUs poll, no "
                        "halt exit latency; negative: do not ask)")
    p.add_argument("--psi", type=float, metavar="RAD",
                   help="instrument roll psi (the Falcon has none; default: the measured roll at "
                        "the start, so that the instrument does not turn)")
    p.add_argument("--no-vf", dest="vf", action="store_false",
                   help="no force feedback (eq 9 still logged)")
    p.add_argument("--log", metavar="FILE.npz",
                   help="write the run's signals (streamed to disk in chunks during the run)")
    _json_option(p)


def _peer_options(p, remote: str) -> None:
    """The options both emulators share: their own socket, their peer's, the run time."""
    p.add_argument("--host", help="the emulator's own address (default %(default)s)")
    p.add_argument("--port", type=int, help="the emulator's own port (0: any)")
    p.add_argument("--remote-host", help=f"{remote} (default %(default)s)")
    p.add_argument("--remote-port", type=int, help=f"{remote}'s port (default %(default)s)")
    p.add_argument("--duration", type=float, help="run time [s] (default %(default)s)")


def _emulate_krc_arguments(p) -> None:
    p.add_argument("--cycle", type=float, help="FRI cycle [s] (default %(default)s)")
    _peer_options(p, "the FRI remote")
    p.add_argument("--tau", type=float, help="joint response time constant [s] (default %(default)s)")
    p.add_argument("--command-after", type=float,
                   help="PERFECT answers this long before MON -> CMD [s] (default %(default)s)")
    p.add_argument("--window", type=int, metavar="N",
                   help="cycles over which the answer rate and the quality are rated (default "
                        "%(default)s; more: a burst of late answers on a shared machine does not "
                        "drop the quality)")
    p.add_argument("--fallback-misses", type=int, metavar="N",
                   help="unanswered cycles in a row that make the KRC fall back to monitor mode "
                        "(default %(default)s)")
    _rt_option(p)
    p.add_argument("--silence-at", type=float, metavar="S",
                   help="send nothing for --silence seconds from this time (a test); SIGUSR1 makes "
                        "the KRC fall back from command to monitor mode (FRI_STOP)")
    p.add_argument("--silence", type=float, metavar="S",
                   help="length of the silence [s] (default %(default)s)")
    _json_option(p, "the statistics")


def _rt_option(p) -> None:
    p.add_argument("--rt-priority", type=int,
                   help="SCHED_FIFO priority where the system allows it, as a real peer's hard "
                        "real time (default %(default)s: do not ask; e.g. 70)")


def _emulate_haptic_arguments(p) -> None:
    p.add_argument("--rate", type=float, help="device packets per second (default %(default)s)")
    _peer_options(p, "the controller's HAPTIC/1 remote")
    p.add_argument("--radius", type=float, help="scripted circle radius [m] (default %(default)s)")
    p.add_argument("--period", type=float, help="scripted circle period [s] (default %(default)s)")
    p.add_argument("--master-file",
                   help="replay a master CSV (t,x,y,z,psi,buttons in M) instead of the circle")
    p.add_argument("--path", metavar="SCENARIO",
                   help="play the scenario's scripted task (approach and trace its target path, "
                        "mapped to M) instead of the circle, e.g. --path default")
    _rt_option(p)
    _json_option(p, "the statistics")


def _footprint_arguments(p) -> None:
    # the forms of eq (1) and the sources (imports the footprint experiment: this subcommand only)
    from vf_drake.experiments.footprint import EQ1_FORMS, SOURCES

    _scenario_option(p)
    p.add_argument("--log", metavar="FILE.npz",
                   help="use this log's tip_reference (and first q_command) instead of a simulated user")
    p.add_argument("--source", choices=SOURCES,
                   help="without --log: a simulated surgeon with VF as the teleoperation diagram executes it "
                   "(default), the same surgeon with an ideal slave (surgeon), or the target path (scripted)")
    p.add_argument("--seed", type=int, help="subject of the simulated surgeon (default %(default)s)")
    p.add_argument("--duration", type=float, metavar="S", help="shorten the trajectory [s]")
    p.add_argument("--elbow-target", choices=("scenario", "axis"),
                   help="E-hat of cost (7): the scenario's ik.attractor (default) or (0, 0, d1 + d3) on the base "
                   "axis (degenerate: cost 7 is then symmetric about the axis)")
    p.add_argument("--eps-theta", type=float, help="singular margin [rad] (default: the scenario's)")
    p.add_argument("--psi", type=float,
                   help="roll about the instrument axis in eq (1) [rad] (default %(default)s)")
    p.add_argument("--eq1", choices=EQ1_FORMS,
                   help="eq (1) as written where defined (auto, default), always (paper), or the reference-axis form")
    p.add_argument("--link-radius", type=float, help="arm link radius for the total [m] (default %(default)s)")
    p.add_argument("--tool-radius", type=float, help="instrument radius [m] (default %(default)s)")
    p.add_argument("--sweep", dest="sweep_study", action="store_true",
                   help="the sensitivity study: E-hat, eps_theta, initial joint vectors, subjects (elbow areas)")
    p.add_argument("--subjects", type=int, help="with --sweep: simulated subjects (default %(default)s)")
    p.add_argument("--plot", dest="plot_dir", metavar="DIR",
                   help="write fig6.png (or table2_sensitivity.png) to DIR")
    _json_option(p, "the figures")


def _study_arguments(p) -> None:
    # the designs table (imports the study and the diagram: this subcommand only)
    from vf_drake.experiments.study import DESIGNS

    _scenario_option(p)
    p.add_argument("--subjects", type=int, help="simulated subjects (default %(default)s, as the paper)")
    p.add_argument("--seed", type=int, help="study seed: subjects' seeds and the random split")
    p.add_argument("--duration", type=float, metavar="S",
                   help="simulated time per run [s] (default: the whole task, ~70 s)")
    p.add_argument("--fast", action="store_true",
                   help="ideal-slave numpy loop (surgeon + fixture, no robot): seconds per run instead of "
                   "~70 s on the real diagram")
    p.add_argument("--design", choices=DESIGNS,
                   help="between (the paper's random split), within (each subject both), both (default)")
    _engine_options(p)
    p.add_argument("--power-replicates", type=int,
                   help="replicates of the 6 + 6 study drawn from the runs for the power analysis (0: none)")
    p.add_argument("--plot", dest="plot_dir", metavar="DIR", help="write fig5.png to DIR")
    _json_option(p, "the figures")


def _sweep_arguments(p) -> None:
    p.add_argument("spec", metavar="SPEC.yaml", help="the sweep: base scenario, grid or points, subjects, "
                   "conditions, mode (vf_drake/experiments/sweep.py documents the fields)")
    p.add_argument("--out", required=True, metavar="FILE", help="the table: FILE.parquet or FILE.csv; "
                   "runs already in it are skipped")
    p.add_argument("--fast", action="store_true", help="fast mode (ideal slave) whatever the SPEC says")
    _engine_options(p)
    _json_option(p, "the counts and the summary")


def _engine_options(p) -> None:
    """--workers and --scheduler: where the runs go (vf_drake.experiments.engine)."""
    p.add_argument("--workers", type=int,
                   help="worker processes of the embedded Dask LocalCluster (default: one per core; "
                   "1: serially in this process)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run on an existing Dask cluster (dask scheduler + dask worker, dask-jobqueue, ...)")


def _bench_ik_arguments(p) -> None:
    p.add_argument("--paths", type=int, help="trocar tip paths (default %(default)s)")
    p.add_argument("--ticks", type=int, help="control ticks per path (default %(default)s)")
    p.add_argument("--slow-poses", type=int,
                   help="ticks (a subsample) for Nelder-Mead, the iterated pseudo-inverse and Drake "
                   "(default %(default)s)")
    p.add_argument("--seed", type=int)


def _bench_redundancy_arguments(p) -> None:
    p.add_argument("--poses", type=int, help="control ticks per path (default %(default)s)")
    p.add_argument("--paths", type=int, help="tip paths (default %(default)s)")
    p.add_argument("--seed", type=int)
    p.add_argument("--drake-poses", type=int, help="poses for Drake's IK (default %(default)s)")
    p.add_argument("--nm-poses", type=int, help="poses for Nelder-Mead (default %(default)s)")


def _bench_surface_arguments(p) -> None:
    p.add_argument("--queries", type=int, help="query points on the tip path (default %(default)s)")
    p.add_argument("--seed", type=int, help="seed of the control points")
    p.add_argument("--points", type=int, help="number of control points (default %(default)s)")
    p.add_argument("--plot", dest="plot_dir", metavar="DIR", help="write the figures to DIR")
    p.add_argument("--no-drake", dest="drake", action="store_false", help="skip the Drake baseline")


def _bench_sim_arguments(p) -> None:
    p.add_argument("--duration", type=float, help="simulated seconds per variant (default %(default)s)")
    p.add_argument("--segment", type=float, help="simulated seconds per timed segment (default %(default)s)")
    p.add_argument("--scenario", help="scenario name or YAML file")
    p.add_argument("--quick", action="store_true", help="only the full diagram")


def _bench_robustness_arguments(p) -> None:
    # the stream kinds (imports the robustness bench: this benchmark only)
    from vf_drake.bench.robustness import STREAMS

    p.add_argument("--scenario", help="scenario name or YAML file")
    p.add_argument("--streams", nargs="+", choices=STREAMS)
    p.add_argument("--duration", type=float, help="seconds per stream (all: five times)")
    p.add_argument("--seed", type=int)
    p.add_argument("--write", metavar="DIR", help="keep the streams' CSV files in DIR")


def _bench_hardware_arguments(p) -> None:
    p.add_argument("--fri-cycle", type=float, metavar="S",
                   help="one FRI cycle [s] (default: 0.004 and 0.001)")
    p.add_argument("--stall", type=float, metavar="MS",
                   help="the longest stall of the diagram's process [ms], stalls of 50 ms up to it "
                        "(default: 0 and 200; 0: no stalls)")
    p.add_argument("--duration", type=float, metavar="S",
                   help="the KRC emulator's run time per case [s] (default %(default)s)")
    p.add_argument("--modes", help="which remotes: process, thread or both (default %(default)s)")


def _bench_sweep_arguments(p) -> None:
    p.add_argument("--runs", type=int, help="runs per configuration (default %(default)s)")
    p.add_argument("--fast-duration", type=float, metavar="S",
                   help="simulated seconds per fast run (default: the whole task, ~70 s)")
    p.add_argument("--diagram-duration", type=float, metavar="S",
                   help="simulated seconds per diagram run (default %(default)s)")
    p.add_argument("--modes", help="comma-separated modes (default %(default)s)")


def _bench_loop_arguments(p) -> None:
    p.add_argument("--ticks", type=int, help="ticks timed per measurement (default %(default)s)")
    p.add_argument("--scenario", help="scenario name or YAML file")


# --- the parser ---------------------------------------------------------------------------------


def _function(target: str):
    module, name = target.split(":")
    return getattr(importlib.import_module(module), name)


def _defaults(function) -> dict:
    """The defaults of a subcommand's options: its function's keyword defaults, and for a function
    that takes **options (the emulators), the fields of the config dataclass it builds."""
    out = {}
    for name, param in inspect.signature(function).parameters.items():
        if param.kind is param.VAR_KEYWORD:  # `function.options` is the config dataclass
            config = function.options()
            out.update({f.name: getattr(config, f.name) for f in dataclasses.fields(config)})
        elif param.default is not param.empty:
            out[name] = param.default
    return out


def _declare(p, arguments, target: str) -> None:
    """Declare a subcommand's options, its defaults those of the function that runs it."""
    globals()[arguments](p)
    function = _function(target)
    defaults = _defaults(function)
    dests = {a.dest for a in p._actions}
    p.set_defaults(**{k: v for k, v in defaults.items() if k in dests}, _target=target)


def _chosen(argv) -> list[str]:
    """The subcommand (and benchmark) names in argv: the leading words that are not options."""
    words = []
    for a in argv:
        if a.startswith("-"):
            break
        words.append(a)
    return words[:2]


def build_parser(argv=None) -> argparse.ArgumentParser:
    """The parser; with argv, only the chosen subcommand's options are declared (its module is
    imported for their defaults), without it every subcommand's."""
    chosen = None if argv is None else _chosen(argv)
    parser = argparse.ArgumentParser(
        prog="vf-drake",
        description="Haptic teleoperation of a redundant surgical robot with virtual fixtures.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for c in COMMANDS:
        p = sub.add_parser(c.name, help=c.help, description=c.description or c.help)
        if chosen is None or chosen[:1] == [c.name]:
            _declare(p, c.arguments, c.target)
    _add_bench(sub, chosen)
    return parser


def _add_bench(sub, chosen) -> None:
    # the benchmark names (vf_drake.bench: numpy only)
    from vf_drake.bench import BENCHMARKS

    p = sub.add_parser("bench", help="benchmarks: " + ", ".join(BENCHMARKS))
    bsub = p.add_subparsers(dest="benchmark", required=True)
    if chosen is not None and chosen[:1] != ["bench"]:
        return
    for name in BENCHMARKS:
        if chosen is not None and len(chosen) > 1 and chosen[1] != name:
            bsub.add_parser(name)
            continue
        target = f"{BENCH_MODULE}.{name}:run"
        doc = (inspect.getmodule(_function(target)).__doc__ or "").strip().splitlines()
        bp = bsub.add_parser(name, help=doc[0] if doc else None)
        _json_option(bp, "the figures")
        _declare(bp, f"_bench_{name}_arguments", target)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    options = dict(vars(args))
    for key in ("command", "benchmark", "json", "_target"):
        options.pop(key, None)
    function = _function(args._target)
    if "json" in inspect.signature(function).parameters:  # it prints less for a JSON reader
        options["json"] = args.json
    try:
        result = function(**options)
    except ValueError as e:
        message = " ".join(str(e).split())  # one line, whatever the message holds
        print(f"vf-drake {args.command}: error: {message}", file=sys.stderr)
        return 2
    if args.json and result is not None:
        print(json.dumps(_finite(result), default=_to_json))
    # a run that ended in a fault (vf-drake hardware): its exit code and the reason
    code = result.get("exit_code", 0) if isinstance(result, dict) else 0
    if code:
        print(f"vf-drake {args.command}: {result.get('exit_reason', 'failed')}", file=sys.stderr)
    return int(code)


def _finite(x):
    """x with every non-finite float replaced by None (JSON has no NaN)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _to_json(x):
    import numpy as np  # only for a result that holds numpy values

    if isinstance(x, np.generic):
        return _finite(x.item())
    if isinstance(x, np.ndarray):
        return _finite(x.tolist())
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


if __name__ == "__main__":
    sys.exit(main())
