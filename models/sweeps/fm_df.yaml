# The F_m x d_F sweep of README's "Studies at scale" and notebook 08: eq (9)'s peak force F_m and
# its distance d_F around the paper's F_m = 4 N, d_F = 40 mm, 12 simulated subjects, each in both
# conditions (the fixture on and off), in fast mode (ideal slave), over the first 15 s of the task
# (the 3 s approach, then 12 s along the path; this 2-core machine is shared).
#   vf-drake sweep models/sweeps/fm_df.yaml --out fm_df.parquet
scenario: default
mode: fast
duration: 15.0
subjects: 12
seed: 0
conditions: [vf, no_vf]
grid:
  virtual_fixture.f_max: [1.0, 2.0, 4.0, 6.0]
  virtual_fixture.d_f: [0.01, 0.02, 0.04, 0.08]
