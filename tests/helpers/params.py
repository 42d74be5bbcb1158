"""Params files for stage tests: the repository's params.yaml with sections overridden."""

from __future__ import annotations

from pathlib import Path

import yaml

from tests.helpers.repo import ROOT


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
