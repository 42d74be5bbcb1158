"""Params files for stage tests: the repository's params.yaml with sections overridden."""

from __future__ import annotations

from pathlib import Path

import yaml

from tests.helpers.repo import ROOT, small_profile


def write_params(path: Path, paths: dict[str, Path] | None = None, **sections: dict) -> Path:
    """`path` ← the repository's params.yaml with `sections` updated and `paths` (stage folders,
    e.g. ``interim=tmp/"interim"``; ``recordings`` alone sets ``sim`` to the same folder) set;
    Rerun samples one trial per task."""
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    paths = dict(paths or {})
    if "recordings" in paths and "sim" not in paths:
        paths["sim"] = paths["recordings"]  # a simulated folder stands in for the recordings
    params["paths"].update({k: str(v) for k, v in paths.items()})
    for name, values in sections.items():
        params[name].update(values)
    params["rerun"]["sample_trials_per_task"] = 1
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def small_scene(params: dict) -> dict:
    """`params` (a raw params dict) with the small profile's evaluation counts and GCA arms
    (tests/profiles/small.yaml), in place; returns it.

    `simulate` finds the orientation-feasible workspace for every evaluated arm before the first
    trial: on the default protocol (26 arms, 438 evaluation positions) that search is ~45 s of a
    3-trial simulation, on this one ~8 s. Stage tests that simulate a few trials need no more.
    """
    protocol = small_profile()["protocol"]
    params["protocol"]["eval_counts"] = dict(protocol["eval_counts"])
    params["protocol"]["gca"] = dict(protocol["gca"])
    return params


def _merged(base: dict, overrides: dict) -> dict:
    out = dict(base)
    for key, value in overrides.items():
        out[key] = _merged(base[key], value) if isinstance(value, dict) and isinstance(
            base.get(key), dict) else value
    return out


def ingest_params(**overrides):
    """`IngestParams` of the repository's params.yaml with `overrides` merged in (nested dicts
    key by key: ``topics={"joint_states": "/topic"}`` keeps the other topics). The models keep
    no defaults of their own for the rig's topics and calibration: params.yaml is their home."""
    from pipeline.ingest.params import IngestParams

    raw = yaml.safe_load((ROOT / "params.yaml").read_text())["ingest"]
    return IngestParams.model_validate(_merged(raw, overrides))
