"""One Drake LeafSystem per block of Fig. 1, thin shells over the core modules.

  master.py              ScriptedMaster, ReplayMaster (the master interface: outputs position [M],
                         psi, buttons; input force [M]), the master CSV
  surgeon.py             SimulatedSurgeon: vf_drake.surgeon's hand model as a master
  meshcat_master.py      MeshcatMaster: the master driven from the browser (sliders, keys, gamepad)
  teleop_mapping.py      TeleopMapping, ConditionedMaster: run-time scale, rate limit and tremor
                         filter between any master and the trocar block
  supervisor.py          Supervisor: the teleoperation state machine (DISABLED, ALIGNING, ENABLED,
                         CLUTCHED, HOLD, FAULT) at the haptic rate
  trocar.py              TrocarSystem: eq (1), scale and registration (follows in ENABLED only)
  inverse_kinematics.py  InverseKinematicsSystem: the redundancy resolver at the reference rate
  position_control.py    ReferenceInterpolator (RampPlanner + Drake's LinearSystem) and the joint
                         controller of the simulated station (Drake's InverseDynamics, a PID)
  forward_kinematics.py  ForwardKinematicsSystem: measured joints -> tip pose (the stations'
                         lwr.tip_pose_measured); TipPosition: the pose's translation
  surface_generator.py   SurfaceGeneratorSystem: closest point with a warm-start hint in state
  virtual_fixture.py     VirtualFixtureSystem: eq (9) in B, rotated and scaled into M
  forbidden_region.py    ForbiddenRegionSystem: the tip reference kept above the surface and
                         within the workspace (vf_drake.fixtures.ForbiddenRegion)
  guard.py               JointGuard (the final joint command), ForceGuard (the force to the master)
  contracts.py           CONTRACTS: the port contract of each replaceable block (check_block, and
                         BlockContract.declare to write a system against it)

Blocks take plain objects through their constructors, never the scenario or the diagram (layer 2
of DESIGN.md); vf_drake.masters builds the masters from a scenario, and
`vf_drake.diagram.build_teleop_diagram` wires them (its docstring has the port table).
"""
