# exo-lbd pipeline: simulate → ingest → segment → fit → train → evaluate → export.
# Every stage is `python -m pipeline <stage>`, depends on its whole params section, writes a
# metrics file (cache: false) and a Rerun recording. Multi-column plots are declared at the end.
stages:
  simulate:
    cmd: python -m pipeline simulate
    deps:
      - pipeline/sim
      - pipeline/io/write.py
      - pipeline/stages/simulate.py
      - pipeline/kinematics.py
      - pipeline/tasks.py
      - pipeline/config/sim.py
      - pipeline/config/protocol.py
    params: [seed, subject, limits, sim, protocol, rerun]
    outs:
      - data/raw
      - reports/rerun/simulate.rrd
    metrics:
      - reports/simulate.json:
          cache: false

  ingest:
    cmd: python -m pipeline ingest
    deps:
      - data/raw
      - pipeline/stages/ingest.py
      - pipeline/io/read.py
      - pipeline/io/bulk.py
      - pipeline/io/mcap_chunks.py
      - pipeline/io/trial.py
      - pipeline/io/schema.py
      - pipeline/imu.py
      - pipeline/clock.py
      - pipeline/kinematics.py
      - pipeline/config/ingest.py
    params: [ingest, rerun]
    outs:
      - data/interim
      - reports/rerun/ingest.rrd
    metrics:
      - reports/ingest.json:
          cache: false
      - reports/ingest_quarantine.json:
          cache: false

  segment:
    cmd: python -m pipeline segment
    deps:
      - data/interim
      - data/raw/truth/boundaries.parquet
      - pipeline/stages/segment.py
      - pipeline/segment.py
      - pipeline/dmp.py
      - pipeline/tasks.py
      - pipeline/io/schema.py
      - pipeline/config/segment.py
    params: [seed, segment, rerun]
    outs:
      - data/segments
      - reports/rerun/segment.rrd
    metrics:
      - reports/segment.json:
          cache: false

  fit:
    cmd: python -m pipeline fit
    deps:
      - data/interim
      - data/segments/boundaries.parquet
      - pipeline/stages/fit.py
      - pipeline/dmp.py
      - pipeline/tasks.py
      - pipeline/io/schema.py
      - pipeline/config/fit.py
    params: [seed, fit, rerun]
    outs:
      - data/fit
      - reports/rerun/fit.rrd
      - reports/fit_kernels.csv
    metrics:
      - reports/fit.json:
          cache: false

  train:
    cmd: python -m pipeline train
    deps:
      - data/fit
      - data/interim/meta/episodes.parquet
      - data/raw/scene
      - pipeline/stages/train.py
      - pipeline/nn.py
      - pipeline/split.py
      - pipeline/planner.py
      - pipeline/dmp.py
      - pipeline/kinematics.py
      - pipeline/tasks.py
      - pipeline/config/train.py
    params: [seed, limits, train, rerun]
    outs:
      - data/models
      - reports/train_live
      - reports/train_curves
      - reports/rerun/train.rrd
    metrics:
      - reports/train.json:
          cache: false

  evaluate:
    cmd: python -m pipeline evaluate
    deps:
      - data/raw/scene
      - data/raw/trials.csv
      - data/fit
      - data/models
      - pipeline/stages/evaluate.py
      - pipeline/baselines.py
      - pipeline/metrics.py
      - pipeline/report.py
      - pipeline/planner.py
      - pipeline/dmp.py
      - pipeline/kinematics.py
      - pipeline/tasks.py
      - pipeline/config/evaluate.py
    params: [seed, subject, limits, train, evaluate, rerun]
    outs:
      - reports/report.md
      - reports/figures
      - reports/evaluate_stats.csv
      - reports/eval_positions.csv
      - reports/gca_positions.csv
      - reports/rerun/evaluate.rrd
    metrics:
      - reports/evaluation.json:
          cache: false
      - reports/evaluate.json:
          cache: false

  export:
    cmd: python -m pipeline export
    deps:
      - data/fit
      - data/models
      - data/raw/scene
      - reports/evaluation.json
      - pipeline/export.py
      - pipeline/stages/export.py
      - pipeline/planner.py
      - pipeline/dmp.py
      - pipeline/kinematics.py
      - pipeline/tasks.py
      - pipeline/config/export.py
    params: [seed, subject, limits, train, evaluate, export, rerun]
    outs:
      - data/planner
      - reports/rerun/export.rrd
    metrics:
      - reports/export.json:
          cache: false

plots:
  - reports/fit_kernels.csv:
      title: Median joint reconstruction RMSE [deg] vs kernel count, by allocation
      x: n_kernels
      y: [critical_rmse_deg, uniform_rmse_deg, uniform_eq7_rmse_deg]
  - train_validation_loss:
      title: Validation loss per iteration, Levenberg-Marquardt vs Adam
      x: iteration
      y:
        reports/train_curves/lm.csv: val_loss
        reports/train_curves/adam.csv: val_loss
  - evaluate_ca_position_error:
      title: CA position error per evaluation position [mm]
      template: scatter
      x: position_index
      y:
        reports/eval_positions.csv: [position_err_mm]
  - evaluate_ca_phjl:
      title: CA PhJL and orientation error per evaluation position
      template: scatter
      x: position_index
      y:
        reports/eval_positions.csv: [phjl, orientation_err_rad]
  - evaluate_gca_position_error:
      title: GCA-sim position error per position [mm]
      template: scatter
      x: position_index
      y:
        reports/gca_positions.csv: [position_err_mm]

artifacts:
  exo-lbd-planner:
    path: data/planner
    type: model
    desc: >-
      Frozen NESM + wrist motion planner (torch.export .pt2 and AOTInductor package, safety
      envelope inside), manifest.json and SHA256SUMS
    labels: [planner, torch-export, aotinductor, nesm, exoskeleton]
