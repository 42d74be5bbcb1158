"""Recordings folders for the manifest and drop-in tests: scene files, manifests, hashes."""

from __future__ import annotations

import csv
import hashlib
import json
from pathlib import Path

import pandas as pd

from pipeline.core.tasks import TASKS, object_columns
from pipeline.ingest.params import MANIFEST_COLUMNS

OBJ_COLS = sorted({c for t in TASKS.values() for c in object_columns(t.objects)})


def write_scene(root: Path, positions_per_task: int = 3) -> None:
    """Minimal protocol files under ``root/scene`` (positions 0..n-1 of every task)."""
    scene = root / "scene"
    scene.mkdir(parents=True, exist_ok=True)
    rows = [{"task": t, "position_index": i, **{c: 0.1 for c in OBJ_COLS}}
            for t in TASKS for i in range(positions_per_task)]
    pd.DataFrame(rows).to_parquet(scene / "train_positions.parquet", index=False)
    pd.DataFrame(rows).to_parquet(scene / "eval_positions.parquet", index=False)
    pd.DataFrame({"subject_id": ["s00"], "upper_arm_m": [0.3], "forearm_m": [0.3]}).to_parquet(
        scene / "gca_subjects.parquet", index=False)
    (scene / "scene.json").write_text(json.dumps({"table_z_m": -0.32}))


def good_row(i: int, task: str = "drink") -> dict[str, str]:
    return {
        "trial_id": f"{task}-p{i:02d}-r1", "subject_id": "volunteer-01", "upper_arm_m": "0.33",
        "forearm_m": "0.3", "task": task, "position_index": str(i % 3), "repetition": "1",
        "nesm_path": f"nesm/{task}-p{i:02d}-r1.bag", "imu_path": f"imu/{task}-p{i:02d}-r1.mcap",
    }


def write_manifest(root: Path, rows: list[dict[str, str]], columns=MANIFEST_COLUMNS,
                   touch_files: bool = True) -> Path:
    """`rows` as ``root/trials.csv`` (cells written verbatim); their recordings as empty files."""
    root.mkdir(parents=True, exist_ok=True)
    path = root / "trials.csv"
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([row.get(c, "") for c in columns])
    if touch_files:
        for row in rows:
            for key in ("nesm_path", "imu_path"):
                rel = row.get(key, "")
                target = root / rel
                if rel and not Path(rel).is_absolute() and ".." not in rel:
                    target.parent.mkdir(parents=True, exist_ok=True)
                    target.touch()
    return path


def sha256_tree(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file under `root` (symlinks as their target text)."""
    out = {}
    for path in sorted(root.rglob("*")):
        rel = str(path.relative_to(root))
        if path.is_symlink():
            out[rel] = "link:" + str(path.readlink())
        elif path.is_file():
            out[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out
