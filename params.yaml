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

sim:                         # simulated volunteer + rig (pipeline/simulate)
  n_jobs: 2
  formats: [ros1, ros2_sqlite3, ros2_mcap]   # NESM log format = formats[trial index % 3]
  truth_rate_hz: 100.0
  nesm_epoch_s: 1555000000    # NESM clock at the first trial's start
  trial_spacing_s: 120
  topics:
    joint_states: /nesm/joint_states
    events: /nesm/events
    object_pose: /optitrack/{object}/pose
    imu_forearm: /imu/forearm
    imu_hand: /imu/hand
  motor:                     # pipeline/simulate/motor.py documents the models and sources
    fitts_a_s: 0.45          # movement time T = a + b log2(1 + D/W)  (Fitts / MacKenzie)
    fitts_b_s: 0.16
    target_width_m: 0.04
    duration_cv: 0.06
    curvature: 0.04          # upward bow of the hand path / reach distance
    curvature_cv: 0.15       # repetition-to-repetition scatter of the bow
    curvature_direction_sd_deg: 10.0
    endpoint_sd_m: 0.003
    swivel_sd_deg: 1.5
    swivel_grid: 721
    limit_margin_deg: 5.0
    orientation_tolerance_deg: 5.0       # hand axis of eqs 29-30 this close to +y where the ranges allow
    orientation_limit_margin_deg: 1.0    # ... using the ranges up to this from their ends
    still_s: 1.2
    grasp_pause_s: 0.35
    release_pause_s: 0.30
    drink_pause_s: 1.0
    pour_pause_s: 1.2
    pause_cv: 0.15
  timing:                    # every stream
    jitter_s: 0.0002
    latency_s: [0.0002, 0.002]
    drop_rate: 0.005
    duplicates_per_stream: [0, 3]
  nesm:
    rate_hz: 200.0
    encoder_counts: 16384    # 2^14 per revolution
    position_noise_rad: 0.0002
    velocity_noise_rad_s: 0.01
    effort_sd_nm: 0.03
    event_latency_s: [0.02, 0.15]
  tracker:
    rate_hz: 30.0
    noise_m: 0.0005
  imu:
    rate_hz: 100.0
    clock_offset_s: 0.5
    clock_drift_ppm: 50.0
    lead_s: 0.6
    mount_nominal_deg:       # sensor->segment rotation, xyz Euler [deg]
      forearm: [0.0, 0.0, 90.0]
      hand: [0.0, 0.0, -90.0]
    mount_error_deg: 3.0
    forearm_position: 0.7
    heading_drift_deg_min: 3.0
    heading_offset_sd_deg: 2.0
    disturbance_per_min: 2.0
    disturbance_deg: [5.0, 20.0]
    disturbance_decay_s: [0.5, 3.0]
    orientation_noise_deg: 0.3
    gyro_noise_rad_s: 0.01
    gyro_bias_rad_s: 0.01
    accel_noise_m_s2: 0.05
protocol:                    # scene and protocol (paper 2.6.1, Figure 9); base frame, metres
  repetitions: 5
  subjects: 1                # demonstrating volunteers (all with `subject`'s arms; docs/scale.md)
  positions_per_task: null   # small profile: keep this many positions per task
  tasks: [drink, pour, shap]
  table_z_m: -0.32
  mouth_m: [0.36, 0.16, 0.14]
  rest_m: [0.34, -0.10, -0.30]
  head_m: [0.05, 0.20, 0.25]
  grasp_offset_m:            # wrist relative to the object's base when grasped (z: grasp height)
    glass: [-0.02, -0.04, 0.07]
    bottle: [-0.02, -0.04, 0.09]
    sphere: [0.0, 0.0, 0.08]
    target: [0.0, 0.0, 0.08]
  pour:
    offset_m: [-0.02, -0.07, 0.16]
    azimuth_deg: {lo: 16.0, hi: 24.0}
    tilt_rad: {lo: 0.6, hi: 0.9}   # from the near to the far workspace edge (sim.trial.pour_tilt) ...
    tilt_sd_rad: 0.02              # ... plus this repetition scatter
  shap:
    move_azimuth_deg: {lo: 10.0, hi: 22.0}
    move_distance_m: {lo: -0.04, hi: 0.04}
  workspace:
    distance_m: {lo: 0.43, hi: 0.53}
    azimuth_deg: {lo: -18.0, hi: 18.0}   # lateral-near corner: Kim's optimum needs sFE > 0
    eval_margin_m: 0.01
    eval_margin_deg: 2.0
    # Objects only where the volunteer and every gca arm can bring the scored hand axis
    # (1-1, 2-1 palm normal; 3-1, 3-2 thumb side) within orientation_deg of +y_B inside the
    # joint ranges: eq. 36's pi/12 less 1 deg (Figure 9: the workspace reached in the tasks)
    orientation_feasible: true
    orientation_deg: 14.0
    feasibility_swivel_grid: 180   # 2 deg steps; a grid only overestimates the error: kept = feasible
  train_counts: {drink: 41, pour: 15, shap: 25}
  eval_counts: {drink: 238, pour: 75, shap: 125}
  tracker_to_base:           # p_base = R(rpy) p_tracker + t
    translation_m: [0.85, -0.60, -1.05]
    rpy_deg: [90.0, 0.0, 180.0]
  gca: {arm_min_m: 0.30, arm_max_m: 0.38, step_m: 0.02}
ingest:                      # bags + MCAP in, clean trials out (pipeline/ingest)
  rate_hz: 100.0             # uniform output grid
  max_gap_s: 0.1             # longer gaps between samples are flagged (column `gap`)
  max_quarantine_fraction: 0.05
  n_jobs: 2
  joint_names: [sAA, sFE, sIE, eFE]
  objects: [glass, bottle, sphere, target]
  topics:
    joint_states: /nesm/joint_states
    events: /nesm/events
    object_pose: /optitrack/{object}/pose
    imu_forearm: /imu/forearm
    imu_hand: /imu/hand
  msgtypes:
    joint_state: [sensor_msgs/msg/JointState, sensor_msgs/JointState]
    string: [std_msgs/msg/String, std_msgs/String]
    pose: [geometry_msgs/msg/PoseStamped, geometry_msgs/PoseStamped]
    imu: [sensor_msgs/msg/Imu, sensor_msgs/Imu]
  manifest:                  # checked before any work (docs/recordings.md)
    file: trials.csv
    columns: [trial_id, subject_id, upper_arm_m, forearm_m, task, position_index, repetition,
              nesm_path, imu_path]
    upper_arm_range_m: [0.15, 0.60]   # a human arm; outside: a typo or a unit slip
    forearm_range_m: [0.15, 0.60]
  tracker_to_base:           # p_base = R(rpy) p_tracker + t; the rig's calibration
    translation_m: [0.85, -0.60, -1.05]
    rpy_deg: [90.0, 0.0, 180.0]
  imu:
    still_s: 0.8             # initial still pose used for alignment and gyro bias
    forearm_axis_in_hand_sensor: [0.0, 0.0, 1.0]   # nominal: sign of the axis found
    still_pose_wps: palm_down   # calibration pose: palm on the table (eq. 24)
    angle_meas_std_deg: 2.0
    rate_meas_std_deg_s: 1.0
    rate_process_std_deg_s2: 400.0
    bias_process_std_deg_s: 0.05
    innovation_gate_sigma: 4.0
    kalman_backend: numpy    # filterpy = the reference implementation (same numbers, slower)
  clock:
    grid_hz: 200.0
    max_offset_s: null       # null: any offset at which the IMU log covers the trial; or a bound [s]
    max_drift_ppm: 500.0     # consumer IMUs drift up to a few hundred ppm; a steeper slope is noise
    window_s: 4.0
    max_local_lag_s: 0.02
    min_correlation: 0.6
  verify_samples: 3          # bulk decoders checked against the libraries' on this many msgs
  plausibility:              # finite but impossible samples quarantine a trial (ingest/plausibility.py)
    joint_margin_deg: 5.0    # encoder angles beyond limits.mechanical_deg by more than this
    max_joint_speed_deg_s: 600.0   # |velocity| and |dq/dt| above this are not arm motion
    step_tolerance_deg: 0.5  # |dq - trapezoid(velocity) dt| per sample step (clean: < 0.2)
    velocity_tolerance_deg_s: 60.0 # |v - central difference of q| (clean: < 20)
    consistency_max_dt_s: 0.05     # longer steps (gaps) are checked by the jump rule only
    velocity_window_s: 0.01        # span of the velocity rule's central difference (>= 1 sample each side)
    imu_gyro_range_deg_s: 2000.0   # Xsens MTw Awinda full range (User Manual MW0502P)
    imu_accel_range_m_s2: 160.0    # Xsens MTw Awinda full range, 16 g
    quaternion_norm_tolerance: 1.0e-3
    max_object_speed_m_s: 5.0      # tracked objects are carried by the hand
    max_reorder_s: 0.02      # stamps may arrive out of order by this much (transport)
    max_latency_jitter_s: 0.5      # log time - stamp this far from its median: corrupt stamp
segment:                     # subtask segmentation (pipeline/segment)
  speed_joints: [sAA, sFE, sIE, eFE]   # joint-space speed from the NESM encoders (wPS is IMU-derived)
  smooth_window_s: 0.25      # Savitzky-Golay window of the speed [s]
  on_fraction: 0.1           # hysteresis: motion on above this fraction of the trial's peak speed
  off_fraction: 0.04         # ... off below this fraction (or noise_factor x the still noise)
  noise_factor: 5.0
  edge_lo: 0.05              # band of each edge (fractions of the motion's peak) fitted for onset/offset;
  edge_hi: 0.25              # 0.1-0.4 missed fast rest-to-grasp onsets by 150 ms (p95 118 ms; 18 ms at 0.05-0.25, 11.5 -> 17.9 ms on the former demonstrator)
  min_peak_fraction: 0.15    # motions with a lower peak are blips
  min_dwell_s: 0.08          # shorter pauses join two motions
  min_motion_s: 0.25         # shorter motions are noise bursts
  event_margin_s: 0.2        # event windows widened by this (> the trigger latency) when assigning motions
  n_jobs: 2
fit:                         # DMP fit (pipeline/fit, pipeline/core/dmp.py): eqs 1-12
  n_kernels: 20
  allocation: critical       # critical (eqs 5-9) | uniform (Ijspeert) | uniform_eq7 (eqs 5-9, no critical points)
  alpha_q: 25.0
  beta_q: 6.25               # alpha_q / 4: critically damped
  alpha_x: 4.6               # phase at the subtask's end x(1) = exp(-alpha_x) = 0.01
  alpha_z: 0.8               # eq. 6 depth of the dip at each critical point
  beta_z: 50.0               # eq. 6 sharpness of the dip [1 / normalised time^2]
  gamma_z: 0.3               # eq. 7
  delta_z: 0.001             # eq. 7 minimum width [normalised time]
  v_floor: 0.05              # V_c clipped below (overlapping dips)
  uniform_overlap: 0.5       # uniform: kernel value at the neighbour's centre
  critical_kinds: [velocity_zero, motion_ends]   # also: acceleration_peak
  hysteresis: 0.1            # velocity sign needs |v| above this fraction of its peak
  min_prominence_deg: 0.5    # smaller excursions are not reversals
  rest_fraction: 0.02        # |v| below this fraction of its peak = at rest
  acc_prominence: 0.3
  pool_bandwidth: 0.03       # pooling critical points over demonstrations [normalised time]
  pool_min_support: 0.3      # kept when shared by this many points per demonstration
  smooth_window_s: 0.11      # Savitzky-Golay window for q, dq, ddq [s]
  polyorder: 3
  mode_threshold: 0.2        # amplitude mode when |g - q0| < this x range in any demonstration
  grid_samples: 1001         # normalised-time grid of the reconstruction
  sweep_kernels: [5, 10, 15, 20, 25, 30]
  n_jobs: 2
train:                       # networks + Levenberg-Marquardt (paper 2.3.2.2-2.3.2.3)
  hidden: 10                 # M sigmoid hidden neurons per network (Figure 4)
  init_scale: 0.5            # std of the initial weights (normalised inputs)
  goal_weight: 100.0         # loss weight of Q vs each of the N DMP weights (N: equal halves); 100 had
                             # the best validation goal error of 9 variants on 2 worlds (docs/generalisation.md)
  torch_threads: 1           # single-threaded solve: bit-identical, shares the CPU
  split: {train: 0.70, val: 0.15, test: 0.15, train_extremes: true, anchors: 0}   # grouped by (task, position)
  lm:                        # eqs 13-18, Nielsen/Lourakis damping update
    max_iter: 300            # N_MAX
    eps_grad: 1.0e-9         # eps1 on max |J^T eps|
    eps_step: 1.0e-10        # eps2 on |delta| / |p|
    mu_init: 1.0e-3          # mu0 = mu_init * max diag(J^T J)
    patience: 25             # early stop: accepted steps without a better validation loss
    restarts: 8              # seeded restarts, each early-stopped on validation
    combine: average         # average: the restarts' mean (one net of restarts x hidden) | best
    weight_decay: 0.0        # ridge on every parameter (0: plain least squares, the paper's)
    sample_block: 64         # samples per block of the J^T J sums: flat memory at any size; 64 was fastest of 32-4096 at 4x
    regularisation: early_stopping  # | bayesian: MacKay evidence (trainbr), an alpha per group (hidden, goal, DMP), no early stop
    bayes_tolerance: 1.0e-4  # bayesian: stop when gamma, E_D, E_W change < this (relative) over 5 accepted steps
  adam: {lr: 0.01, max_epochs: 3000, patience: 300}   # comparison only
  reference_gp: {enabled: true, optimizer_restarts: 2}   # comparison only: a GP of the goal, same split and scoring
  rerun_test_trials: 3       # test trials per task recorded in reports/rerun/train.rrd

planner:                     # the runtime planner (pipeline/planner), used by train, evaluate, export
  rate_hz: 1000.0            # controller grid of the runtime planner
  settle_fraction: 0.3       # after t = tau the plan goes on 0.3 tau, forcing off: it ends at rest
  zero_start_acceleration: true  # plans start at zero acceleration for any start/goal; false: eq. 1 as printed
  time_scale:                # slow a subtask (tau x c, c >= 1) to keep its plans inside the NESM limits
    enabled: true            # c calibrated by train on its training positions x the GCA arms
    margin: 0.9              # calibration plans may use this share of the velocity/acceleration limits
    max_scale: 2.0           # at most this much slower than demonstrated
    interior_per_task: 100   # and calibrated on 100 positions per task inside the training hull
  adaptation:                # anthropometry adaptation (Figure 5; docs/generalisation.md)
    loops: 2
    mode: swivel             # swivel: in-range posture on P_d nearest Q over the swivel angle (default)
                             # | output: Q += J+ e (clamped Newton) | input: P_in += e (paper figure)
    damping_m: 1.0e-4        # damping of the pseudo-inverse (output, input)
    respect_limits: true     # goals kept inside limits.mechanical_deg
    reach_tolerance_m: 0.010 # a goal missing P_d by more is refused: 'unreachable' (paper: < 10 mm)
    swivel: {grid: 180, levels: 3, points: 21}   # 2 deg grid, then 0.2, 0.02, 0.002 deg
    range_guard: true        # shrink a joint's DMP shape just enough to keep its plan in range
  rest_posture_deg: null     # rest joints sAA..wPS [deg]; null = median demonstrated start

executability:               # executable on the NESM (pipeline/planner/executability.py)
  end_speed_rad_s: 0.01      # ends at rest: every joint slower than this at the last sample
  start_tolerance_rad: 1.0e-6  # first sample = the current joints
  limit_tolerance: 1.0e-9    # rounding slack on range, velocity and torque checks
  acceleration_deg_s2: [5000.0, 5000.0, 5000.0, 5000.0, 5000.0]   # the envelope's (export)
  sea_peak_nm: [60.0, 60.0, 30.0, 30.0]   # sAA, sFE, sIE, eFE peak torques (paper 2.1.1)
  wps_peak_nm: null          # wrist module: not in the paper (unbounded)
  body_mass_kg: 75.0         # de Leva (1996) segment masses scale with it (assumption)
  exo:                       # exoskeleton links sAA..wPS: ASSUMED placeholders, not NESM data
    mass_kg: [1.5, 1.0, 1.2, 0.4, 0.6]
    com_offset_m: [[0.0, -0.12, 0.0], [0.0, -0.08, 0.0], [0.0, -0.06, 0.0], [0.0, 0.0, 0.0],
                   [0.0, 0.0, 0.02]]
    com_fraction: [0.0, 0.15, 0.75, 0.5, 0.3]
    inertia_diag_kg_m2: [[4.0e-3, 2.0e-3, 4.0e-3], [3.0e-3, 3.0e-3, 2.0e-3],
                         [8.0e-3, 8.0e-3, 2.0e-3], [3.0e-3, 3.0e-3, 5.0e-4],
                         [1.0e-3, 1.0e-3, 1.0e-3]]

evaluate:                    # CA + GCA-sim, baselines, indices (paper 2.4, 2.6.2)
  ca_subject:                # CA subject (paper 2.6.2.1: 30 cm / 30 cm)
    upper_arm_m: 0.30
    forearm_m: 0.30
  rate_hz: 1000.0            # baseline grid and Euler step of eq. 26 [Hz]
  duration_s: null           # D of eq. 19 [s]; null = each subtask's DMP tau
  ik_gain_position: 20.0     # K of eq. 26, wrist rows [1/s]
  ik_gain_orientation: 20.0  # K of eq. 26, palm rows [1/s]
  ik_max_condition: 1.0e+6   # cond(J_A) above this = singular (reported)
  swivel_deg: 30.0           # gamma fixed a priori (2.4.1); 0 elbow down, > 0 lateral
  pour_pronation_deg: 43.0   # nominal 2-2 palm target (IK baselines): pronation from palm-left
  mouth_palm: null           # 1-2 palm target for every planner; null = the demonstrated one
  glass_height_m: 0.12       # glass rim above its base, for eq. 31's printed x-z reading (assumed)
  adaptation_loops: [0, 1, 2]  # the DMP planner also evaluated with these adaptation loops
  feasibility_swivel_grid: 720 # swivel steps of the orientation feasibility sweep
  torque_stride: 5           # executability torque at every 5th sample (+ the last)
  bottle_tip_in_hand_m: null # (x_H, y_H, z_H) [m]; null = calibrated from demonstrated pours
  thresholds:                # success, eq. 36 (paper 2.6.2.6)
    position_mm: 15.0
    orientation_deg: 15.0    # pi/12
    pour_position_mm: 30.0   # the glass radius
    pour_tilt_deg: [0.0, 60.0]
    phjl_max: 1.0
  alpha: 0.05                # Wilcoxon family-wise level, Bonferroni-corrected
  timing_repeats: 50         # cycle time: median over this many single plan calls,
  timing_budget_s: 2.0       # or over those that fit in this budget (>= 3) per method/subtask
  gca_subjects_per_batch: 1  # GCA-sim subjects per planner batch
  rerun_cases_per_task: 1    # CA cases per task in reports/rerun/evaluate.rrd (3 arms, 7 views each)
export:                      # frozen planner data/planner/ (pipeline/export)
  workspace_margin_m: 0.03   # objects may lie this far outside the training positions' hull
  max_start_deviation_rad: 0.2  # start joints this far outside the training starts: refused
  upper_arm_range_m: null    # null: the GCA-sim range of data/raw/scene/gca_subjects.parquet
  forearm_range_m: null
  arm_length_margin_m: 0.001 # a tape measure's resolution beyond the trained range
  # thresholds and inertias of the envelope: `limits` + `executability` (the one device model)
  replan_state_stride: 10    # states along the trained plans (every Nth sample) may start a replan
  parity_subjects: 0         # 0: parity on every evaluation x GCA request (~100 s); N: every position
                             # for N GCA subjects only (shortest, longest, between; ~20 s at 3)
  parity_tolerance_rad: 1.0e-9            # C++ runtime vs the pipeline's planner, every request
  parity_velocity_tolerance_rad_s: 1.0e-8
  parity_chunk: 128          # rows per reference call
  parity_jobs: 2             # reference threads (torch kernels release the GIL)
  replan_period_ms: 20.0     # parity's replan set: from the commanded state every 20 ms
  replan_plans_per_batch: 1  # along the first accepted plan of each parity batch
  rerun_positions_per_task: 2

compute:                     # engine of the per-trial work (pipeline/core/compute.py, docs/scale.md)
  backend: local             # local: joblib processes, each stage's n_jobs | dask: a dask.distributed cluster
  scheduler_address: null    # dask: tcp://host:8786 of a running scheduler; null: a LocalCluster here
  connect_timeout_s: 20.0    # dask: give up connecting to scheduler_address after this
  n_workers: 2               # LocalCluster: worker processes (bound to 127.0.0.1)
  threads_per_worker: 1
  dashboard: false           # LocalCluster: serve its dashboard on 127.0.0.1 (a free port)

rerun:
  enabled: true
  sample_trials_per_task: 2
  application_id: exo-lbd
  arm_fps: 12.0              # URDF arm poses per second in the 3-D views (recording size ~ this)

summary:                     # headline figures (reports/summary.json), each beside its target
  figures:
    - {name: ingest_trials_quarantined, file: ingest.json, key: quarantined, op: "==", target: 0}
    - {name: ingest_wps_rmse_deg, file: ingest.json, key: wps_rmse_deg.smoothed, op: "<=", target: 1.0, unit: deg, needs_truth: true}
    - {name: ingest_wps_smoothed_over_raw, file: ingest.json, key: wps_rmse_deg.smoothed_over_raw, op: "<=", target: 0.5, needs_truth: true}
    - {name: ingest_clock_error_ms_max, file: ingest.json, key: clock.alignment_error_ms.max, op: "<=", target: 10.0, unit: ms, needs_truth: true}
    - {name: segment_boundary_error_ms_p95, file: segment.json, key: vs_truth.used.boundary_error_p95_ms, op: "<=", target: 100.0, unit: ms, needs_truth: true}
    - {name: segment_right_count_fraction, file: segment.json, key: vs_truth.used.trials_right_count_fraction, op: "==", target: 1.0, needs_truth: true}
    - {name: fit_rmse_deg_median, file: fit.json, key: rmse_deg_median, op: "<=", target: 0.3, unit: deg}
    # The networks' test goal error against the position mean is judged against the same-run GP
    # reference on the same split, scored by the same code (issue 29: a target no world can be tuned to).
    - {name: train_goal_error_deg_median, file: train.json, key: summary.goal_error_vs_position_mean_deg_median, op: "<=", target: 1.0, relative_to: summary.goal_gp_error_vs_position_mean_deg_median, unit: deg}
    - {name: train_goal_error_deg_p95, file: train.json, key: summary.goal_error_vs_position_mean_deg_p95, op: "<=", target: 1.0, relative_to: summary.goal_gp_error_vs_position_mean_deg_p95, unit: deg}
    # Reported, not judged: against the noise floor, which the protocol's size sets (docs/generalisation.md).
    - {name: train_goal_error_vs_floor_median, file: train.json, key: summary.goal_error_vs_position_mean_deg_median, op: "<=", target: 1.25, relative_to: summary.goal_vs_position_mean_floor_deg_median, unit: deg, counted: false}
    - {name: train_goal_error_vs_floor_p95, file: train.json, key: summary.goal_error_vs_position_mean_deg_p95, op: "<=", target: 1.25, relative_to: summary.goal_vs_position_mean_floor_deg_p95, unit: deg, counted: false}
    # The floor target for the Gaussian-process reference learner on the same split (train.json: goal_reference).
    - {name: train_goal_gp_reference_deg_median, file: train.json, key: summary.goal_gp_error_vs_position_mean_deg_median, op: "<=", target: 1.25, relative_to: summary.goal_vs_position_mean_floor_deg_median, unit: deg, reference: true}
    - {name: train_goal_gp_reference_deg_p95, file: train.json, key: summary.goal_gp_error_vs_position_mean_deg_p95, op: "<=", target: 1.25, relative_to: summary.goal_vs_position_mean_floor_deg_p95, unit: deg, reference: true}
    - {name: train_adaptation_mm_max, file: train.json, key: summary.adaptation_error_mm_max, op: "<=", target: 10.0, unit: mm}
    - {name: train_adaptation_false_refusals, file: train.json, key: summary.adaptation_false_refusals, op: "==", target: 0}
    - {name: dmp_success_ca_pct, file: evaluation.json, key: ca_success_rate.dmp, op: ">=", target: 100.0, unit: "%"}
    - {name: dmp_success_gca_pct, file: evaluation.json, key: gca_success_rate, op: ">=", target: 99.0, unit: "%"}
    - {name: dmp_executable_ca_pct, file: evaluation.json, key: ca_executable_rate.dmp, op: ">=", target: 99.0, unit: "%"}
    - {name: dmp_executable_gca_pct, file: evaluation.json, key: gca_executable_rate, op: ">=", target: 99.0, unit: "%"}
    - {name: export_parity_passed, file: export.json, key: parity.passed, op: "==", target: 1}

paths:                       # where every stage reads and writes; dvc.yaml interpolates these keys
  sim: data/sim              # simulated recordings + trials.csv, scene/, truth/: `simulate` only
  recordings: data/sim       # what ingest reads: data/sim, or the lab's folder (docs/recordings.md)
  interim: data/interim
  segments: data/segments
  fit: data/fit
  models: data/models
  planner: data/planner
  reports: reports
