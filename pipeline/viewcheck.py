"""What a person sees on opening a recording: its blueprint's views and the data each one shows.

Reads an ``.rrd`` back through Rerun's own reader (`rerun.chunk.RrdReader`): the blueprint store
(views, containers, the time panel) and the recording store (entities, their components, the
timelines they are logged on). `check` lists every view that would open empty:

* the blueprint must name the timeline it opens on (`rrb.TimePanel(timeline=...)`), and every
  `Tabs` container of several tabs must name its active tab;
* every view must match, with its origin and contents query, at least one entity that it can draw
  (`DRAWABLE` components per view class), logged on that timeline or static (a time series needs
  temporal data: a static scalar draws nothing);
* a time series view must query and show its whole range on that timeline (`viz.whole_range`,
  `viz.whole_axis`), because the viewer opens a file at its end and a window at the cursor would
  hide the start;
* a text log view must have at least one entry ("no warnings" is an entry, an empty panel is not).

Used by ``tests/core/test_recordings.py`` and ``tools/look.py``.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
from rerun.chunk import RrdReader

# Components a view class draws (prefixes of ``Archetype:field`` column names).
DRAWABLE: dict[str, tuple[str, ...]] = {
    "TimeSeries": ("Scalars:scalars",),
    "3D": (
        "Points3D:positions", "LineStrips3D:strips", "Boxes3D:half_sizes", "Arrows3D:vectors",
        "Cylinders3D:lengths", "Mesh3D:vertex_positions", "Ellipsoids3D:half_sizes",
        "Capsules3D:lengths", "Asset3D:blob",
    ),
    "2D": ("Points2D:positions", "LineStrips2D:strips", "Boxes2D:half_sizes", "Arrows2D:vectors",
           "Image:buffer"),
    "TextLog": ("TextLog:text",),
    "TextDocument": ("TextDocument:text",),
    "BarChart": ("BarChart:values",),
    "Dataframe": ("",),  # a table of whatever the entities hold
}
STATIC_OK = {"3D", "2D", "TextDocument", "BarChart", "Dataframe"}  # drawn on any timeline


@dataclass
class View:
    id: str
    kind: str
    name: str
    origin: str
    queries: list[str]
    whole_range_timelines: set[str] = field(default_factory=set)
    whole_axis: bool = False


@dataclass
class Blueprint:
    timeline: str | None
    views: dict[str, View]
    containers: dict[str, dict]
    root: str | None

    def tab_path(self, view_id: str) -> list[str]:
        """Names of the containers from the root down to `view_id`."""
        parents = {c: cid for cid, info in self.containers.items() for c in info["contents"]}
        names, node = [], view_id
        while node in parents:
            node = parents[node]
            names.append(self.containers[node].get("name") or self.containers[node]["kind"])
        return names[::-1]


@dataclass
class Entity:
    components: set[str] = field(default_factory=set)
    static: set[str] = field(default_factory=set)
    timelines: dict[str, set[str]] = field(default_factory=lambda: defaultdict(set))
    rows: dict[str, int] = field(default_factory=lambda: defaultdict(int))


@dataclass
class ViewReport:
    view: View
    entities: list[str]  # drawable entities with data on the open timeline (or static)
    problem: str | None
    tabs: list[str]

    def __str__(self) -> str:
        where = " > ".join(self.tabs + [self.view.name or self.view.id])
        state = self.problem or f"{len(self.entities)} entities"
        return f"[{self.view.kind}] {where} ({self.view.origin}): {state}"


def _first(column: pa.Array):
    values = column.to_pylist()
    return values[0][0] if values and values[0] else None


def read_blueprint(path: Path | str) -> Blueprint:
    """The views, containers and time panel of the recording's default blueprint."""
    reader = RrdReader(path)
    stores = reader.blueprints()
    if not stores:
        raise ValueError(f"{path}: no blueprint")
    props: dict[str, dict[str, pa.Array]] = defaultdict(dict)
    for chunk in reader.stream(store=stores[0]):
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name:
                props[chunk.entity_path][name] = batch.column(name)
    timeline = None
    if "/time_panel" in props and "TimePanelBlueprint:timeline" in props["/time_panel"]:
        timeline = _first(props["/time_panel"]["TimePanelBlueprint:timeline"])
    views, containers = {}, {}
    for entity, cols in props.items():
        if entity.startswith("/view/") and entity.count("/") == 2:
            vid = entity[1:]
            contents = props.get(f"{entity}/ViewContents", {}).get("ViewContents:query")
            queries = contents.to_pylist()[0] if contents is not None else ["$origin/**"]
            views[vid] = View(
                id=vid,
                kind=_first(cols["ViewBlueprint:class_identifier"]),
                name=_first(cols.get("ViewBlueprint:display_name", pa.array([[None]]))) or "",
                origin=_first(cols.get("ViewBlueprint:space_origin", pa.array([["/"]]))) or "/",
                queries=[q for line in queries for q in line.splitlines() if q.strip()],
                whole_range_timelines=_whole_ranges(props.get(f"{entity}/VisibleTimeRanges")),
                whole_axis=_whole_axis(props.get(f"{entity}/TimeAxis")),
            )
        elif entity.startswith("/container/"):
            active = cols.get("ContainerBlueprint:active_tab")
            containers[entity[1:]] = {
                "kind": {1: "Tabs", 2: "Horizontal", 3: "Vertical", 4: "Grid"}.get(
                    _first(cols["ContainerBlueprint:container_kind"]), "?"),
                "contents": cols["ContainerBlueprint:contents"].to_pylist()[0],
                "name": _first(cols.get("ContainerBlueprint:display_name", pa.array([[None]]))),
                "active_tab": _first(active) if active is not None else None,
            }
    root = None
    if "/viewport" in props:
        raw = props["/viewport"]["ViewportBlueprint:root_container"].to_pylist()[0]
        if raw:
            import uuid

            root = f"container/{uuid.UUID(bytes=bytes(raw[0]))}"
    return Blueprint(timeline, views, containers, root)


def _infinite(union: pa.UnionArray, i: int) -> bool:
    code = union.type_codes[i].as_py()
    return union.type[union.type.type_codes.index(code)].name == "Infinite"


def _whole_axis(cols: dict[str, pa.Array] | None) -> bool:
    """Whether the view's time axis spans everything (infinite at both ends)."""
    if not cols or "TimeAxis:view_range" not in cols:
        return False
    rng = cols["TimeAxis:view_range"].values
    return len(rng) > 0 and _infinite(rng.field("start"), 0) and _infinite(rng.field("end"), 0)


def _whole_ranges(cols: dict[str, pa.Array] | None) -> set[str]:
    """Timelines whose visible range is infinite at both ends."""
    if not cols or "VisibleTimeRanges:ranges" not in cols:
        return set()
    ranges = cols["VisibleTimeRanges:ranges"]
    items = ranges.values  # one row per view: the list of (timeline, range)
    start, end = items.field("range").field("start"), items.field("range").field("end")

    return {items.field("timeline")[i].as_py() for i in range(len(items))
            if _infinite(start, i) and _infinite(end, i)}


def read_entities(path: Path | str) -> dict[str, Entity]:
    """Every entity of the recording store: its components, static or on which timelines."""
    reader = RrdReader(path)
    entities: dict[str, Entity] = defaultdict(Entity)
    for chunk in reader.stream():
        if chunk.is_empty:
            continue
        ent = entities[chunk.entity_path]
        names = [n for n in chunk.to_record_batch().schema.names if ":" in n]
        ent.components.update(names)
        if chunk.is_static:
            ent.static.update(names)
        else:
            for timeline in chunk.timeline_names:
                ent.timelines[timeline].update(names)
                ent.rows[timeline] += chunk.num_rows
    return dict(entities)


def _matches(entity: str, view: View) -> bool:
    """Rerun's entity path filter: the most specific matching rule decides, `-` wins ties."""
    best: tuple[int, bool] | None = None
    for raw in view.queries:
        rule = raw.strip()
        include = not rule.startswith("-")
        rule = rule.lstrip("+-").strip().replace("$origin", view.origin.rstrip("/") or "")
        rule = "/" + rule.strip("/") if rule not in ("/", "/**") else rule
        if rule.endswith("/**"):
            base = rule[:-3] or "/"
            hit = entity == base or entity.startswith(base.rstrip("/") + "/")
        else:
            hit = entity == rule
        if hit:
            key = (len(rule), not include)
            if best is None or key > (best[0], not best[1]):
                best = (len(rule), include)
    return best is not None and best[1]


def report(path: Path | str) -> tuple[Blueprint, list[ViewReport]]:
    """Each view of the blueprint with the entities it draws on the timeline it opens on."""
    bp = read_blueprint(path)
    entities = read_entities(path)
    out = []
    for vid, view in sorted(bp.views.items(), key=lambda kv: kv[1].name):
        drawable = DRAWABLE.get(view.kind)
        tabs = bp.tab_path(vid)
        if drawable is None:
            out.append(ViewReport(view, [], f"unknown view class {view.kind}", tabs))
            continue
        shown = []
        for name, ent in entities.items():
            if not _matches(name, view):
                continue
            on_timeline = ent.timelines.get(bp.timeline or "", set())
            has = [c for c in on_timeline if c.startswith(drawable)]
            if view.kind in STATIC_OK:
                has += [c for c in ent.static if c.startswith(drawable)]
            if has:
                shown.append(name)
        problem = None
        if not shown:
            problem = f"no data on timeline {bp.timeline!r}"
        elif view.kind == "TimeSeries" and bp.timeline not in view.whole_range_timelines:
            problem = f"visible range on {bp.timeline!r} is not the whole range"
        elif view.kind == "TimeSeries" and not view.whole_axis:
            problem = "time axis is a window at the cursor, not the whole range"
        out.append(ViewReport(view, shown, problem, tabs))
    return bp, out


def check(path: Path | str) -> list[str]:
    """Every way the recording would open on an empty or partial panel; [] when none."""
    bp, views = report(path)
    problems = []
    if not bp.timeline:
        problems.append("the blueprint does not name the timeline it opens on")
    for cid, info in bp.containers.items():
        if info["kind"] == "Tabs" and len(info["contents"]) > 1 and not info["active_tab"]:
            problems.append(f"tabs {info['name'] or cid}: no active tab")
    if not views:
        problems.append("the blueprint has no view")
    problems += [str(v) for v in views if v.problem]
    return problems
