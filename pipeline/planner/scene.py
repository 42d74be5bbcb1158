"""The planner's reach targets from ``scene.json``: the scene's points and each subtask's target.

`target_map` is what `build_planner` stores per subtask (the object whose position plus a grasp
offset is the wrist target, or a fixed scene point), the one definition of
`pipeline.core.targets` the scoring uses too.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from pipeline.core.targets import Geometry, wrist_target_map
from pipeline.core.tasks import OBJECTS, SUBTASKS, TASKS
from pipeline.planner.errors import PlannerError
from pipeline.planner.runtime import CONTEXT_SIZE


def scene_points(scene: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Reach geometry from ``scene.json``: mouth and rest points, grasp offsets, pour offset [m].

    Raises `PlannerError` naming the missing key.
    """

    def vec(value: Any, key: str) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        if arr.shape != (3,) or not np.isfinite(arr).all():
            raise PlannerError(f"scene.json: '{key}' must be 3 finite numbers, got {value!r}")
        return arr

    def get(path: str) -> Any:
        node: Any = scene
        for part in path.split("."):
            if not isinstance(node, Mapping) or part not in node:
                raise PlannerError(f"scene.json: missing key '{path}'")
            node = node[part]
        return node

    out = {"mouth": vec(get("mouth"), "mouth"), "rest": vec(get("rest"), "rest"),
           "pour_offset": vec(get("pour_offset"), "pour_offset")}
    for obj in OBJECTS:
        out[f"grasp_{obj}"] = vec(get(f"grasp_offset.{obj}"), f"grasp_offset.{obj}")
    return out


def target_map(subtask: str, points: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The reach target of a subtask as P_d = S · context + o: S (3, 6), o (3,).

    From the one definition of `pipeline.core.targets.wrist_target_map`: an object target
    selects that object's columns of the (zero-padded) context and adds its grasp offset; the
    pour point is the glass plus the pour offset; the mouth is fixed. Rest has no wrist point
    (a posture: `adapt` is 0 there) and maps to S = 0, o = the scene's rest point.
    """
    st = SUBTASKS[subtask]
    task = TASKS[st.task]
    geometry = Geometry(mouth=points["mouth"], rest_point=points["rest"],
                        grasp_offset={o: points[f"grasp_{o}"] for o in OBJECTS},
                        pour_offset=points["pour_offset"])
    sel = np.zeros((3, CONTEXT_SIZE))
    mapping = wrist_target_map(subtask, geometry)
    if mapping is None:
        return sel, points["rest"].copy()
    obj, offset = mapping
    if obj is None:
        return sel, offset
    if obj not in task.objects:
        raise PlannerError(f"subtask {subtask}: target object '{obj}' is not in its context")
    j = task.objects.index(obj)
    sel[:, 3 * j: 3 * j + 3] = np.eye(3)
    return sel, offset
