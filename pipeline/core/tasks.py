"""The paper's tasks and subtasks (Table 1): what each subtask reaches and what it is given.

Plain data, no I/O. Object names are the tracker's rigid bodies; a subtask's `target` is what its
end-effector (the wrist) reaches: an object (plus the grasp offset of `scene`), or a fixed point of
the scene (`mouth`, `rest`), or the pour point above the glass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core.kinematics import PALM_DOWN, PALM_LEFT


def object_columns(objects: tuple[str, ...] | list[str]) -> list[str]:
    """The table columns of object positions: ``<object>_x, _y, _z`` per object, in order."""
    return [f"{o}_{a}" for o in objects for a in "xyz"]


@dataclass(frozen=True)
class Subtask:
    id: str  # the paper's "1-1" .. "3-3"
    task: str  # "drink" | "pour" | "shap"
    description: str
    target: str  # object name, or "mouth" | "rest" | "pour_point"
    # The palm constraint the paper's swivel IK applies (eqs 24-25): "left" | "down" | "pour";
    # kept for the rest posture (palm down on the table) and reference. What a subtask is given
    # and scored on is `orientation`.
    palm: str
    scored: bool  # position/orientation error measured here (paper 2.6.2.4)
    # Network inputs: the objects whose positions fix where the subtask starts and ends (the
    # paper feeds each network "the Cartesian target positions to be reached"; a subtask that
    # starts at one object and ends at another needs both). A subsequence of the task's objects.
    inputs: tuple[str, ...] = ()
    # The hand orientation the subtask is given as its target and scored on
    # (`pipeline.core.targets`): "palm_left" (palm normal to +y_B, eq. 29; eq. 25 for the
    # swivel IK), "thumb_left" (thumb-side axis to +y_B, eq. 30), "pour" (tilt beta, eqs 32-34),
    # "mouth" (the volunteer's demonstrated palm at the mouth; not scored by the paper),
    # "rest" (the rest posture's own pose).
    orientation: str = ""

    def input_columns(self) -> list[str]:
        return object_columns(self.inputs)


@dataclass(frozen=True)
class Task:
    id: str
    number: int
    objects: tuple[str, ...]  # network context: these objects' positions, in this order
    subtasks: tuple[Subtask, ...]

    @property
    def context_size(self) -> int:
        return 3 * len(self.objects)

    def context_columns(self) -> list[str]:
        return object_columns(self.objects)


def _sub(sid: str, task: str, description: str, target: str, palm: str, scored: bool,
         inputs: tuple[str, ...], orientation: str) -> Subtask:
    return Subtask(sid, task, description, target, palm, scored, inputs, orientation)


TASKS: dict[str, Task] = {
    "drink": Task("drink", 1, ("glass",), (
        _sub("1-1", "drink", "reach the glass", "glass", "left", True, ("glass",), "palm_left"),
        _sub("1-2", "drink", "reach the mouth", "mouth", "left", False, ("glass",), "mouth"),
        _sub("1-3", "drink", "reach the table for releasing the glass", "glass", "left", False,
             ("glass",), "palm_left"),
        _sub("1-4", "drink", "go back to the rest position", "rest", "down", False, ("glass",),
             "rest"),
    )),
    "pour": Task("pour", 2, ("bottle", "glass"), (
        _sub("2-1", "pour", "reach the bottle", "bottle", "left", True, ("bottle",),
             "palm_left"),
        _sub("2-2", "pour", "pour the water into the glass", "pour_point", "pour", True,
             ("bottle", "glass"), "pour"),
        _sub("2-3", "pour", "reach the table for releasing the bottle", "bottle", "left", False,
             ("bottle", "glass"), "palm_left"),
        _sub("2-4", "pour", "go back to the rest position", "rest", "down", False, ("bottle",),
             "rest"),
    )),
    "shap": Task("shap", 3, ("sphere", "target"), (
        _sub("3-1", "shap", "reach the sphere", "sphere", "down", True, ("sphere",),
             "thumb_left"),
        _sub("3-2", "shap", "move the sphere to another position", "target", "down", True,
             ("sphere", "target"), "thumb_left"),
        _sub("3-3", "shap", "go back to the rest position", "rest", "down", False, ("target",),
             "rest"),
    )),
}

SUBTASKS: dict[str, Subtask] = {s.id: s for t in TASKS.values() for s in t.subtasks}


def _check_inputs() -> None:
    """Every subtask has inputs, in its task's context order (the planner places them so)."""
    for sub in SUBTASKS.values():
        order = TASKS[sub.task].objects
        if not sub.inputs or tuple(o for o in order if o in sub.inputs) != sub.inputs:
            raise ValueError(f"subtask {sub.id}: inputs {sub.inputs} are not a subsequence of "
                             f"task {sub.task}'s objects {order}")


_check_inputs()
ORIENTATIONS: tuple[str, ...] = ("palm_left", "thumb_left", "pour", "mouth", "rest")
if any(s.orientation not in ORIENTATIONS for s in SUBTASKS.values()):
    raise ValueError("every subtask needs an orientation rule out of " + ", ".join(ORIENTATIONS))
SUBTASK_IDS: tuple[str, ...] = tuple(SUBTASKS)
OBJECTS: tuple[str, ...] = ("glass", "bottle", "sphere", "target")
OBJECT_COLUMNS: tuple[str, ...] = tuple(object_columns(OBJECTS))


def palm_direction(palm: str) -> np.ndarray:
    """Desired palm normal in the base frame for 'left' and 'down' (the pour tilts from left)."""
    if palm == "left":
        return PALM_LEFT.copy()
    if palm == "down":
        return PALM_DOWN.copy()
    raise KeyError(f"palm '{palm}' has no fixed direction (pouring tilts from 'left')")
