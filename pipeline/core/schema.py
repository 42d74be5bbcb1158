"""Table schemas checked at the ingest stage boundary (contracts.md recordings, `data/interim/`).

A schema is an ordered mapping column -> pandas dtype kind (``f`` float, ``i`` integer, ``b``
bool, ``O`` string/object). `check_table` raises `SchemaError` naming the table and columns.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from pipeline.core.errors import SchemaError
from pipeline.core.kinematics import JOINTS

MANIFEST = {
    "trial_id": "O", "subject_id": "O", "upper_arm_m": "f", "forearm_m": "f", "task": "O",
    "position_index": "i", "repetition": "i", "nesm_path": "O", "imu_path": "O",
}

TRIAL = {
    "t": "f",
    **{j: "f" for j in JOINTS},
    **{f"{j}_vel": "f" for j in JOINTS},
    "wPS_raw": "f",
    "wPS_filt": "f",
    "gap": "b",
}

EPISODES = {
    "trial_id": "O", "task": "O", "position_index": "i", "repetition": "i", "subject_id": "O",
    "upper_arm_m": "f", "forearm_m": "f", "n_samples": "i", "duration_s": "f",
    "source_format": "O", "clock_offset_s": "f", "clock_drift_ppm": "f",
}

EVENTS = {"trial_id": "O", "t": "f", "event": "O"}

UNITS = {
    "t": "s", **{j: "rad" for j in JOINTS}, **{f"{j}_vel": "rad/s" for j in JOINTS},
    "wPS_raw": "rad", "wPS_filt": "rad", "gap": "bool",
}


def _kind(series: pd.Series) -> str:
    kind = series.dtype.kind
    if kind in "OSU" or isinstance(series.dtype, pd.StringDtype):
        return "O"
    return kind


def check_table(df: pd.DataFrame, schema: Mapping[str, str], what: str,
                extra: Sequence[str] | None = None, finite: bool = False) -> None:
    """Raise `SchemaError` when `df` misses a column of `schema` or has a wrong dtype kind.

    `extra` lists column-name prefixes allowed beyond the schema (None: anything goes).
    With `finite`, float columns must not hold NaN/inf.
    """
    missing = [c for c in schema if c not in df.columns]
    if missing:
        raise SchemaError(f"{what}: missing columns {missing} (has {list(df.columns)})")
    wrong = []
    for col, kind in schema.items():
        got = _kind(df[col])
        ok = got == kind or (kind == "f" and got in "fi") or (kind == "i" and got in "iu")
        if not ok:
            wrong.append(f"{col}: {df[col].dtype} (expected kind {kind!r})")
    if wrong:
        raise SchemaError(f"{what}: wrong dtypes: {'; '.join(wrong)}")
    if extra is not None:
        unknown = [c for c in df.columns if c not in schema
                   and not any(c.startswith(p) for p in extra)]
        if unknown:
            raise SchemaError(f"{what}: unexpected columns {unknown}")
    if finite:
        import numpy as np

        floats = [c for c, k in schema.items() if k == "f"]
        bad = [c for c in floats if not np.all(np.isfinite(df[c].to_numpy(float)))]
        if bad:
            raise SchemaError(f"{what}: NaN/inf in {bad}")


def read_json_object(path: Path, error: type[Exception] = SchemaError) -> dict[str, Any]:
    """Read a stage input JSON object, raising `error` naming the file when it is missing, not
    valid JSON, or not an object at the top level."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: not found")
    try:
        value = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not valid JSON: {exc}") from exc
    if not isinstance(value, dict):
        raise error(f"{path}: top level must be an object")
    return value


def read_parquet_table(path: Path, columns: list[str], error: type[Exception] = SchemaError,
                       allow_empty: bool = True) -> pd.DataFrame:
    """Read a stage input table, raising `error` naming the file when it is missing, unreadable,
    lacks any of `columns`, or (unless `allow_empty`) has no rows."""
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: not found (run the upstream stages first)")
    try:
        df = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise error(f"{path}: cannot be read as Parquet: {exc}") from exc
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise error(f"{path}: missing columns {missing}")
    if not allow_empty and df.empty:
        raise error(f"{path}: no rows")
    return df
