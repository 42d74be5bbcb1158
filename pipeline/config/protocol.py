"""`params.yaml:protocol` — the scene and the recording protocol (owner: the simulate stage).

Geometry is in the base frame B (right shoulder centre; x forward, y left, z up) in metres.
Object positions are generated so that their *wrist targets* (object + grasp offset) lie in an
annular sector ("fan", as in the paper's Figure 9) around the shoulder: 3-D shoulder-wrist distance
in `workspace.distance_m`, azimuth (about z, from +x towards +y) in `workspace.azimuth_deg`.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, model_validator

from pipeline.config.base import Section

Vec3 = tuple[float, float, float]
Count = Annotated[int, Field(ge=1, le=5000)]


class Range(Section):
    lo: float
    hi: float

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if not self.lo < self.hi:
            raise ValueError(f"lo {self.lo} must be below hi {self.hi}")
        return self


class Workspace(Section):
    distance_m: Range  # shoulder-wrist distance of every object's wrist target
    azimuth_deg: Range
    eval_margin_m: float = Field(ge=0.0, le=0.05)  # eval targets stay this far inside the fan
    eval_margin_deg: float = Field(ge=0.0, le=10.0)


class GraspOffsets(Section):
    """Wrist centre relative to the object's reference point (its base, on the table) when
    grasped [m]; z is the grasp height above the table."""

    glass: Vec3
    bottle: Vec3
    sphere: Vec3
    target: Vec3


class Pour(Section):
    offset_m: Vec3  # wrist at the pour point, relative to the glass
    azimuth_deg: Range  # the pour point lies this far medially (in azimuth) from the bottle target
    tilt_rad: Range  # pronation while pouring: lo at the near, hi at the far workspace edge
    tilt_sd_rad: float = Field(default=0.02, ge=0.0, le=0.2)  # repetition scatter of the tilt


class Shap(Section):
    move_azimuth_deg: Range  # |azimuth change| sphere -> target, either side
    move_distance_m: Range  # signed radial change sphere -> target


class TaskCounts(Section):
    drink: Count
    pour: Count
    shap: Count


class Tracker(Section):
    """Fixed tracker->base transform: p_base = R(rpy) p_tracker + translation."""

    translation_m: Vec3
    rpy_deg: Vec3  # extrinsic x-y-z Euler angles (scipy "xyz")


class Gca(Section):
    """Generalisation-assessment subjects: upper arm x forearm on a grid."""

    arm_min_m: float = Field(gt=0.15, lt=0.6)
    arm_max_m: float = Field(gt=0.15, lt=0.6)
    step_m: float = Field(gt=0.0, le=0.1)


class ProtocolParams(Section):
    repetitions: int = Field(ge=1, le=20)
    # Small profile for tests: keep this many positions per task (evenly spread over the list);
    # null keeps the whole protocol.
    positions_per_task: int | None = Field(default=None, ge=1)
    tasks: tuple[str, ...] = ("drink", "pour", "shap")
    table_z_m: float = Field(lt=0.0)
    mouth_m: Vec3  # wrist point while drinking (the glass rim is at the lips)
    rest_m: Vec3  # wrist at rest, hand on the table
    head_m: Vec3  # head centre, the swivel model's reference (Kim et al. 2012)
    grasp_offset_m: GraspOffsets
    pour: Pour
    shap: Shap
    workspace: Workspace
    train_counts: TaskCounts
    eval_counts: TaskCounts
    tracker_to_base: Tracker
    gca: Gca

    @model_validator(mode="after")
    def _known_tasks(self) -> ProtocolParams:
        unknown = set(self.tasks) - {"drink", "pour", "shap"}
        if unknown or not self.tasks:
            raise ValueError(f"tasks must be a non-empty subset of drink, pour, shap: {unknown}")
        return self


SECTION = ProtocolParams
