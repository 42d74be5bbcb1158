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
