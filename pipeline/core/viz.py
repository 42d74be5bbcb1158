"""Rerun helpers: one recording per stage, ``reports/rerun/<stage>.rrd``, with a blueprint.

Used by the stages' ``recording.py`` modules only. The recording id is derived from the stage
name and the params seed, so re-running a stage replaces its recording deterministically and
recordings of different stages of one run can be opened side by side in one viewer.

What every recording shares, so that a reader learns it once (``docs/rerun.md``):

* `STYLES`: one colour and one legend name per source or method (truth, raw, the DMP, the
  artifact, each planning method...) in every recording; `JOINT_COLOURS` one colour per joint.
  Lines are `rr.SeriesLines`, isolated points (critical points, boundaries, sparse artifact
  samples) `rr.SeriesPoints` markers, so no point is drawn as a chord.
* Angles in degrees with the joint names (`log_joints`), one unit per plot; residuals on their own
  axes.
* `time_panel`: the timeline a blueprint opens on, and `whole_range` time ranges, so every view
  shows all its data whatever the time cursor (the viewer opens a file at its end).
* `Arm`: the shipped URDF (``pipeline/core/robots/nesm.urdf``) loaded by Rerun's URDF loader
  (`rr.urdf.UrdfTree`) and driven by joint angles: each revolute joint's transform, computed by
  Rerun from the URDF (`UrdfJoint.compute_transform_columns`), logged per frame.
* `log_info_if_quiet`: a logs panel says "no warnings" instead of staying empty.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pipeline.core.kinematics import JOINTS
from pipeline.core.urdf import nesm_urdf

if os.environ.get("CI"):
    # No telemetry from CI runs of the viewer or the rrd tools.
    os.environ.setdefault("RERUN_ANALYTICS", "false")
    os.environ.setdefault("RERUN_DISABLE_ANALYTICS", "1")

RRD_DIR = Path("reports/rerun")
URDF_PATH = Path(__file__).parent / "robots" / "nesm.urdf"
TIMELINE = "time"  # seconds from the start of a trial / case, in every recording

_NAMESPACE = uuid.UUID("6f1d8a4e-2f0b-4c59-9d5e-8d9f3f0b7a11")

RGB = tuple[int, int, int]


@dataclass(frozen=True)
class Style:
    """How one source or method is drawn everywhere: its legend name, colour, line width."""

    name: str
    color: RGB
    width: float = 1.5
    marker: str = "circle"  # for `rr.SeriesPoints`
    marker_size: float = 3.0


# One colour and one name per source or method, in every recording (docs/rerun.md).
STYLES: dict[str, Style] = {
    # measurements and their reference
    "truth": Style("truth (simulated)", (20, 20, 20), 1.0),
    "raw": Style("raw", (150, 150, 150), 1.0),
    "filtered": Style("filtered (Kalman)", (255, 127, 14)),
    "smoothed": Style("smoothed (interim table)", (31, 119, 180)),
    "aligned": Style("aligned (interim table)", (31, 119, 180)),
    # segmentation methods
    "events": Style("events method", (148, 103, 189), marker="circle", marker_size=4.0),
    "kinematic": Style("kinematic method", (23, 190, 207), marker="cross", marker_size=9.0),
    # demonstrations and the models of them
    "demonstration": Style("demonstration", (140, 86, 75), 3.0),
    "dmp": Style("DMP", (44, 160, 44), 1.5),
    "critical_points": Style("critical points", (214, 39, 40), marker="diamond", marker_size=5.0),
    "predicted": Style("networks -> DMP (predicted)", (227, 119, 194), 1.5),
    # training
    "lm": Style("Levenberg-Marquardt", (31, 119, 180), 2.0),
    "adam": Style("Adam", (255, 127, 14), 1.5),
    # planning methods (evaluate) and the frozen artifact (export)
    # (the colours of reports/figures, pipeline/evaluate/report.py)
    "method_dmp": Style("dmp (LbD planner)", (44, 160, 90), 2.0),
    "ik_jacobian": Style("ik_jacobian", (215, 60, 50), 2.0),
    "ik_swivel": Style("ik_swivel", (50, 112, 220), 2.0),
    "pipeline": Style("pipeline (in-process planner)", (44, 160, 44), 2.5),
    "artifact": Style("artifact (data/planner)", (255, 187, 0), marker="circle", marker_size=4.0),
    "tolerance": Style("parity tolerance", (150, 150, 150), 1.0),
}

# One colour per joint (tab10), used wherever several joints share a plot.
JOINT_COLOURS: dict[str, RGB] = {
    "sAA": (31, 119, 180),
    "sFE": (255, 127, 14),
    "sIE": (44, 160, 44),
    "eFE": (214, 39, 40),
    "wPS": (148, 103, 189),
}

# 3-D scene colours
ARM_COLOUR: RGB = (120, 145, 190)
OBJECT_COLOUR: RGB = (230, 160, 30)
TARGET_COLOUR: RGB = (90, 90, 90)
TABLE_COLOUR: RGB = (175, 150, 120)
PALM_COLOUR: RGB = (230, 90, 40)

# A person facing the right arm from the front right, a little above the shoulder.
EYE = rrb.EyeControls3D(position=(1.0, -0.9, 0.3), look_target=(0.25, -0.05, -0.18),
                        eye_up=(0.0, 0.0, 1.0))


def recording_id(stage: str, seed: int) -> str:
    """A stable recording id for (stage, seed)."""
    return str(uuid.uuid5(_NAMESPACE, f"{stage}:{seed}"))


def open_recording(
    stage: str,
    seed: int,
    blueprint: rrb.BlueprintLike | None = None,
    rrd_dir: Path | str = RRD_DIR,
    application_id: str = "exo-lbd",
) -> rr.RecordingStream:
    """Create the stage's recording stream, saving to ``<rrd_dir>/<stage>.rrd``.

    The blueprint (if any) is stored as the file's default; later code only logs entities.
    """
    rrd_dir = Path(rrd_dir)
    rrd_dir.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id, recording_id=recording_id(stage, seed))
    rec.save(rrd_dir / f"{stage}.rrd", default_blueprint=blueprint)
    return rec


def close_recording(rec: rr.RecordingStream) -> None:
    rec.flush()
    rec.disconnect()


class RerunLogHandler(logging.Handler):
    """Mirror WARNING and above into the stage's recording as `TextLog` entries.

    Each entry is logged at time 0 of `timeline` (explicitly, whatever time the recording code
    has set), so the logs panel shows it on the timeline the blueprint opens on.
    """

    def __init__(self, rec: rr.RecordingStream, entity: str = "logs",
                 timeline: str = TIMELINE) -> None:
        super().__init__(level=logging.WARNING)
        self.rec, self.entity, self.timeline = rec, entity, timeline
        self.count = 0

    def emit(self, record: logging.LogRecord) -> None:
        try:
            level = (
                rr.TextLogLevel.ERROR if record.levelno >= logging.ERROR else rr.TextLogLevel.WARN
            )
            log_text(self.rec, self.entity, self.format(record), level, timeline=self.timeline)
            self.count += 1
        except Exception:  # a viewer problem must never break a stage
            self.handleError(record)


def log_text(rec: rr.RecordingStream, entity: str, text: str,
             level: str = rr.TextLogLevel.INFO, t: float = 0.0,
             timeline: str = TIMELINE) -> None:
    """One `TextLog` entry at time `t` [s] of `timeline` (not at whatever time is set)."""
    rec.send_columns(entity, indexes=[rr.TimeColumn(timeline, duration=[float(t)])],
                     columns=rr.TextLog.columns(text=[text], level=[level]))


def attach_warnings(rec: rr.RecordingStream, entity: str = "logs",
                    timeline: str = TIMELINE) -> RerunLogHandler:
    handler = RerunLogHandler(rec, entity, timeline)
    logging.getLogger().addHandler(handler)
    return handler


def log_info_if_quiet(
    rec: rr.RecordingStream, handler: RerunLogHandler | None, message: str, entity: str = "logs",
    n_logged: int = 0, timeline: str = TIMELINE,
) -> None:
    """Log `message` as an INFO entry when no warning reached `entity` (the handler's count plus
    `n_logged` entries the caller logged itself), so the logs panel says so instead of staying
    empty."""
    if (handler.count if handler is not None else 0) + n_logged == 0:
        log_text(rec, entity, message, rr.TextLogLevel.INFO, timeline=timeline)


# ------------------------------------------------------------------------------ time series


def style_series(rec: rr.RecordingStream, entity: str, style: Style | str,
                 markers: bool = False, name: str | None = None,
                 color: RGB | None = None) -> None:
    """Static styling of one series entity: its legend name and colour, a line or markers."""
    style = STYLES[style] if isinstance(style, str) else style
    colour = color or style.color
    label = name or style.name
    if markers:
        rec.log(entity, rr.SeriesPoints(colors=[colour], names=[label], markers=[style.marker],
                                        marker_sizes=[style.marker_size]), static=True)
    else:
        rec.log(entity, rr.SeriesLines(colors=[colour], names=[label], widths=[style.width]),
                static=True)


def log_series(
    rec: rr.RecordingStream,
    entity: str,
    t: np.ndarray,
    values: np.ndarray,
    style: Style | str,
    *,
    markers: bool = False,
    name: str | None = None,
    color: RGB | None = None,
    timeline: str = TIMELINE,
) -> None:
    """One styled scalar series `values` (T,) at times `t` (T,) [s] (a sequence timeline takes
    integers). NaN values leave a gap in the line."""
    style_series(rec, entity, style, markers=markers, name=name, color=color)
    t = np.asarray(t)
    index = (rr.TimeColumn(timeline, sequence=t.astype(np.int64)) if t.dtype.kind in "iu"
             else rr.TimeColumn(timeline, duration=t.astype(float)))
    rec.send_columns(entity, indexes=[index],
                     columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=float)))


def log_joints(
    rec: rr.RecordingStream,
    entity: str,
    t: np.ndarray,
    q_rad: np.ndarray,
    joints: Sequence[str] = JOINTS,
    suffix: str = "",
    timeline: str = TIMELINE,
) -> None:
    """Joint angles (T, J) [rad] as one entity of J series in degrees, each named and coloured
    by its joint (`JOINT_COLOURS`)."""
    deg = np.rad2deg(np.asarray(q_rad, dtype=float)).reshape(len(t), -1)
    rec.log(entity, rr.SeriesLines(colors=[JOINT_COLOURS[j] for j in joints],
                                   names=[f"{j}{suffix}" for j in joints],
                                   widths=[1.5] * len(joints)), static=True)
    rec.send_columns(entity, indexes=[rr.TimeColumn(timeline, duration=np.asarray(t, float))],
                     columns=rr.Scalars.columns(scalars=deg))


def with_gaps(pieces: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate (t, values) pieces with a NaN sample between them, so one series shows
    separate segments instead of a chord across the gap."""
    ts, vs = [], []
    for t, v in pieces:
        if ts:
            ts.append(np.array([0.5 * (ts[-1][-1] + t[0])]))
            vs.append(np.full((1, *np.shape(v)[1:]), np.nan))
        ts.append(np.asarray(t, dtype=float))
        vs.append(np.asarray(v, dtype=float))
    if not ts:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(ts), np.concatenate(vs)


def log_scalars_over_time(
    rec: rr.RecordingStream,
    entity: str,
    t: np.ndarray,
    values: np.ndarray,
    names: Sequence[str],
    timeline: str = TIMELINE,
) -> None:
    """Log columns of `values` (T, K) as K scalar series ``entity/<name>`` on `timeline` [s]."""
    t = np.asarray(t, dtype=float)
    values = np.asarray(values, dtype=float).reshape(len(t), -1)
    for k, name in enumerate(names):
        rec.send_columns(
            f"{entity}/{name}",
            indexes=[rr.TimeColumn(timeline, duration=t)],
            columns=rr.Scalars.columns(scalars=values[:, k]),
        )


# ------------------------------------------------------------------------------ blueprints


def whole_range(*timelines: str) -> list[rrb.VisibleTimeRange]:
    """Visible time ranges showing all data on `timelines`, wherever the time cursor is."""
    return [
        rrb.VisibleTimeRange(t, start=rrb.TimeRangeBoundary.infinite(),
                             end=rrb.TimeRangeBoundary.infinite())
        for t in (timelines or (TIMELINE,))
    ]


def whole_axis() -> rrb.TimeAxis:
    """A time axis spanning all the data: without it the viewer, which opens a file at its end,
    shows a window ending at the time cursor (a minute, or ~1000 steps of a sequence)."""
    inf = rrb.TimeRangeBoundary.infinite()
    return rrb.TimeAxis(view_range=rr.TimeRange(start=inf, end=inf))


def series_view(origin: str, name: str, *, timeline: str = TIMELINE,
                legend: bool = True, contents: Sequence[str] | None = None) -> rrb.TimeSeriesView:
    """A time series view of `origin` that shows its whole data range on `timeline`."""
    return rrb.TimeSeriesView(
        origin=origin,
        contents=list(contents) if contents else "$origin/**",
        name=name,
        time_ranges=whole_range(timeline),
        axis_x=whole_axis(),
        plot_legend=None if legend else rrb.PlotLegend(visible=False),
    )


def scene_view(origin: str, name: str, contents: Sequence[str] | None = None,
               eye: rrb.EyeControls3D | None = EYE) -> rrb.Spatial3DView:
    """A 3-D view of `origin` (its URDF arm, objects, paths) seen from the front right."""
    return rrb.Spatial3DView(origin=origin, name=name,
                             contents=list(contents) if contents else "$origin/**",
                             eye_controls=eye)


def time_panel(timeline: str = TIMELINE) -> rrb.TimePanel:
    """The timeline the blueprint opens on, its panel collapsed to the playback bar."""
    return rrb.TimePanel(timeline=timeline, state="collapsed")


def blueprint(root: rrb.Container | rrb.View, timeline: str = TIMELINE) -> rrb.Blueprint:
    """The stage's blueprint: `root` full screen, opening on `timeline`, side panels closed."""
    return rrb.Blueprint(root, time_panel(timeline), rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"))


# ------------------------------------------------------------------------------ 3-D: the arm


def urdf_text(upper_arm: float, forearm: float) -> str:
    """The URDF of the NESM chain for these arm lengths [m]: the generator of the shipped file
    (`pipeline.core.urdf.nesm_urdf`) with the shipped file's joint limits."""
    shipped = {j.name: j for j in rr.urdf.UrdfTree.from_file_path(URDF_PATH).joints()}
    limits = np.array([[shipped[j].limit_lower, shipped[j].limit_upper] for j in JOINTS])
    speeds = np.array([shipped[j].limit_velocity for j in JOINTS])
    return nesm_urdf(upper_arm, forearm, limits, speeds)


class Arm:
    """The NESM URDF loaded by Rerun under `entity` and driven by joint angles.

    Rerun's URDF loader (`rr.urdf.UrdfTree`) reads the URDF and logs the links' geometry; its
    frames get a prefix derived from the entity so several arms can share a recording. The
    arm's root frame is attached to the implicit frame of `entity`, so the arm stands at the
    shoulder (the base frame origin) of whatever the entity's view shows. `move` logs each
    revolute joint's transform, which Rerun computes from the URDF for the given angle, as a
    column on the timeline; `hand` is an entity in the hand frame (palm marker).
    """

    def __init__(self, rec: rr.RecordingStream, entity: str,
                 lengths: tuple[float, float] | None = None) -> None:
        """Load the arm under `entity`: the shipped URDF, or for other `lengths` (upper arm,
        forearm [m]) the same generator's URDF, written to a temporary file for the loader."""
        self.rec, self.entity = rec, entity.strip("/")
        # A short frame prefix per arm: every transform row names its frames, so their length is
        # most of the recording's size.
        self.prefix = hashlib.sha1(self.entity.encode()).hexdigest()[:6] + "/"
        text = urdf_text(*lengths) if lengths is not None else None
        if text is None or text == URDF_PATH.read_text():
            self._load(URDF_PATH)
        else:
            with tempfile.TemporaryDirectory(prefix="nesm-urdf-") as folder:
                path = Path(folder) / "nesm.urdf"
                path.write_text(text)
                self._load(path)

    def _load(self, path: Path) -> None:
        rec = self.rec
        self.tree = rr.urdf.UrdfTree.from_file_path(path, self.entity, frame_prefix=self.prefix)
        # The links' geometry from Rerun's loader; the joint transforms are ours: fixed joints
        # once (static), revolute ones per frame (`move`). A frame may be defined statically by
        # one entity only, so the loader's reference-pose transforms are left out.
        rr.send_chunks(_one_chunk_per_entity(self.tree.stream(include_joint_transforms=False),
                                             {"Cylinders3D:colors": ARM_COLOUR}), recording=rec)
        self.joints = {j.name: j for j in self.tree.joints() if j.joint_type == "revolute"}
        missing = [j for j in JOINTS if j not in self.joints]
        if missing:
            raise ValueError(f"URDF of {self.entity}: no revolute joint(s) {missing}")
        # The root link at the entity's frame, and the fixed joints: rows at t = 0 of the one
        # entity that also carries the revolute joints' transforms (`move`).
        root = self.tree.root_link().name
        self.fixed = [rr.Transform3D(parent_frame=f"tf#/{self.entity}",
                                     child_frame=f"{self.prefix}{root}")]
        self.fixed += [j.compute_transform([]) for j in self.tree.joints()
                       if j.joint_type == "fixed"]
        # The palm: an arrow along x_H (the palm normal) and a small box, in the hand frame.
        rec.log(f"{self.entity}/hand", rr.CoordinateFrame(f"{self.prefix}hand"),
                rr.Arrows3D(vectors=[[0.07, 0.0, 0.0]], colors=[PALM_COLOUR], radii=0.006),
                rr.Boxes3D(half_sizes=[[0.012, 0.04, 0.05]], centers=[[0.0, 0.0, 0.05]],
                           colors=[(235, 200, 170)], fill_mode="solid"),
                static=True)

    def frame(self, link: str) -> str:
        """The Rerun frame id of a URDF link of this arm."""
        return f"{self.prefix}{link}"

    def move(self, t: np.ndarray, q_rad: np.ndarray, timeline: str = TIMELINE) -> None:
        """Pose the arm at joint angles `q_rad` (T, 5) [rad] at times `t` (T,) [s]: each revolute
        joint's transform (origin, axis, angle), computed by Rerun from the URDF, on the one
        entity ``<entity>/transforms`` (its rows name their parent and child frames), with the
        root and fixed-joint transforms at the first time."""
        q = np.asarray(q_rad, dtype=float).reshape(len(t), -1)
        t = np.asarray(t, dtype=float)
        times, trans, quats, parents, children = [], [], [], [], []
        for transform in self.fixed:
            times.append(t[:1])
            trans.append(np.array([_first(transform.translation, (0.0, 0.0, 0.0))]))
            quats.append(np.array([_first(transform.quaternion, (0.0, 0.0, 0.0, 1.0))]))
            parents.append(_first(transform.parent_frame))
            children.append(_first(transform.child_frame))
        for k, name in enumerate(JOINTS):
            # clamp=False: show the commanded angle, even one past a URDF limit.
            cols = {str(c.component_descriptor()).split(":")[1]: c.as_arrow_array().to_pylist()
                    for c in self.joints[name].compute_transform_columns(q[:, k], clamp=False)}
            times.append(t)
            trans.append(np.array([row[0] for row in cols["translation"]]))
            quats.append(np.array([row[0] for row in cols["quaternion"]]))
            parents += [row[0] for row in cols["parent_frame"]]
            children += [row[0] for row in cols["child_frame"]]
        self.rec.send_columns(
            f"{self.entity}/transforms",
            indexes=[rr.TimeColumn(timeline, duration=np.concatenate(times))],
            columns=rr.Transform3D.columns(
                translation=np.concatenate(trans), quaternion=np.concatenate(quats),
                parent_frame=parents, child_frame=children),
        )


def _one_chunk_per_entity(chunks, colours: dict[str, RGB]) -> list[rr.chunk.Chunk]:
    """The loader's static chunks merged into one chunk per entity (the loader writes one per
    archetype; every chunk costs its schema and a manifest entry in the file), with the colour
    columns named in `colours` replaced."""
    import pyarrow as pa

    groups: dict[str, list[pa.RecordBatch]] = {}
    for chunk in chunks:
        if not chunk.is_static:
            raise ValueError(f"{chunk.entity_path}: the URDF loader logged temporal data")
        groups.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    merged = []
    for entity, batches in groups.items():
        fields, arrays = [], []
        for batch in batches:
            for field, column in zip(batch.schema, batch.columns, strict=True):
                if ":" not in field.name:
                    continue  # the row ids: fresh ones for the merged chunk
                if field.name in colours:
                    r, g, b = colours[field.name]
                    column = pa.array([[(r << 24) | (g << 16) | (b << 8) | 0xFF]] * len(column),
                                      type=column.type)
                fields.append(field)
                arrays.append(column)
        meta = {k: v for k, v in (batches[0].schema.metadata or {}).items() if k != b"rerun:id"}
        batch = pa.RecordBatch.from_arrays(arrays, schema=pa.schema(fields, metadata=meta))
        merged += rr.chunk.Chunk.from_record_batch(batch, index=None, entity_path=entity)
    return merged


def _first(batch, default=None):
    """The first value of a component batch of an archetype (`default` if unset)."""
    return default if batch is None else batch.as_arrow_array().to_pylist()[0]


def log_path(rec: rr.RecordingStream, entity: str, points: np.ndarray, color: RGB,
             radius: float = 0.003, label: str | None = None) -> None:
    """A static 3-D path (the whole trajectory of a point), so a still frame shows the motion."""
    rec.log(entity, rr.LineStrips3D([np.asarray(points, dtype=float)], colors=[color],
                                    radii=radius, labels=[label] if label else None),
            static=True)


def log_table(rec: rr.RecordingStream, entity: str, table_z: float) -> None:
    """The table top the objects stand on (base frame, z = `table_z`)."""
    rec.log(entity, rr.Boxes3D(centers=[[0.38, -0.05, table_z - 0.005]],
                               half_sizes=[[0.25, 0.35, 0.005]], colors=[TABLE_COLOUR],
                               fill_mode="solid"), static=True)
