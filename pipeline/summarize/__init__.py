"""Stage `summarize`: the dozen headline figures of a run, each beside its target, in one file.

params, stage, headline (pure: metrics files → figures with target and pass/fail). Its output,
``reports/summary.json``, is the first metrics file in `dvc.yaml`, so `dvc exp show` and
`dvc metrics diff` lead with what a data scientist compares across runs and worlds.
"""

__all__ = [
    "errors",
    "headline",
    "params",
    "stage",
]
