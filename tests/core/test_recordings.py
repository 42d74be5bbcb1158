"""Recordings a person can read: the blueprint checker, the URDF arm, the shared palette.

`pipeline.viewcheck` reads a recording back through Rerun's own reader and lists every view
that would open empty; these tests build small recordings that open on content and ones that do
not, and check that it tells them apart. The URDF arm (`viz.Arm`) is driven by the transforms
Rerun computes from the shipped URDF: composed, they must put the elbow, wrist and hand where our
forward kinematics does. Each stage's own recording is checked by the stage's test
(``tests/<stage>/test_stage.py``, `tests.helpers.recordings.assert_opens_on_content`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import rerun.blueprint as rrb
from scipy.spatial.transform import Rotation

from pipeline import viewcheck
from pipeline.core import kinematics as kin
from pipeline.core import viz
from tests.helpers.rrd import assert_opens_on_content, driven_arms


def _recording(tmp_path: Path, blueprint: rrb.Blueprint, log) -> Path:
    rec = viz.open_recording("unit", 0, blueprint, rrd_dir=tmp_path)
    try:
        log(rec)
    finally:
        viz.close_recording(rec)
    return tmp_path / "unit.rrd"


def _series(rec: rr.RecordingStream) -> None:
    t = np.linspace(0.0, 2.0, 50)
    viz.log_series(rec, "plots/a/x", t, np.sin(t), "dmp")
    viz.log_series(rec, "plots/b/iter", np.arange(50), np.cos(t), "lm", timeline="iteration")
    viz.log_text(rec, "logs", "no warnings")


def test_a_blueprint_whose_views_all_have_data_passes(tmp_path) -> None:
    bp = viz.blueprint(rrb.Tabs(
        rrb.Vertical(viz.series_view("/plots/a", "a"),
                     rrb.TextLogView(origin="/logs", name="logs"), name="first"),
        active_tab=0))
    rrd = _recording(tmp_path, bp, _series)
    assert viewcheck.check(rrd) == []
    blueprint, views = viewcheck.report(rrd)
    assert blueprint.timeline == "time"
    assert {v.view.name: v.entities for v in views} == {"a": ["/plots/a/x"], "logs": ["/logs"]}


def test_a_view_with_data_on_another_timeline_only_is_found(tmp_path) -> None:
    # The train.rrd: the blueprint opens on `time`, the curves are on `iteration`.
    bp = viz.blueprint(rrb.Horizontal(viz.series_view("/plots/a", "a"),
                                      viz.series_view("/plots/b", "loss", timeline="iteration")))
    problems = viewcheck.check(_recording(tmp_path, bp, _series))
    assert len(problems) == 1 and "loss" in problems[0] and "no data on timeline 'time'" in (
        problems[0])
    # Opened on `iteration` instead, the other view is the empty one.
    bp = viz.blueprint(rrb.Horizontal(viz.series_view("/plots/a", "a"),
                                      viz.series_view("/plots/b", "loss", timeline="iteration")),
                       timeline="iteration")
    (tmp_path / "unit.rrd").unlink()
    problems = viewcheck.check(_recording(tmp_path, bp, _series))
    assert len(problems) == 1 and "> a (/plots/a)" in problems[0], problems


def test_no_timeline_no_active_tab_an_empty_log_and_a_windowed_plot_are_found(tmp_path) -> None:
    bp = rrb.Blueprint(rrb.Tabs(
        rrb.TimeSeriesView(origin="/plots/a", name="windowed"),  # no whole-range time range
        rrb.TextLogView(origin="/nothing", name="empty logs"),
    ))
    problems = viewcheck.check(_recording(tmp_path, bp, _series))
    assert "the blueprint does not name the timeline it opens on" in problems
    assert any("no active tab" in p for p in problems)
    assert any("empty logs" in p and "no data" in p for p in problems)
    assert any("windowed" in p for p in problems)


def test_static_scalars_do_not_count_but_static_3d_does(tmp_path) -> None:
    def log(rec: rr.RecordingStream) -> None:
        rec.log("plots/static", rr.Scalars(1.0), static=True)
        rec.log("scene/box", rr.Boxes3D(half_sizes=[[0.1, 0.1, 0.1]]), static=True)

    bp = viz.blueprint(rrb.Horizontal(viz.series_view("/plots", "static scalars"),
                                      viz.scene_view("/scene", "box")))
    problems = viewcheck.check(_recording(tmp_path, bp, log))
    assert len(problems) == 1 and "static scalars" in problems[0]


def test_contents_queries_select_entities_like_rerun() -> None:
    view = viewcheck.View("v", "3D", "", "/cases/a/dmp",
                          ["$origin/**", "/cases/a/scene/**", "- /cases/a/scene/hidden"])
    assert viewcheck._matches("/cases/a/dmp/arm/x", view)
    assert viewcheck._matches("/cases/a/scene/table", view)
    assert not viewcheck._matches("/cases/a/scene/hidden", view)
    assert not viewcheck._matches("/cases/a/ik_swivel/arm", view)
    assert not viewcheck._matches("/cases/ab/dmp", view)


def _compose(transforms: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Child-to-root pose of a chain of (translation, quaternion xyzw) parent-from-child."""
    rot, pos = np.eye(3), np.zeros(3)
    for translation, quat in transforms:
        pos = pos + rot @ translation
        rot = rot @ Rotation.from_quat(quat).as_matrix()
    return pos, rot


@pytest.mark.parametrize("lengths", [None, (0.30, 0.30)])
def test_the_urdf_arm_rerun_drives_matches_our_forward_kinematics(tmp_path, lengths) -> None:
    rng = np.random.default_rng(3)
    limits = np.deg2rad([[-90, 0], [-90, 0], [-75, 25], [0, 120], [-90, 90]])
    q = rng.uniform(limits[:, 0], limits[:, 1], size=(20, 5))
    rec = viz.open_recording("arm", 0, viz.blueprint(viz.scene_view("/s", "arm")),
                             rrd_dir=tmp_path)
    try:
        arm = viz.Arm(rec, "s/arm", lengths)
        arm.move(np.linspace(0, 1, len(q)), q)
    finally:
        viz.close_recording(rec)
    ua, fa = lengths or (0.33, 0.30)
    pose = kin.forward_kinematics(q, ua, fa)
    joints = {j.name: j for j in arm.tree.joints()}
    for k in range(len(q)):
        chain = []
        for i, name in enumerate(kin.JOINTS):
            cols = {str(c.component_descriptor()): c.as_arrow_array().to_pylist()[0][0]
                    for c in joints[name].compute_transform_columns([q[k, i]], clamp=False)}
            chain.append((np.array(cols["Transform3D:translation"]),
                          np.array(cols["Transform3D:quaternion"])))
            if name == "eFE":
                elbow, _ = _compose(chain)
        fixed = joints["hand_fixed"].compute_transform([])
        wrist, rot = _compose(chain)
        fixed_quat = np.asarray(fixed.quaternion.as_arrow_array().to_pylist()[0])
        hand = rot @ Rotation.from_quat(fixed_quat).as_matrix()
        np.testing.assert_allclose(elbow, pose.elbow[k], atol=1e-6)
        np.testing.assert_allclose(wrist, pose.wrist[k], atol=1e-6)
        np.testing.assert_allclose(hand, pose.hand[k], atol=1e-6)
    assert driven_arms(tmp_path / "arm.rrd") == ["/s/arm"]
    assert_opens_on_content(tmp_path / "arm.rrd")


def test_one_name_and_colour_per_source_and_distinct_joint_colours() -> None:
    names = [s.name for s in viz.STYLES.values()]
    assert len(set(names)) == len(names)
    assert len(set(viz.JOINT_COLOURS.values())) == len(kin.JOINTS)
    # sources that share a plot never share a colour
    for group in (("raw", "filtered", "smoothed", "truth"), ("events", "kinematic", "truth"),
                  ("demonstration", "dmp", "critical_points"), ("lm", "adam"),
                  ("method_dmp", "ik_jacobian", "ik_swivel"), ("pipeline", "artifact")):
        colours = [viz.STYLES[k].color for k in group]
        assert len(set(colours)) == len(colours), group


def test_a_logs_panel_says_when_there_were_no_warnings(tmp_path) -> None:
    import logging

    def log(rec: rr.RecordingStream) -> None:
        handler = viz.attach_warnings(rec)
        try:
            viz.log_info_if_quiet(rec, handler, "no warnings")
        finally:
            logging.getLogger().removeHandler(handler)

    bp = viz.blueprint(rrb.TextLogView(origin="/logs", name="warnings"))
    assert viewcheck.check(_recording(tmp_path, bp, log)) == []
    entities = viewcheck.read_entities(tmp_path / "unit.rrd")
    assert entities["/logs"].rows["time"] == 1
