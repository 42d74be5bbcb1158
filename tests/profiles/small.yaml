# Small profile for the end-to-end DVC tests: the whole pipeline in a few minutes on 2 cores.
protocol:
  repetitions: 2
  positions_per_task: 8
  eval_counts: {drink: 12, pour: 6, shap: 6}
  gca: {arm_min_m: 0.30, arm_max_m: 0.38, step_m: 0.04}
fit:
  sweep_kernels: [5, 20]
train:
  lm: {max_iter: 60, restarts: 1}
  adam: {lr: 0.01, max_epochs: 300, patience: 100}
evaluate:
  timing_repeats: 5
  timing_budget_s: 0.2
export:
  parity_jobs: 1             # the e2e tests run two at a time on 2 cores
