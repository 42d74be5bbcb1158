# exo-lbd pipeline: simulate → ingest → segment → fit → train → evaluate → export.
# Every stage is `python -m pipeline <stage>`; its code deps are whole folders (the stage's own,
# `pipeline/core`, `pipeline/planner` where it plans, and `pipeline/cli.py` that dispatches), so
# they cannot drift from the imports (tests/test_layout.py checks every import is covered). Its
# params are the keys `PARAMS` in its stage.py lists (the same test checks). Data paths come from
# params.yaml `paths`, interpolated here, so the commands and the graph agree.
# Recordings are input, never output: `simulate` writes ${paths.sim} only; every other stage
# reads ${paths.recordings}, which is ${paths.sim} for the simulated world or the lab's own
# DVC-tracked folder of real recordings (docs/recordings.md), an output of no stage.
stages:
  # Listed first so that `dvc exp show` and `dvc metrics diff` lead with the headline figures.
  summarize:
    cmd: python -m pipeline summarize
    deps:
      - ${paths.reports}/ingest.json
      - ${paths.reports}/segment.json
      - ${paths.reports}/fit.json
      - ${paths.reports}/train.json
      - ${paths.reports}/evaluation.json
      - ${paths.reports}/export.json
      - pipeline/__init__.py
      - pipeline/__main__.py
      - pipeline/cli.py
      - pipeline/core
      - pipeline/summarize
    params: [seed, summary, rerun, paths]
    outs:
      - ${paths.reports}/rerun/summarize.rrd
    metrics:
      - ${paths.reports}/summary.json:
          cache: false

  simulate:
    cmd: python -m pipeline simulate
    deps:
      - pipeline/__init__.py
      - pipeline/__main__.py
      - pipeline/cli.py
      - pipeline/core
      - pipeline/simulate
    params: [seed, subject, limits, sim, protocol, rerun, compute, paths]
    outs:
      - ${paths.sim}
      - ${paths.reports}/rerun/simulate.rrd
    metrics:
      - ${paths.reports}/simulate.json:
          cache: false

  ingest:
    cmd: python -m pipeline ingest
    deps:
      - ${paths.recordings}
      - pipeline/__init__.py
      - pipeline/__main__.py
      - pipeline/cli.py
      - pipeline/core
      - pipeline/ingest
    params: [seed, limits, ingest, rerun, compute, paths]
    outs:
      - ${paths.interim}
      - ${paths.reports}/rerun/ingest.rrd
    metrics:
      - ${paths.reports}/ingest.json:
          cache: false
      - ${paths.reports}/ingest_quarantine.json:
          cache: false

  segment:
    cmd: python -m pipeline segment
    deps:
      - ${paths.interim}
      - ${paths.recordings}   # truth/boundaries.parquet where it exists (simulated only)
      - pipeline/__init__.py
      - pipeline/__main__.py
      - pipeline/cli.py
      - pipeline/core
      - pipeline/segment
    params: [seed, segment, rerun, compute, paths]
    outs:
      - ${paths.segments}
      - ${paths.reports}/rerun/segment.rrd
    metrics:
      - ${paths.reports}/segment.json:
          cache: false

  fit:
    cmd: python -m pipeline fit
    deps:
      - ${paths.interim}
      - ${paths.segments}/boundaries.parquet
      - pipeline/__init__.py
      - pipeline/__main__.py
      - pipeline/cli.py
      - pipeline/core
      - pipeline/fit
    params: [seed, fit, rerun, compute, paths]
    outs:
      - ${paths.fit}
      - ${paths.reports}/rerun/fit.rrd
      - ${paths.reports}/fit_kernels.csv
    metrics:
      - ${paths.reports}/fit.json:
          cache: false

  train:
    cmd: python -m pipeline train
    deps:
      - ${paths.fit}
      - ${paths.interim}/meta/episodes.parquet
      - ${paths.recordings}/scene
      - pipeline/__init__.py
      - pipeline/__main__.py
      - pipeline/cli.py
      - pipeline/core
      - pipeline/planner
      - pipeline/train
    params: [seed, limits, train, planner, executability, rerun, paths]
    outs:
      - ${paths.models}
      - ${paths.reports}/train_live
      - ${paths.reports}/train_curves
      - ${paths.reports}/rerun/train.rrd
    metrics:
      - ${paths.reports}/train.json:
          cache: false

  evaluate:
    cmd: python -m pipeline evaluate
    deps:
      # The whole folder: scene, trials.csv, and truth/ where the recordings are simulated
      # (the demonstrations are scored against it); a lab's folder has no truth/, and a dep on a
      # file that does not exist would stop `dvc repro`.
      - ${paths.recordings}
      - ${paths.fit}
      - ${paths.models}
      - pipeline/__init__.py
      - pipeline/__main__.py
      - pipeline/cli.py
      - pipeline/core
      - pipeline/planner
      - pipeline/evaluate
    params: [seed, subject, limits, planner, executability, evaluate, rerun, paths]
    outs:
      - ${paths.reports}/report.md
      - ${paths.reports}/figures
      - ${paths.reports}/evaluate_stats.csv
      - ${paths.reports}/eval_positions.csv
      - ${paths.reports}/gca_positions.csv
      - ${paths.reports}/rerun/evaluate.rrd
    metrics:
      - ${paths.reports}/evaluation.json:
          cache: false
      - ${paths.reports}/evaluate.json:
          cache: false

  export:
    cmd: python -m pipeline export
    deps:
      - ${paths.fit}
      - ${paths.models}
      - ${paths.recordings}/scene
      - ${paths.reports}/evaluation.json
      - pipeline/__init__.py
      - pipeline/__main__.py
      - pipeline/cli.py
      - pipeline/core
      - pipeline/planner
      - pipeline/export
      - controller/include
      - controller/src
      - controller/CMakeLists.txt
    params: [seed, subject, limits, planner, executability, export, rerun, paths]
    outs:
      - ${paths.planner}
      - ${paths.reports}/rerun/export.rrd
    metrics:
      - ${paths.reports}/export.json:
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
        reports/train_curves/lm.csv: val_mse
        reports/train_curves/adam.csv: val_mse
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
      NESM + wrist motion planner as a plain, versioned description (manifest.json, the arrays
      in planner.safetensors, SHA256SUMS) that the C++17 runtime in controller/ executes, safety
      envelope included
    labels: [planner, description, safetensors, nesm, exoskeleton]
