"""A small synthetic `fit` output (and scene) for the train/planner tests, plus its own checks.

Goals are the swivel IK of the real wrist targets (object + grasp offset, mouth, rest) for the
volunteer's arm, with a swivel angle that varies smoothly over the workspace; DMP weights are
smooth functions of the context. Other test modules import `make_dataset` / `write_dataset`.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from pipeline.core import dmp
from pipeline.core.kinematics import JOINTS, inverse_kinematics_swivel
from pipeline.core.tasks import TASKS, palm_direction

ROOT = Path(__file__).resolve().parents[2]
VOLUNTEER = (0.33, 0.30)
SCENE = {
    "table_z": -0.32,
    "mouth": [0.36, 0.16, 0.14],
    "rest": [0.30, -0.05, -0.25],
    "head": [0.05, 0.20, 0.25],
    "grasp_offset": {"glass": [-0.02, -0.04, 0.07], "bottle": [-0.02, -0.04, 0.09],
                     "sphere": [0.0, 0.0, 0.08], "target": [0.0, 0.0, 0.08]},
    "pour_offset": [-0.02, -0.07, 0.16],
}
TAUS = {"1-1": 1.1, "1-2": 1.3, "1-3": 1.2, "1-4": 1.0, "2-1": 1.2, "2-2": 1.4, "2-3": 1.1,
        "2-4": 1.0, "3-1": 1.2, "3-2": 1.0, "3-3": 1.1}


def _positions(task: str, n: int, rng: np.random.Generator) -> pd.DataFrame:
    """n object placements on the table (fan in front of the right shoulder)."""
    z = SCENE["table_z"]
    u = rng.uniform(size=(n, 2))
    first = np.stack([0.30 + 0.14 * u[:, 0], -0.20 + 0.26 * u[:, 1], np.full(n, z)], 1)
    rows = {"task": task, "position_index": np.arange(n)}
    cols = {o: np.full((n, 3), np.nan) for o in ("glass", "bottle", "sphere", "target")}
    if task == "drink":
        cols["glass"] = first
    elif task == "pour":
        cols["bottle"] = first
        cols["glass"] = first + np.stack([rng.uniform(-0.02, 0.02, n), rng.uniform(0.08, 0.12, n),
                                          np.zeros(n)], 1)
    else:
        cols["sphere"] = first
        cols["target"] = first + np.stack([rng.uniform(-0.03, 0.03, n),
                                           rng.uniform(0.06, 0.10, n), np.zeros(n)], 1)
    for o, v in cols.items():
        for a, col in zip("xyz", v.T, strict=True):
            rows[f"{o}_{a}"] = col
    return pd.DataFrame(rows)


def _wrist_targets(task: str, row: pd.Series) -> dict[str, np.ndarray]:
    obj = {o: np.array([row[f"{o}_{a}"] for a in "xyz"]) for o in TASKS[task].objects}
    out = {o: p + np.array(SCENE["grasp_offset"][o]) for o, p in obj.items()}
    if task == "pour":
        out["pour_point"] = obj["glass"] + np.array(SCENE["pour_offset"])
    out["mouth"] = np.array(SCENE["mouth"])
    out["rest"] = np.array(SCENE["rest"])
    return out


def _goal(wrist: np.ndarray, palm: str) -> np.ndarray:
    gamma = 0.35 + 0.8 * (wrist[1] + 0.05) - 0.5 * (wrist[0] - 0.35)  # smooth swivel law
    direction = palm_direction("left" if palm == "pour" else palm)
    return inverse_kinematics_swivel(wrist, gamma, *VOLUNTEER, direction)


def make_dataset(n_positions: dict[str, int] | None = None, repetitions: int = 2,
                 n_kernels: int = 8, seed: int = 0) -> dict[str, object]:
    """Synthetic basis/dmp/episodes/scene tables in the contracts' layout."""
    n_positions = n_positions or {"drink": 14, "pour": 10, "shap": 12}
    rng = np.random.default_rng(seed)
    consts = dmp.DMPConstants()
    basis = dmp.uniform_basis(n_kernels, consts)
    basis_rows, dmp_rows, episodes, train_pos = [], [], [], []
    for task_id, n in n_positions.items():
        task = TASKS[task_id]
        pos = _positions(task_id, n, rng)
        train_pos.append(pos)
        freq = rng.normal(size=(len(task.subtasks), len(JOINTS), n_kernels, task.context_size))
        phase = rng.uniform(0, np.pi, size=(len(task.subtasks), len(JOINTS), n_kernels))
        for _, row in pos.iterrows():
            targets = _wrist_targets(task_id, row)
            ctx = row[task.context_columns()].to_numpy(float)
            ctx_n = (ctx - np.tile([0.37, -0.07, SCENE["table_z"]], task.context_size // 3)) / 0.1
            for rep in range(1, repetitions + 1):
                trial = f"{task_id}-p{int(row.position_index):02d}-r{rep}"
                noisy = ctx + rng.normal(scale=0.001, size=ctx.shape)
                episodes.append({"trial_id": trial, "task": task_id,
                                 "position_index": int(row.position_index), "repetition": rep,
                                 "subject_id": "volunteer-01", "upper_arm_m": VOLUNTEER[0],
                                 "forearm_m": VOLUNTEER[1],
                                 **dict(zip(task.context_columns(), noisy, strict=True))})
                q_prev = _goal(np.array(SCENE["rest"]), "down")
                for si, st in enumerate(task.subtasks):
                    g = _goal(targets[st.target], st.palm) + rng.normal(scale=0.002, size=5)
                    for ji, joint in enumerate(JOINTS):
                        w = 20 * np.sin(freq[si, ji] @ ctx_n * 0.5 + phase[si, ji])
                        w = w + rng.normal(scale=0.05, size=n_kernels)
                        amplitude_mode = (st.id, joint) == ("1-2", "wPS")
                        k = 0.3 if amplitude_mode else g[ji] - q_prev[ji]
                        dmp_rows.append({
                            "trial_id": trial, "task": task_id,
                            "position_index": int(row.position_index), "repetition": rep,
                            "subtask": st.id, "joint": joint, "q0": q_prev[ji], "g": g[ji],
                            "tau": TAUS[st.id], "mode": "amplitude" if amplitude_mode else "goal",
                            "scale": k, "weights": w.tolist(), "rmse": 1e-3,
                            "critical_points": [],
                        })
                    q_prev = g
        for st in task.subtasks:
            for joint in JOINTS:
                amp = (st.id, joint) == ("1-2", "wPS")
                basis_rows.append({
                    "subtask": st.id, "joint": joint, "n_kernels": n_kernels,
                    "centres": basis.centres.tolist(), "widths": basis.widths.tolist(),
                    "alpha_x": consts.alpha_x, "alpha_q": consts.alpha_q,
                    "beta_q": consts.beta_q, "tau": TAUS[st.id],
                    "mode": "amplitude" if amp else "goal", "amplitude": 0.3 if amp else 0.0,
                    "critical_points": [],
                })
    positions = pd.concat(train_pos, ignore_index=True)
    eval_pos = pd.concat([_positions(t, 6, rng) for t in n_positions], ignore_index=True)
    arms = np.arange(0.30, 0.381, 0.04)
    subjects = pd.DataFrame([{"subject_id": f"gca-{i:02d}", "upper_arm_m": u, "forearm_m": f}
                             for i, (u, f) in enumerate((u, f) for u in arms for f in arms)])
    return {"basis": pd.DataFrame(basis_rows), "dmp": pd.DataFrame(dmp_rows),
            "episodes": pd.DataFrame(episodes), "scene": SCENE, "train_positions": positions,
            "eval_positions": eval_pos, "gca_subjects": subjects}


def small_train_params() -> dict:
    """A fast train section (it replaces params.yaml's; unset keys take the model defaults,
    which equal params.yaml's, tests/core/test_params_defaults.py). goal_weight 1 is what these
    tests always ran with (the model's old default); params.yaml's 100 leaves one synthetic
    adaptation case's worst error unimproved by the loops, which a test asserts."""
    return {"hidden": 6, "goal_weight": 1.0, "lm": {"max_iter": 60, "restarts": 2, "patience": 10},
            "adam": {"max_epochs": 300, "patience": 50}, "rerun_test_trials": 1}


def write_dataset(root: Path, data: dict[str, object] | None = None,
                  train_params: dict | None = None) -> Path:
    """Lay the synthetic inputs and a params.yaml (repo's, train section overridden) in `root`."""
    data = data or make_dataset()
    (root / "data/fit").mkdir(parents=True, exist_ok=True)
    (root / "data/interim/meta").mkdir(parents=True, exist_ok=True)
    (root / "data/sim/scene").mkdir(parents=True, exist_ok=True)
    data["basis"].to_parquet(root / "data/fit/basis.parquet", index=False)
    data["dmp"].to_parquet(root / "data/fit/dmp.parquet", index=False)
    data["episodes"].to_parquet(root / "data/interim/meta/episodes.parquet", index=False)
    (root / "data/sim/scene/scene.json").write_text(json.dumps(data["scene"]))
    for name in ("train_positions", "eval_positions", "gca_subjects"):
        data[name].to_parquet(root / f"data/sim/scene/{name}.parquet", index=False)
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["train"] = train_params if train_params is not None else small_train_params()
    params["planner"]["rate_hz"] = 200.0
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    return root


def copy_dataset(src: Path, dest: Path) -> Path:
    shutil.copytree(src / "data", dest / "data")
    shutil.copy2(src / "params.yaml", dest / "params.yaml")
    return dest


