"""Stage `evaluate`: the paper's comparative analysis (CA) and GCA-sim.

params, stage, methods (the table of evaluated methods: the DMP planner and the baselines),
baselines (IK inverse Jacobian, IK swivel angle), indices (the paper's performance indices,
eqs 27–36), report (``report.md``).
"""

__all__ = [
    "baselines",
    "errors",
    "indices",
    "methods",
    "params",
    "report",
    "stage",
]
