"""Load and validate `params.yaml` before any work starts.

Every section is a strict pydantic model (`extra="forbid"`): an unknown key, a wrong type or an
out-of-range value raises `ParamsError` naming the key path, e.g. ``train.hidden: Input should be
greater than 0``. The sections several stages share (``subject``, ``limits``, ``rerun``,
``compute``, ``paths``) live here; each stage's own section lives in
``pipeline/<stage>/params.py`` as ``SECTIONS``. A stage validates the sections it reads
(`load_params`); ``python -m pipeline`` validates the whole file first
(`pipeline.cli.load_all_params`).
"""

from __future__ import annotations

import posixpath
import re
from collections.abc import Mapping
from pathlib import Path, PurePosixPath
from typing import Any, ClassVar, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from pipeline.core.errors import ParamsError
from pipeline.core.kinematics import JOINTS


class Section(BaseModel):
    """A strict params section: unknown keys and wrong types are errors, never ignored."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class Subject(Section):
    subject_id: str
    upper_arm_m: float = Field(gt=0.15, lt=0.6)
    forearm_m: float = Field(gt=0.15, lt=0.6)


class JointRanges(Section):
    sAA: tuple[float, float]
    sFE: tuple[float, float]
    sIE: tuple[float, float]
    eFE: tuple[float, float]
    wPS: tuple[float, float]

    @model_validator(mode="after")
    def _ordered(self) -> JointRanges:
        for name in JOINTS:
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name}: lower limit {lo} must be below upper limit {hi}")
        return self

    def as_array_rad(self):
        """Limits as a (5, 2) float array in radians, joint order `JOINTS`."""
        return np.deg2rad(np.array([getattr(self, j) for j in JOINTS], dtype=float))


class JointSpeeds(Section):
    sAA: float = Field(gt=0)
    sFE: float = Field(gt=0)
    sIE: float = Field(gt=0)
    eFE: float = Field(gt=0)
    wPS: float = Field(gt=0)

    def as_array_rad(self):
        return np.deg2rad(np.array([getattr(self, j) for j in JOINTS], dtype=float))


class Limits(Section):
    mechanical_deg: JointRanges
    physiological_deg: JointRanges
    velocity_deg_s: JointSpeeds


class RosTopics(Section):
    """Topic names of a session's logs: the NESM bag or MCAP and the wrist IMUs' MCAP.

    One schema for both sides of the rig: ``sim.topics`` (what the simulated rig writes) and
    ``ingest.topics`` (what ingest reads). They are two keys because a lab's rig and its
    ingest configuration are two things that can disagree (a renamed topic is quarantined
    with its name, tests/test_recordings_hazards.py); in the default world they are equal.
    """

    joint_states: str
    events: str
    # `{object}` is replaced by each object name of the trial's task.
    object_pose: str
    imu_forearm: str
    imu_hand: str

    @field_validator("object_pose")
    @classmethod
    def _has_placeholder(cls, value: str) -> str:
        if "{object}" not in value:
            raise ValueError("must contain the placeholder '{object}'")
        return value


class RerunParams(Section):
    enabled: bool = True
    sample_trials_per_task: int = Field(default=2, ge=0, le=50)
    application_id: str = "exo-lbd"
    arm_fps: float = Field(default=12.0, gt=0, le=1000)  # URDF arm poses per second


class ComputeParams(Section):
    """Where the per-trial work of simulate, ingest, segment and fit runs (`pipeline.core.compute`).

    ``local``: joblib's process pool on this machine, each stage's own ``n_jobs``. ``dask``: a
    `dask.distributed` cluster through joblib's Dask backend: the one at `scheduler_address`
    (``tcp://host:8786``), or with ``null`` a `LocalCluster` of `n_workers` processes on
    127.0.0.1 that the stage starts and stops. Outputs are byte-identical either way (tested).
    """

    backend: Literal["local", "dask"] = "local"
    scheduler_address: str | None = None
    connect_timeout_s: float = Field(default=20.0, gt=0.0, le=600.0)  # to scheduler_address
    n_workers: int = Field(default=2, ge=1, le=256)  # LocalCluster only
    threads_per_worker: int = Field(default=1, ge=1, le=64)  # LocalCluster only
    dashboard: bool = False  # LocalCluster only: its dashboard on 127.0.0.1 (a free port)

    @model_validator(mode="after")
    def _address_needs_dask(self) -> ComputeParams:
        if self.scheduler_address is not None:
            if self.backend != "dask":
                raise ValueError("scheduler_address is set but backend is not 'dask'")
            if "://" not in self.scheduler_address:
                raise ValueError(
                    f"scheduler_address {self.scheduler_address!r}: expected a URL such as "
                    "tcp://10.0.0.5:8786")
        return self


class Paths(Section):
    """Where every stage reads and writes, relative to the repository root.

    Written once here; `dvc.yaml` interpolates the same keys (``${paths.interim}``), so the
    stage commands and the DVC graph cannot disagree.

    ``sim`` is the `simulate` stage's output, the only folder it writes. ``recordings`` is the
    folder `ingest` reads (and segment/train/evaluate/export read ``scene/``, ``trials.csv`` and,
    where it exists, ``truth/`` from): ``sim`` for the simulated world, or the lab's own folder of
    real recordings (docs/recordings.md). Recordings are input, never output: a ``recordings``
    folder other than ``sim`` may not overlap any stage's output folder, so no stage can write,
    replace or delete it.
    """

    sim: str = "data/sim"
    recordings: str = "data/sim"
    interim: str = "data/interim"
    segments: str = "data/segments"
    fit: str = "data/fit"
    models: str = "data/models"
    planner: str = "data/planner"
    reports: str = "reports"

    OUTPUTS: ClassVar[tuple[str, ...]] = (
        "sim", "interim", "segments", "fit", "models", "planner", "reports")

    @model_validator(mode="after")
    def _recordings_are_input(self) -> Paths:
        rec = _lexical(self.recordings)
        if rec in (PurePosixPath("."), PurePosixPath("/")):
            raise ValueError(f"recordings: {self.recordings!r} is the repository (or / ) itself")
        for key in self.OUTPUTS:
            if key == "sim" and rec == _lexical(self.sim):
                continue  # the simulated source: simulate writes it, ingest reads it
            out = _lexical(getattr(self, key))
            if rec == out or out in rec.parents or rec in out.parents:
                raise ValueError(
                    f"recordings: {self.recordings!r} overlaps the output folder paths.{key} "
                    f"= {getattr(self, key)!r}; the stage writing {key} would replace or delete "
                    "recordings there. Keep real recordings in a folder of their own "
                    "(docs/recordings.md)")
        return self

    @property
    def simulated(self) -> bool:
        """True when ingest reads the simulated world (``recordings`` is ``sim``)."""
        return _lexical(self.recordings) == _lexical(self.sim)

    def __getitem__(self, key: str) -> Path:
        return Path(getattr(self, key))

    def under(self, root: Path | str) -> Paths:
        """These paths with the relative ones resolved against `root` (a repository copy)."""
        return Paths(**{k: str(Path(root) / v) for k, v in self.model_dump().items()})


def _lexical(path: str) -> PurePosixPath:
    """`path` normalised without touching the disk (``a/./b/../c`` -> ``a/c``)."""
    return PurePosixPath(posixpath.normpath(str(path).replace("\\", "/")))


def unique_names(items: list[Any], what: str) -> list[Any]:
    """`items` unchanged if their ``.name`` are unique, else ``ValueError`` naming the
    duplicates (a validator of a list of named entries: figures, worlds)."""
    names = [item.name for item in items]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"duplicate {what} names {dup}")
    return items


def matching_name(name: str, pattern: re.Pattern[str], what: str) -> str:
    """`name` if it matches `pattern`, else ``ValueError`` quoting both."""
    if not pattern.match(name):
        raise ValueError(f"{what} {name!r} must match {pattern.pattern}")
    return name


SHARED_SECTIONS: dict[str, type[Section]] = {
    "subject": Subject,
    "limits": Limits,
    "rerun": RerunParams,
    "compute": ComputeParams,
    "paths": Paths,
}


class Params:
    """Validated parameters: attribute access per section (``params.train.hidden``)."""

    def __init__(self, raw: dict[str, Any], sections: dict[str, Section], path: Path) -> None:
        self.raw = raw
        self.path = path
        self.seed: int = raw["seed"]
        for name, value in sections.items():
            setattr(self, name, value)

    def section_dict(self, name: str) -> dict[str, Any]:
        return self.raw[name]


def validate_params(
    raw: Any,
    models: Mapping[str, type[Section]],
    path: Path | str = "params.yaml",
    *,
    only_known: bool = False,
) -> Params:
    """Validate a parsed params mapping against `models`; raise `ParamsError` listing every bad key.

    ``only_known`` also refuses top-level keys that no model describes (the whole-file check).
    """
    path = Path(path)
    if not isinstance(raw, dict):
        raise ParamsError(f"{path}: top level must be a mapping, got {type(raw).__name__}")
    errors: list[str] = []
    if only_known:
        known = {"seed", *models}
        for key in raw:
            if key not in known:
                errors.append(f"{key}: unknown section (known: {', '.join(sorted(known))})")
    seed = raw.get("seed")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        errors.append(f"seed: must be a non-negative integer, got {seed!r}")
    sections: dict[str, Section] = {}
    for name, model in models.items():
        if name not in raw:
            errors.append(f"{name}: missing section")
            continue
        try:
            sections[name] = model.model_validate(raw[name])
        except ValidationError as exc:
            for err in exc.errors():
                loc = ".".join(str(p) for p in (name, *err["loc"]))
                errors.append(f"{loc}: {err['msg']} (got {err.get('input')!r})")
    if errors:
        raise ParamsError(f"{path}: invalid parameters:\n  " + "\n  ".join(errors))
    return Params(raw, sections, path)


def read_params_file(path: Path | str) -> Any:
    """The parsed YAML of `path`; `ParamsError` if missing or not YAML."""
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError as exc:
        raise ParamsError(f"{path}: not found") from exc
    except yaml.YAMLError as exc:
        raise ParamsError(f"{path}: not valid YAML: {exc}") from exc


def load_params(
    path: Path | str, sections: Mapping[str, type[Section]], *, only_known: bool = False
) -> Params:
    """Read `path` and validate the named sections (shared names resolve to `SHARED_SECTIONS`)."""
    return validate_params(read_params_file(path), sections, path, only_known=only_known)


def stage_sections(
    names: tuple[str, ...] | list[str], own: Mapping[str, type[Section]]
) -> dict[str, type[Section]]:
    """The models of the params keys a stage reads: its own sections and shared ones, by name."""
    models: dict[str, type[Section]] = {}
    for name in names:
        if name == "seed":
            continue
        model = own.get(name) or SHARED_SECTIONS.get(name)
        if model is None:
            raise ParamsError(f"params key {name!r} has no schema")
        models[name] = model
    return models
