"""One simulated trial recorded by a rig whose IMU logger has a chosen clock, written to files.

The simulator's own pieces (`pipeline.simulate.trial.simulate_trial`, its writers) with the
IMU clock's offset and drift set exactly instead of drawn: the IMU logger is a separate device,
started by hand, whose clock is `offset_s` ahead of the NESM's (drifting by `drift_ppm`), and
which records from `lead_s` before the NESM log to `lead_s` after it, on its own clock.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from pipeline.core import kinematics as kin
from pipeline.core.params import Limits
from pipeline.simulate import scene as sc
from pipeline.simulate import sensors
from pipeline.simulate import trial as sim_trial
from pipeline.simulate.params import ProtocolParams, SimParams
from pipeline.simulate.writers import ImuLog, write_imu_mcap, write_nesm_log
from tests.helpers.repo import ROOT

PARAMS = yaml.safe_load((ROOT / "params.yaml").read_text())
SIM = SimParams.model_validate(PARAMS["sim"])
PROTOCOL = ProtocolParams.model_validate(PARAMS["protocol"])
_LIMITS = Limits.model_validate(PARAMS["limits"])
LIMITS_RAD = kin.intersect_ranges(_LIMITS.mechanical_deg.as_array_rad(),
                                  _LIMITS.physiological_deg.as_array_rad())
# One position per task in the middle of the default workspace (distance, azimuth of the first
# wrist target); every arm of the default world reaches them.
POSITIONS = {"drink": (0.48, 0.0), "pour": (0.48, -0.12), "shap": (0.48, 0.0)}
FORMATS = ("ros1", "ros2_sqlite3", "ros2_mcap")


def spec(task: str, index: int) -> sim_trial.TrialSpec:
    """The trial of `task` at its `POSITIONS` entry, seeded by `index`."""
    scene = sc.Scene.from_params(PROTOCOL)
    d_range, az_range = sc._ranges(PROTOCOL, margin=False)
    rng = np.random.default_rng([PARAMS["seed"], 9, index])
    rows = sc.task_positions(task, np.array([POSITIONS[task]]), PROTOCOL, scene, rng, az_range,
                             d_range)
    row = rows.iloc[0]
    objects = {o: np.array([row[f"{o}_{a}"] for a in "xyz"]) for o in sc.TASK_OBJECTS[task]}
    return sim_trial.TrialSpec(
        trial_id=f"{task}-i{index:02d}", trial_index=index, task=task, position_index=0,
        repetition=1, subject_id="volunteer-01", upper_arm=PARAMS["subject"]["upper_arm_m"],
        forearm=PARAMS["subject"]["forearm_m"], objects=objects,
        targets=sc.wrist_targets(row, task, scene),
        t0_ns=(SIM.nesm_epoch_s + index * SIM.trial_spacing_s) * 1_000_000_000)


def simulate(task: str, index: int, offset_s: float, drift_ppm: float, lead_s: float = 0.6,
             monkeypatch=None) -> sim_trial.TrialData:
    """Simulate one trial with the IMU clock at exactly (`offset_s`, `drift_ppm`)."""
    draw = sensors.draw_imu_truth

    def fixed(rng, imu, duration):
        return dataclasses.replace(draw(rng, imu, duration), clock_offset_s=offset_s,
                                   clock_drift_ppm=drift_ppm)

    monkeypatch.setattr(sensors, "draw_imu_truth", fixed)
    sim = SIM.model_copy(update={"imu": SIM.imu.model_copy(update={"lead_s": lead_s})})
    try:
        return sim_trial.simulate_trial(spec(task, index), sim, PROTOCOL, LIMITS_RAD,
                                        PARAMS["seed"])
    finally:
        monkeypatch.setattr(sensors, "draw_imu_truth", draw)


def keep_imu(log: ImuLog, keep: slice) -> ImuLog:
    """The IMU log with only the messages `keep` of each stream (a logger stopped early...)."""
    streams = {}
    for seg, s in log.streams.items():
        arrays = {f.name: getattr(s, f.name)[keep] for f in dataclasses.fields(s)
                  if isinstance(getattr(s, f.name), np.ndarray)
                  and getattr(s, f.name).shape[:1] == s.stamp_ns.shape}
        streams[seg] = dataclasses.replace(s, **arrays)
    return dataclasses.replace(log, streams=streams)


def write(root: Path, data: sim_trial.TrialData, trial_id: str, fmt: str,
          imu: ImuLog | None = None) -> dict[str, object]:
    """Write the trial's two logs under `root`; return its manifest row."""
    topics = sim_trial.topics_from_params(SIM)
    nesm_rel = f"nesm/{trial_id}.bag" if fmt == "ros1" else f"nesm/{trial_id}"
    (root / "nesm").mkdir(parents=True, exist_ok=True)
    (root / "imu").mkdir(parents=True, exist_ok=True)
    write_nesm_log(root / nesm_rel, data.nesm, fmt, topics)  # type: ignore[arg-type]
    write_imu_mcap(root / f"imu/{trial_id}.mcap", imu or data.imu, topics)
    return {"trial_id": trial_id, "subject_id": "volunteer-01",
            "upper_arm_m": PARAMS["subject"]["upper_arm_m"],
            "forearm_m": PARAMS["subject"]["forearm_m"], "task": data.plan.task,
            "position_index": 0, "repetition": 1, "nesm_path": nesm_rel,
            "imu_path": f"imu/{trial_id}.mcap"}


def truth(data: sim_trial.TrialData, trial_id: str) -> dict[str, object]:
    """The per-trial truth `pipeline.ingest.stage.process_trial` scores against."""
    clock = data.clock.assign(trial_id=trial_id).set_index("trial_id")
    joints = data.joints
    return {"joints": {trial_id: (joints["t"].to_numpy(), joints["wPS"].to_numpy())},
            "clock": pd.DataFrame(clock)}
