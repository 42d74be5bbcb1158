# exo-lbd parameters: one section per stage; every stage depends on its whole section.
# SI units and radians unless a key says _deg. Validated at load by pipeline.config.

seed: 20190411

subject:                     # the demonstrating volunteer (paper 2.6.1)
  subject_id: volunteer-01
  upper_arm_m: 0.33
  forearm_m: 0.30

limits:                      # joint ranges [deg], order sAA, sFE, sIE, eFE, wPS
  mechanical_deg:            # paper 2.1.1; wPS: wrist module
    sAA: [-90.0, 0.0]
    sFE: [-90.0, 0.0]
    sIE: [-75.0, 25.0]
    eFE: [0.0, 120.0]
    wPS: [-100.0, 100.0]
  physiological_deg:         # used by PhJL (eq. 35)
    sAA: [-95.0, 10.0]
    sFE: [-110.0, 10.0]
    sIE: [-80.0, 35.0]
    eFE: [-5.0, 140.0]
    wPS: [-95.0, 95.0]
  velocity_deg_s:            # planner output limit per joint
    sAA: 180.0
    sFE: 180.0
    sIE: 180.0
    eFE: 240.0
    wPS: 300.0

sim: {}
protocol: {}
ingest: {}
segment: {}
fit: {}
train: {}
evaluate: {}
export: {}

rerun:
  enabled: true
  sample_trials_per_task: 2
  application_id: exo-lbd
