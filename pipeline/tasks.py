"""The paper's tasks and subtasks (Table 1): what each subtask reaches and what it is given.

Plain data, no I/O. Object names are the tracker's rigid bodies; a subtask's `target` is what its
end-effector (the wrist) reaches: an object (plus the grasp offset of `scene`), or a fixed point of
the scene (`mouth`, `rest`), or the pour point above the glass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.kinematics import PALM_DOWN, PALM_LEFT


@dataclass(frozen=True)
class Subtask:
    id: str  # the paper's "1-1" .. "3-3"
    task: str  # "drink" | "pour" | "shap"
    description: str
    target: str  # object name, or "mouth" | "rest" | "pour_point"
    palm: str  # "left" | "down" | "pour" (pronated by the pouring tilt)
    scored: bool  # position/orientation error measured here (paper 2.6.2.4)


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
        return [f"{o}_{a}" for o in self.objects for a in "xyz"]


TASKS: dict[str, Task] = {
    "drink": Task(
        "drink",
        1,
        ("glass",),
        (
            Subtask("1-1", "drink", "reach the glass", "glass", "left", True),
            Subtask("1-2", "drink", "reach the mouth", "mouth", "left", False),
            Subtask(
                "1-3", "drink", "reach the table for releasing the glass", "glass", "left", False
            ),
            Subtask("1-4", "drink", "go back to the rest position", "rest", "down", False),
        ),
    ),
    "pour": Task(
        "pour",
        2,
        ("bottle", "glass"),
        (
            Subtask("2-1", "pour", "reach the bottle", "bottle", "left", True),
            Subtask("2-2", "pour", "pour the water into the glass", "pour_point", "pour", True),
            Subtask(
                "2-3", "pour", "reach the table for releasing the bottle", "bottle", "left", False
            ),
            Subtask("2-4", "pour", "go back to the rest position", "rest", "down", False),
        ),
    ),
    "shap": Task(
        "shap",
        3,
        ("sphere", "target"),
        (
            Subtask("3-1", "shap", "reach the sphere", "sphere", "down", True),
            Subtask("3-2", "shap", "move the sphere to another position", "target", "down", True),
            Subtask("3-3", "shap", "go back to the rest position", "rest", "down", False),
        ),
    ),
}

SUBTASKS: dict[str, Subtask] = {s.id: s for t in TASKS.values() for s in t.subtasks}
SUBTASK_IDS: tuple[str, ...] = tuple(SUBTASKS)
OBJECTS: tuple[str, ...] = ("glass", "bottle", "sphere", "target")


def palm_direction(palm: str) -> np.ndarray:
    """Desired palm normal in the base frame for 'left' and 'down' (the pour tilts from left)."""
    if palm == "left":
        return PALM_LEFT.copy()
    if palm == "down":
        return PALM_DOWN.copy()
    raise KeyError(f"palm '{palm}' has no fixed direction (pouring tilts from 'left')")
