# The default teleoperation scenario (vf_drake/scenario.py documents every field and its units).
# Positions in the robot base frame B [m]. The trocar sits in the phantom's abdominal wall above
# the tissue, so that the 600 mm instrument points down into the cavity and the tip works in the
# middle of the LWR's dexterous workspace.
name: default
robot:
  p_WB: [0.0, 0.0, 0.0]
  tool_length: 0.6
trocar:
  p_BC: [0.50, 0.0, 0.40]
  reference_axis: [0.0, 0.0, -1.0]
  min_depth: 0.02
tissue:
  p_BO: [0.60, 0.0, 0.288]
  half_size: [0.045, 0.10]
  dome_height: 0.008
  control_point_count: 33
virtual_fixture:
  enabled: true
  f_max: 4.0
  d_f: 0.04
  force_scale: 1.0
ik:
  cost: min_space
  params: {eps_theta: 0.2}
  attractor: [-0.10, 0.0, 0.7105]
  obstacles: [[0.30, 0.30, 0.60], [0.30, -0.30, 0.60]]
  velocity_scale: 0.5
rates:
  reference_hz: 250.0
  haptic_hz: 1000.0
master:
  kind: scripted
  scale: 2.0
  rpy_BM_deg: [90.0, 0.0, 90.0]
  duration: 66.0
  approach_time: 3.0
# The plant (Drake's MultibodyPlantConfig): the 1 ms step is set here only; the station's
# controller and interpolation run at it.
plant_config:
  time_step: 0.001
  contact_model: hydroelastic_with_fallback
  discrete_contact_approximation: lagged
  use_sampled_output_ports: false
# The station's joint controller by its driver config type (default InverseDynamicsDriver, or
# e.g. `station: {driver: !JointImpedanceDriver {}}`).
# Drake's SimulatorConfig: the diagram has no continuous state, so the Simulator steps from event
# to event and the integrator's settings do not change a run.
simulator_config:
  publish_every_time_step: false
