"""Applications (layer 4): the work behind `vf-drake simulate | replay | hardware | emulate-krc |
emulate-haptic`, as keyword-argument functions (their options are declared in vf_drake/cli.py).

  simulate.py   simulate(scenario, ...), replay(log_file, meshcat), run_simulate, run_replay
  hardware.py   run_hardware: the teleoperation diagram on a real LWR 4+ and haptic master
  emulators.py  run_emulate_krc, run_emulate_haptic: the reference peers of the two protocols
"""
