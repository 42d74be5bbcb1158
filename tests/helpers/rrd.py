"""Checks of a stage's Rerun recording as a person opening it would see it (tests of .rrd files)."""

from __future__ import annotations

from pathlib import Path

from pipeline import viewcheck
from pipeline.core.viz import TIMELINE


def assert_opens_on_content(rrd: Path) -> viewcheck.Blueprint:
    """Every view of the recording's blueprint has data on the timeline it opens on."""
    problems = viewcheck.check(rrd)
    assert not problems, f"{rrd.name}:\n  " + "\n  ".join(problems)
    blueprint, _ = viewcheck.report(rrd)
    assert blueprint.timeline == TIMELINE
    return blueprint


def driven_arms(rrd: Path) -> list[str]:
    """Entities holding a URDF arm (`viz.Arm`): the loader's link geometry under them, and each
    of the five revolute joints' child links moved on the `time` timeline (more than one pose)
    by their ``<arm>/transforms`` entity."""
    from collections import Counter

    from rerun.chunk import RrdReader

    entities = viewcheck.read_entities(rrd)
    moved: dict[str, Counter] = {}
    for chunk in RrdReader(rrd).stream():
        if chunk.is_static or not chunk.entity_path.endswith("/transforms"):
            continue
        if TIMELINE not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        if "Transform3D:child_frame" not in batch.schema.names:
            continue
        frames = [row[0] for row in batch.column("Transform3D:child_frame").to_pylist() if row]
        moved.setdefault(chunk.entity_path[: -len("/transforms")], Counter()).update(
            f.split("/")[-1] for f in frames)
    links = ("shoulder_aa_link", "shoulder_fe_link", "upper_arm_link", "forearm_link",
             "wrist_link")
    arms = []
    for arm, counts in moved.items():
        geometry = any(e.startswith(f"{arm}/") and "Cylinders3D:lengths" in ent.static
                       for e, ent in entities.items())
        if geometry and all(counts[link] > 1 for link in links):
            arms.append(arm)
    return sorted(arms)
