# Simulated worlds the planner must hold in (issue 16): each is a set of params overrides of
# params.yaml, run as a DVC experiment (`make worlds` → python -m pipeline worlds). Volunteer arm
# lengths span upper 0.28–0.36 m and forearm 0.25–0.33 m; NESM rates 100–1000 Hz; IMU noise and
# clock drift ×0.5–×3; drops up to 3 %; shorter and longer pauses; other seeds.
worlds:
  - name: default
    description: the embedded default (volunteer 0.33/0.30 m, NESM 200 Hz)
    set: {}
  - name: short-arms-fast-rig
    # The default workspace puts wrist targets up to 0.53 m from the shoulder: this volunteer's
    # whole reach, so simulate refuses (no swivel angle inside the joint ranges). The lab places
    # the objects within the volunteer's reach: hi = 0.48 m, 0.9 x the reach.
    description: small volunteer (objects within 0.9 x its reach), NESM at 1 kHz, half the IMU noise, short pauses
    set:
      seed: 7
      subject.upper_arm_m: 0.28
      subject.forearm_m: 0.25
      protocol.workspace.distance_m.hi: 0.48
      sim.nesm.rate_hz: 1000.0
      sim.imu.orientation_noise_deg: 0.15
      sim.imu.gyro_noise_rad_s: 0.005
      sim.imu.clock_drift_ppm: 25.0
      sim.motor.grasp_pause_s: 0.2
      sim.motor.release_pause_s: 0.18
  - name: long-arms-slow-rig
    description: tall volunteer, NESM at 100 Hz, 3 % drops, long pauses
    set:
      seed: 11
      subject.upper_arm_m: 0.36
      subject.forearm_m: 0.33
      sim.nesm.rate_hz: 100.0
      sim.timing.drop_rate: 0.03
      sim.motor.grasp_pause_s: 0.6
      sim.motor.release_pause_s: 0.5
      sim.motor.drink_pause_s: 1.6
  - name: noisy-imu-drifting-clock
    description: IMU noise ×3, clock drift ×3, magnetic bursts ×2
    set:
      seed: 23
      sim.imu.orientation_noise_deg: 0.9
      sim.imu.gyro_noise_rad_s: 0.03
      sim.imu.accel_noise_m_s2: 0.15
      sim.imu.clock_drift_ppm: 150.0
      sim.imu.disturbance_per_min: 4.0
  - name: second-volunteer
    description: another volunteer (0.31/0.27 m), NESM 500 Hz, 2 % drops, IMU ×2, short pauses
    set:
      seed: 31
      subject.upper_arm_m: 0.31
      subject.forearm_m: 0.27
      sim.nesm.rate_hz: 500.0
      sim.timing.drop_rate: 0.02
      sim.imu.orientation_noise_deg: 0.6
      sim.imu.gyro_noise_rad_s: 0.02
      sim.imu.clock_drift_ppm: 100.0
      sim.motor.grasp_pause_s: 0.2
      sim.motor.release_pause_s: 0.18
  - name: long-upper-short-forearm
    description: upper arm 0.35 m with forearm 0.26 m, NESM 300 Hz, IMU ×0.5
    set:
      seed: 43
      subject.upper_arm_m: 0.35
      subject.forearm_m: 0.26
      sim.nesm.rate_hz: 300.0
      sim.imu.orientation_noise_deg: 0.15
      sim.imu.clock_drift_ppm: 25.0
      sim.timing.drop_rate: 0.01
  - name: distant-imu-clock
    # Issue 31: a separate IMU logger started by hand, its clock up to a minute off the NESM's
    # and drifting like a consumer crystal, recording from 3 s before to 3 s after each NESM
    # log. On the default ingest settings (a guessed +-1 s window quarantined 19 % of such
    # trials, blaming the motion).
    description: IMU clock up to ±60 s off the NESM's, drift ±300 ppm, logger on 3 s either side; default ingest
    set:
      seed: 53
      sim.imu.clock_offset_s: 60.0
      sim.imu.clock_drift_ppm: 300.0
      sim.imu.lead_s: 3.0
  - name: small-volunteer-default-workspace
    # Issue 31: the 0.29/0.27 m volunteer on the default workspace. At the far pour position
    # p14 the pour point (2-2) of some repetitions leaves no swivel angle inside the ranges;
    # simulate plans every trial first and, orientation_feasible being on, drops that position
    # (simulate.json: workspace.dropped_by_motor_model) instead of stopping mid-run.
    description: volunteer 0.29/0.27 m on the default workspace (simulate keeps the positions every pose allows)
    set:
      seed: 29
      subject.upper_arm_m: 0.29
      subject.forearm_m: 0.27
