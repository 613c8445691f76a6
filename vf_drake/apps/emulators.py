"""`vf-drake emulate-krc` and `vf-drake emulate-haptic`: the reference peers of
vf_drake.hardware.emulators run from the command line, their statistics printed.

    run_emulate_krc(duration=20.0)                    # a KRC speaking FRI 1.0 to the remote
    run_emulate_haptic(duration=20.0, path="default") # a device playing the scenario's task
"""

from __future__ import annotations

import signal

import numpy as np

from vf_drake.hardware.emulators import (
    HapticEmulator,
    HapticEmulatorConfig,
    KrcEmulator,
    KrcEmulatorConfig,
)
from vf_drake.scenario import Scenario, load_scenario
from vf_drake.systems.master import to_master_frame
from vf_drake.task import make_mapping, scripted_path_motion
from vf_drake.trocar import BUTTON_DEADMAN


def run_emulate_krc(**options) -> dict:
    """Run a KRC emulator (options: the fields of KrcEmulatorConfig) and print its statistics."""
    config = KrcEmulatorConfig(**options)
    if not config.duration > 0:
        raise ValueError("--duration must be > 0")
    emulator = KrcEmulator(config)
    # SIGUSR1: FRI_STOP, the KRC falls back from command to monitor mode (and stays there)
    signal.signal(signal.SIGUSR1, lambda *_: emulator.fall_back_event.set())
    return _run("KRC emulator", emulator, f"cycle {config.cycle * 1e3:g} ms")


run_emulate_krc.options = KrcEmulatorConfig  # the dataclass of its **options (and their defaults)


def path_samples(scenario: Scenario):
    """The scenario's scripted task (approach, then trace the target path) as master samples in M:
    (t, position, buttons), the deadman pressed throughout."""
    t, p_B = scripted_path_motion(scenario)
    return t, to_master_frame(make_mapping(scenario), p_B), np.full(len(t), BUTTON_DEADMAN)


def run_emulate_haptic(*, path: str | None = None, **options) -> dict:
    """Run a haptic device emulator (options: the fields of HapticEmulatorConfig) and print its
    statistics; path: play that scenario's scripted task instead of the circle."""
    config = HapticEmulatorConfig(**options)
    if not config.duration > 0:
        raise ValueError("--duration must be > 0")
    samples = path_samples(load_scenario(path)) if path else None
    return _run("haptic emulator", HapticEmulator(config, samples=samples), f"{config.rate:g} Hz")


run_emulate_haptic.options = HapticEmulatorConfig  # the dataclass of its **options


def _run(title: str, emulator, rate: str) -> dict:
    """Run an emulator until its duration (or Ctrl-C) and print its statistics."""
    c = emulator.config
    print(f"{title} at {emulator.address[0]}:{emulator.address[1]} -> {c.remote_host}:{c.remote_port}, "
          f"{rate}, {c.duration:g} s", flush=True)
    # Ctrl-C (SIGINT) or SIGTERM ends the run early, with its statistics (a stop of the loop,
    # not an exception through it)
    previous = {sig: signal.signal(sig, lambda *_: emulator.stop())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        stats = emulator.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print(f"{title} statistics:")
    for k, v in stats.items():
        if isinstance(v, float):
            v = f"{v:.4g}"
        elif isinstance(v, list) and len(v) > 10:  # e.g. the misses' times: --json has them
            v = f"{len(v)} entries"
        print(f"  {k}: {v}")
    return stats
