"""The planner as a plain, versioned description: ``manifest.json`` + ``planner.safetensors``.

dmbbo's shape: train in Python, export what a runtime needs to execute the planner, and let the
runtime (``controller/``, C++17) rebuild its step tables at load. Nothing here is a program: the
description holds numbers and the names of the algorithms that use them, so a consumer in any
language can run it, and the same description is what the export's parity checks.

What it holds (docs/artifact.md "The description" lists every array with its shape and unit):

- the networks of every subtask (averaged restarts, stacked over subtask and joint) and their
  input/output scaling;
- the DMP of every (subtask, joint): kernel centres, widths and count, alpha_q, beta_q,
  alpha_x, tau (time scale applied), goal or amplitude mode, n_valid on the controller grid;
  and how the runtime integrates it (RK4 with `ROLLOUT_SUBSTEPS` steps per sample, the forcing
  term off past s = 1, the zero-start-acceleration term);
- the anthropometry adaptation: the reach target map, palm constraints, rest posture, the swivel
  search settings and its algorithm constants (`pipeline.planner.adaptation`);
- the device model (mechanical ranges, velocity, acceleration and torque limits, end-at-rest
  speed, start tolerance, the exoskeleton's link inertias, the human segment table and body
  mass: `pipeline.core.dynamics.device_model_arrays`);
- the trained workspace, arm and start ranges (`pipeline.planner.envelope.Envelope`);
- the status codes.

Arrays are float64 or int64, little-endian, row-major, in one safetensors file (a format with
a stable specification and readers in many languages: an 8-byte header length, a JSON header
naming each tensor's dtype, shape and byte range, then the bytes). The manifest names every
array with its dtype and shape, so a reader checks the file against the manifest and the
manifest against its own schema before using a number.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.core.kinematics import JOINTS
from pipeline.core.tasks import SUBTASKS, TASKS
from pipeline.planner import adaptation
from pipeline.planner.envelope import STATUS, Envelope
from pipeline.planner.errors import PlannerError

SCHEMA = "exo-lbd-planner-description"
SCHEMA_VERSION = "2.0"
MANIFEST_FILE = "manifest.json"
ARRAYS_FILE = "planner.safetensors"
SUMS_FILE = "SHA256SUMS"
# `pipeline.planner.build.rollout_maps_for` integrates every subtask's DMP with RK4 at this
# many steps per controller sample; the runtime must integrate it the same way.
ROLLOUT_SUBSTEPS = 2
# The DMP phase ends at s = 1; past it the forcing term is off (the settle tail).
FORCING_END = 1.0

# Planner buffers copied as they are (float64 unless int64), with their shapes in the manifest's
# dimension names: S subtasks, M hidden units, O network outputs (1 goal + N_max weights).
_PLANNER_ARRAYS: dict[str, tuple[str, ...]] = {
    "W1": ("S", "J", "M", "C"), "b1": ("S", "J", "M"),
    "W2": ("S", "J", "O", "M"), "b2": ("S", "J", "O"),
    "x_mean": ("S", "C"), "x_std": ("S", "C"),
    "y_mean": ("S", "J", "O"), "y_std": ("S", "J", "O"),
    "target_sel": ("S", 3, "C"), "target_off": ("S", 3),
    "adapt": ("S",), "palm_dir": ("S", 3), "palm_fix": ("S",), "palm_axis": ("S",),
    "goal_mode": ("S", "J"), "amplitude": ("S", "J"), "tau": ("S",), "n_valid": ("S",),
    "limits": ("J", 2), "rest_q": ("J",), "velocity_limits": ("J",),
}
_ENVELOPE_ARRAYS: dict[str, tuple[str, ...]] = {
    "context_low": ("S", "C"), "context_high": ("S", "C"), "context_used": ("S", "C"),
    "facet_normals": ("S", "F", "C"), "facet_offsets": ("S", "F"),
    "arm_low": (2,), "arm_high": (2,), "start_low": ("S", "J"), "start_high": ("S", "J"),
    "q_low": ("J",), "q_high": ("J",), "qd_max": ("J",), "qdd_max": ("J",),
    "torque_max": ("J",),
}
_BASIS_ARRAYS: dict[str, tuple[str, ...]] = {
    "basis_centres": ("S", "J", "N"), "basis_widths": ("S", "J", "N"),
    "basis_n_kernels": ("S", "J"), "dmp_constants": ("S", "J", 3),
}
_DEVICE_ARRAYS: dict[str, tuple[Any, ...]] = {
    "device.exo_mass": ("J",), "device.exo_com_offset": ("J", 3),
    "device.exo_com_fraction": ("J",), "device.exo_inertia_diag": ("J", 3),
    "device.segment_mass_fraction": (3,), "device.segment_com_fraction": (3,),
    "device.segment_gyration": (3, 3), "device.hand_length_ratio": (),
    "device.body_mass_kg": (), "device.gravity": (),
}
INT_ARRAYS = frozenset({"n_valid", "basis_n_kernels"})
ARRAY_SHAPES = {**_PLANNER_ARRAYS, **_ENVELOPE_ARRAYS, **_BASIS_ARRAYS, **_DEVICE_ARRAYS}


def _basis_tables(basis_df: pd.DataFrame, subtasks: Sequence[str]) -> dict[str, np.ndarray]:
    """Centres, widths (S, 5, N_max) zero-padded, kernel counts (S, 5) and DMP constants
    (S, 5, 3) = (alpha_q, beta_q, alpha_x) of every (subtask, joint) of `basis_df`."""
    rows = {(r.subtask, r.joint): r for r in basis_df.itertuples(index=False)}
    missing = [(s, j) for s in subtasks for j in JOINTS if (s, j) not in rows]
    if missing:
        raise PlannerError(f"basis.parquet: no row for {missing[:3]}")
    n_max = max(len(rows[s, j].centres) for s in subtasks for j in JOINTS)
    shape = (len(subtasks), len(JOINTS))
    centres, widths = np.zeros((*shape, n_max)), np.ones((*shape, n_max))
    counts = np.zeros(shape, dtype=np.int64)
    constants = np.zeros((*shape, 3))
    for i, s in enumerate(subtasks):
        for j, joint in enumerate(JOINTS):
            r = rows[s, joint]
            n = len(r.centres)
            centres[i, j, :n] = np.asarray(r.centres, float)
            widths[i, j, :n] = np.asarray(r.widths, float)
            counts[i, j] = n
            constants[i, j] = (float(r.alpha_q), float(r.beta_q), float(r.alpha_x))
    return {"basis_centres": centres, "basis_widths": widths, "basis_n_kernels": counts,
            "dmp_constants": constants}


def describe(planner: Any, basis_df: pd.DataFrame, envelope: Envelope,
             device: Mapping[str, np.ndarray], settle_fraction: float,
             zero_start_acceleration: bool) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The description of `planner` behind `envelope`: (manifest core, arrays).

    Parameters
    ----------
    planner : `pipeline.planner.runtime.Planner` (mode ``swivel``: the runtime implements the
        default adaptation only, and refuses to describe another)
    basis_df : ``data/fit/basis.parquet`` (the kernels the planner's maps were built from)
    envelope : the safety envelope (`pipeline.planner.envelope.build_envelope`)
    device : `pipeline.core.dynamics.device_model_arrays` of the device model the envelope's
        torque check uses
    settle_fraction, zero_start_acceleration : ``params.yaml: planner`` (the planner's maps
        were built with them)

    Returns
    -------
    manifest : the JSON-able core of ``manifest.json`` (without files, hashes or provenance)
    arrays : name -> contiguous float64/int64 array, shapes as `ARRAY_SHAPES`
    """
    if planner.mode != "swivel":
        raise PlannerError(f"planner.adaptation.mode {planner.mode!r}: the planner runtime "
                           f"implements the 'swivel' adaptation only")
    subtasks = list(planner.subtasks)
    arrays: dict[str, np.ndarray] = {}
    for name in _PLANNER_ARRAYS:
        value = getattr(planner, name).detach().cpu().numpy()
        arrays[name] = value.astype(np.int64 if name in INT_ARRAYS else np.float64)
    arrays.update(_basis_tables(basis_df, subtasks))
    for name in _ENVELOPE_ARRAYS:
        arrays[name] = np.asarray(getattr(envelope, name), dtype=np.float64)
    for name, value in device.items():
        arrays[f"device.{name}"] = np.asarray(value, dtype=np.float64)
    dims = {"S": len(subtasks), "J": len(JOINTS), "C": arrays["W1"].shape[-1],
            "M": arrays["W1"].shape[2], "O": arrays["W2"].shape[2],
            "N": arrays["basis_centres"].shape[-1], "F": arrays["facet_normals"].shape[1]}
    if dims["O"] < dims["N"] + 1:
        raise PlannerError(f"networks have {dims['O'] - 1} weight outputs for up to "
                           f"{dims['N']} kernels")
    arrays = {k: np.array(v, order="C") for k, v in arrays.items()}  # 0-d stays 0-d
    check_arrays(arrays, dims)
    manifest: dict[str, Any] = {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "joints": list(JOINTS),
        "dims": dims,
        "subtasks": subtasks,
        "subtask_table": {
            s: {"index": i, "task": SUBTASKS[s].task, "description": SUBTASKS[s].description,
                "context_columns": TASKS[SUBTASKS[s].task].context_columns()}
            for i, s in enumerate(subtasks)},
        "time_grid": {"rate_hz": float(planner.rate_hz), "dt_s": 1.0 / float(planner.rate_hz),
                      "t_max_steps": int(planner.n_samples),
                      "n_valid": dict(zip(subtasks, arrays["n_valid"].tolist(), strict=True))},
        "rollout": {
            "integrator": "rk4", "substeps_per_sample": ROLLOUT_SUBSTEPS,
            "forcing_end": FORCING_END, "settle_fraction": float(settle_fraction),
            "zero_start_acceleration": bool(zero_start_acceleration),
            "range_guard": bool(planner.range_guard),
        },
        "adaptation": {
            "mode": planner.mode, "loops": int(planner.loops),
            "reach_tolerance_m": float(planner.reach_tolerance_m),
            "has_rest": bool(float(planner.has_rest) > 0.5),
            "swivel": {"grid": planner.swivel_grid, "levels": planner.swivel_levels,
                       "points": planner.swivel_points},
            "constants": adaptation.search_constants(),
        },
        "envelope": {"end_speed": float(envelope.end_speed),
                     "start_tolerance": float(envelope.start_tolerance),
                     "tolerance": float(envelope.tolerance)},
        "status_codes": {str(bit): {"name": n, "meaning": m} for bit, (n, m) in STATUS.items()},
        "arrays": {name: {"dtype": "int64" if name in INT_ARRAYS else "float64",
                          "shape": list(arrays[name].shape)} for name in sorted(arrays)},
    }
    return manifest, arrays


def check_arrays(arrays: Mapping[str, np.ndarray], dims: Mapping[str, int]) -> None:
    """Every array of `ARRAY_SHAPES` present with its dtype and its shape in `dims`, finite
    where a number must be (the limits may be inf); `PlannerError` naming the first that is
    not."""
    for name, symbols in ARRAY_SHAPES.items():
        if name not in arrays:
            raise PlannerError(f"description: array '{name}' missing")
        value = arrays[name]
        want = tuple(dims[s] if isinstance(s, str) else s for s in symbols)
        dtype = np.int64 if name in INT_ARRAYS else np.float64
        if value.dtype != dtype or value.shape != want:
            raise PlannerError(f"description: array '{name}' is {value.dtype}{list(value.shape)}"
                               f", expected {np.dtype(dtype)}{list(want)}")
        may_be_inf = name in ("qd_max", "qdd_max", "torque_max", "limits", "velocity_limits")
        if not (np.isfinite(value) | (may_be_inf & ~np.isnan(value))).all():
            raise PlannerError(f"description: array '{name}' holds NaN or inf")
    extra = sorted(set(arrays) - set(ARRAY_SHAPES))
    if extra:
        raise PlannerError(f"description: unexpected arrays {extra}")


def write_arrays(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """`arrays` as one safetensors file (deterministic: the same arrays give the same bytes)."""
    from safetensors.numpy import save_file

    save_file({k: np.array(v, order="C") for k, v in arrays.items()}, str(path))


def read_arrays(path: Path) -> dict[str, np.ndarray]:
    """The arrays of a safetensors file (copies, writable)."""
    from safetensors.numpy import load_file

    return {k: np.array(v) for k, v in load_file(str(path)).items()}


def json_safe(value: Any) -> Any:
    """inf/-inf as the strings "inf"/"-inf" (JSON has no infinity), recursively."""
    if isinstance(value, Mapping):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value
