"""One task definition, one set of targets: what every planner is given and every index scores.

The paper measures each planner against targets it defines from the objects (section 2.6.2.4,
eqs 27-34): a wrist position and a hand orientation per scored subtask. `build_targets` turns a
task's object positions (B rows) into one `Targets` object holding, for every subtask of the
task, the wrist point and the hand axis + direction it must reach; `evaluate` builds it once per
task and subject batch and passes the same object to the DMP planner, to both IK baselines and to
the scoring. The simulator's demonstrator reaches the same points and turns the hand by the same
rules (`Subtask.orientation`), and the runtime planner's adaptation takes its wrist points and
fixed orientations from `wrist_target_map` / `fixed_orientation` below.

Wrist points (`Subtask.target`)
-------------------------------
* an object: its position + the scene's grasp offset (``scene.json: grasp_offset``);
* ``pour_point``: the glass + ``pour_offset`` (where the volunteer's wrist is while pouring);
* ``mouth``: the scene's mouth point;
* ``rest``: the pose of the rest posture (forward kinematics of the rest joints with the
  subject's arm), not a fixed wrist point: a posture every arm can take (the rest point of the
  scene is where the 0.33/0.30 m volunteer's wrist rests, out of reach of the rest posture of
  another arm, and for short arms not reachable with the palm down).

Hand orientation (`Subtask.orientation`), hand frame of `pipeline.core.kinematics`
-------------------------------------------------------------------------------------
* ``palm_left``  (1-1, 1-3, 2-1, 2-3): palm normal x_H to +y_B — eq. 29 (the paper's X_ee is the
  palm normal: its "palm of the hand pointing left", eq. 25, makes alpha_1 = 0);
* ``thumb_left`` (3-1, 3-2): thumb-side axis y_H to +y_B — eq. 30 with Z_ee read as the axis
  that lies on +y_B when the palm is down and the forearm points forward (the paper's frame
  figure is not in the text; `docs/scoreboard.md` discusses the reading);
* ``pour`` (2-2): scored by the tilt beta (eqs 32-34); planners that need a direction are given
  the palm normal pronated by `pour_pronation` from +y_B towards -z_B;
* ``mouth`` (1-2, not scored by the paper): the volunteer's demonstrated palm normal at the mouth
  (eq. 25's +y_B needs shoulder adduction there, outside the NESM's sAA range: see
  `orientation_sweep`);
* ``rest`` (1-4, 2-4, 3-3): the palm normal of the rest posture.

`orientation_sweep` is the feasibility check behind the report's "cannot be met" statements: at
a wrist point it sweeps the arm's redundancy (the swivel angle, `kinematics`) and, for each swivel
angle, finds the wPS inside its range that brings the hand axis nearest the target direction
(closed form, `kinematics.wps_phase`), keeping only postures whose joints lie inside the given
ranges.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.core import kinematics as kin
from pipeline.core.errors import InputError
from pipeline.core.tasks import SUBTASKS, TASKS

LEFT = kin.PALM_LEFT.copy()  # Y_0 of eqs 29-30 and 34: +y_B
DOWN = kin.PALM_DOWN.copy()


class TargetError(InputError):
    """Targets cannot be built from what was given (missing scene key or object, bad shape)."""


# --------------------------------------------------------------------------- scene geometry


@dataclass(frozen=True, eq=False)
class Geometry:
    """Fixed points of the scene (``scene.json``), base frame [m].

    Attributes
    ----------
    mouth : (3,)
        Wrist point while drinking.
    rest_point : (3,)
        The volunteer's wrist at rest (the simulator's; targets use the rest posture's pose).
    grasp_offset : {object: (3,)}
        Wrist minus object reference point when grasped.
    pour_offset : (3,)
        Wrist minus glass while pouring.
    """

    mouth: np.ndarray
    rest_point: np.ndarray
    grasp_offset: Mapping[str, np.ndarray]
    pour_offset: np.ndarray

    @classmethod
    def from_scene(cls, scene: Mapping[str, Any]) -> Geometry:
        """From the parsed ``scene.json``; raises `TargetError` naming a missing or bad key."""

        def vec(path: str) -> np.ndarray:
            node: Any = scene
            for part in path.split("."):
                if not isinstance(node, Mapping) or part not in node:
                    raise TargetError(f"scene.json: missing key '{path}'")
                node = node[part]
            arr = np.asarray(node, dtype=float)
            if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                raise TargetError(f"scene.json: '{path}' must be 3 finite numbers, got {node!r}")
            return arr

        grasp = scene.get("grasp_offset") if isinstance(scene, Mapping) else None
        if not isinstance(grasp, Mapping):
            raise TargetError("scene.json: missing key 'grasp_offset'")
        return cls(mouth=vec("mouth"), rest_point=vec("rest"),
                   grasp_offset={o: vec(f"grasp_offset.{o}") for o in grasp},
                   pour_offset=vec("pour_offset"))


def wrist_target_map(subtask_id: str, geometry: Geometry) -> tuple[str | None, np.ndarray] | None:
    """How a subtask's wrist target follows from the objects: ``(object, offset)`` with target =
    object position + offset, ``(None, point)`` for a fixed scene point, None for rest (a
    posture, see the module docstring).

    The one definition the runtime planner's adaptation (`planner.scene.target_map`) and
    `build_targets` share.
    """
    sub = SUBTASKS[subtask_id]
    if sub.target == "rest":
        return None
    if sub.target == "mouth":
        return None, geometry.mouth.copy()
    if sub.target == "pour_point":
        return "glass", geometry.pour_offset.copy()
    if sub.target not in geometry.grasp_offset:
        raise TargetError(f"scene.json: no grasp_offset for '{sub.target}' (subtask {subtask_id})")
    return sub.target, np.asarray(geometry.grasp_offset[sub.target], float).copy()


def fixed_orientation(subtask_id: str) -> tuple[str, np.ndarray] | None:
    """``(hand axis, direction (3,))`` where the task definition alone fixes the orientation
    target (``palm_left``, ``thumb_left``); None where it depends on data (pour, mouth, rest)."""
    rule = SUBTASKS[subtask_id].orientation
    if rule == "palm_left":
        return "palm", LEFT.copy()
    if rule == "thumb_left":
        return "thumb", LEFT.copy()
    return None


def pour_palm_direction(pronation: float) -> np.ndarray:
    """Palm normal (3,) turned from +y_B (palm left) towards -z_B (palm down) by `pronation`."""
    return np.cos(pronation) * LEFT + np.sin(pronation) * DOWN


# --------------------------------------------------------------------------- the targets


@dataclass(frozen=True, eq=False)
class SubtaskTarget:
    """What one subtask is given and scored on, for B rows (base frame).

    Attributes
    ----------
    subtask : str
    wrist : (B, 3) [m]
        Wrist-centre target.
    axis : "palm" | "thumb"
        Hand axis the orientation target constrains (x_H or y_H).
    direction : (B, 3)
        Unit vector the axis must point along.
    glass : (B, 3) or None
        Glass position [m] (subtask 2-2, eq. 31).
    tip_in_hand : (3,) or None
        Bottle tip in the hand frame [m] (subtask 2-2, eq. 33).
    """

    subtask: str
    wrist: np.ndarray
    axis: str
    direction: np.ndarray
    glass: np.ndarray | None = None
    tip_in_hand: np.ndarray | None = None

    @property
    def scored(self) -> bool:
        return SUBTASKS[self.subtask].scored

    @property
    def orientation(self) -> str:
        return SUBTASKS[self.subtask].orientation

    def rows(self, keep: np.ndarray) -> SubtaskTarget:
        """The same target for a subset of rows (boolean or index array)."""
        return SubtaskTarget(self.subtask, self.wrist[keep], self.axis, self.direction[keep],
                             None if self.glass is None else self.glass[keep], self.tip_in_hand)


@dataclass(frozen=True, eq=False)
class Targets:
    """The targets of every subtask of one task for B rows (positions x subjects).

    Attributes
    ----------
    task : str
    upper_arm, forearm : (B,) [m]
        The arm the targets were built for (rest depends on it).
    rest_q : (B, 5) [rad]
        The rest posture every chain starts from.
    subtasks : {subtask id: SubtaskTarget}
    """

    task: str
    upper_arm: np.ndarray
    forearm: np.ndarray
    rest_q: np.ndarray
    subtasks: Mapping[str, SubtaskTarget]

    def __getitem__(self, subtask_id: str) -> SubtaskTarget:
        return self.subtasks[subtask_id]

    def __len__(self) -> int:
        return len(self.upper_arm)


def build_targets(
    task_id: str,
    objects: Mapping[str, np.ndarray],
    geometry: Geometry,
    rest_q: np.ndarray,
    upper_arm: np.ndarray | float,
    forearm: np.ndarray | float,
    mouth_palm: np.ndarray,
    pour_pronation: float,
    tip_in_hand: np.ndarray,
) -> Targets:
    """The targets of every subtask of `task_id` at B rows.

    Parameters
    ----------
    task_id : "drink" | "pour" | "shap"
    objects : {object: (B, 3)} [m]
        Base-frame positions of the task's objects.
    geometry : Geometry
    rest_q : (5,) or (B, 5) [rad]
        The rest posture.
    upper_arm, forearm : float or (B,) [m]
    mouth_palm : (3,)
        Palm normal target at the mouth (the volunteer's demonstrated one).
    pour_pronation : float [rad]
        Nominal pour palm for planners that need a direction (2-2).
    tip_in_hand : (3,) [m]
        Bottle tip in the hand frame (eq. 33).
    """
    if task_id not in TASKS:
        raise TargetError(f"unknown task {task_id!r} (known: {', '.join(TASKS)})")
    task = TASKS[task_id]
    missing = [o for o in task.objects if o not in objects]
    if missing:
        raise TargetError(f"task {task_id}: object positions missing for {missing}")
    objs = {o: np.atleast_2d(np.asarray(objects[o], float)) for o in task.objects}
    n = len(next(iter(objs.values())))
    if any(p.shape != (n, 3) for p in objs.values()):
        raise TargetError(f"task {task_id}: object arrays must all be ({n}, 3)")
    ua = np.broadcast_to(np.asarray(upper_arm, float), (n,)).copy()
    fa = np.broadcast_to(np.asarray(forearm, float), (n,)).copy()
    rest = np.broadcast_to(np.asarray(rest_q, float), (n, 5)).copy()
    rest_pose = kin.forward_kinematics(rest, ua, fa)
    mouth = np.asarray(mouth_palm, float)
    mouth = mouth / np.linalg.norm(mouth)
    out: dict[str, SubtaskTarget] = {}
    for sub in task.subtasks:
        mapping = wrist_target_map(sub.id, geometry)
        if mapping is None:
            wrist = rest_pose.wrist.copy()
        elif mapping[0] is None:
            wrist = np.tile(mapping[1], (n, 1))
        else:
            wrist = objs[mapping[0]] + mapping[1]
        fixed = fixed_orientation(sub.id)
        if fixed is not None:
            axis, direction = fixed[0], np.tile(fixed[1], (n, 1))
        elif sub.orientation == "pour":
            axis, direction = "palm", np.tile(pour_palm_direction(pour_pronation), (n, 1))
        elif sub.orientation == "mouth":
            axis, direction = "palm", np.tile(mouth, (n, 1))
        else:  # rest
            axis, direction = "palm", rest_pose.palm_normal.copy()
        pour = sub.orientation == "pour"
        out[sub.id] = SubtaskTarget(
            subtask=sub.id, wrist=wrist, axis=axis, direction=direction,
            glass=objs["glass"].copy() if pour else None,
            tip_in_hand=np.asarray(tip_in_hand, float).copy() if pour else None,
        )
    return Targets(task_id, ua, fa, rest, out)


# --------------------------------------------------------------------------- angles, feasibility


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (...) [rad] between vectors (..., 3)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    cos = np.sum(a * b, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.arccos(np.clip(cos, -1.0, 1.0))


def axis_angle(hand: np.ndarray, axis: str, direction: np.ndarray) -> np.ndarray:
    """Angle (...) [rad] between hand `axis` of hand frames (..., 3, 3) and `direction`."""
    return angle_between(hand[..., :, kin.HAND_AXES[axis]], direction)


def mean_direction(vectors: np.ndarray) -> np.ndarray:
    """Unit mean direction (3,) of vectors (n, 3) (each normalised first)."""
    v = np.asarray(vectors, float)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    m = v.mean(axis=0)
    norm = np.linalg.norm(m)
    if not np.isfinite(norm) or norm < 1e-9:
        raise TargetError("mean direction of opposite or empty vectors is undefined")
    return m / norm


def clamp_wps(phase: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """The wPS in [lo, hi] nearest (on the circle) to `phase` (...) [rad]: the best one for
    the hand axis, since R cos(q5 - phase) falls monotonically with the angular distance."""
    def dist(a: np.ndarray) -> np.ndarray:
        return np.abs((a - phase + np.pi) % (2 * np.pi) - np.pi)

    inside = (phase >= lo) & (phase <= hi)
    lo_a, hi_a = np.full_like(phase, lo), np.full_like(phase, hi)
    return np.where(inside, phase, np.where(dist(lo_a) <= dist(hi_a), lo_a, hi_a))


@dataclass(frozen=True, eq=False)
class SwivelSweep:
    """`orientation_sweep` over P wrist points and G swivel angles.

    Attributes
    ----------
    gamma : (G,) [rad]
        The swivel grid.
    q : (P, G, 5) [rad]
        The posture at each (point, swivel), wPS at its best value inside its range.
    error : (P, G) [rad]
        Angle between the hand axis and the target direction; inf where a NESM joint leaves
        the ranges.
    """

    gamma: np.ndarray
    q: np.ndarray
    error: np.ndarray

    def best(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per point: the smallest error (P,) [rad] (inf: no posture inside the ranges), its
        swivel angle (P,) [rad] and posture (P, 5)."""
        k = np.argmin(self.error, axis=1)
        rows = np.arange(len(k))
        return self.error[rows, k], self.gamma[k], self.q[rows, k]


def orientation_sweep(
    wrist: np.ndarray,
    axis: str,
    direction: np.ndarray,
    upper_arm: float,
    forearm: float,
    limits_rad: np.ndarray,
    n_gamma: int = 720,
) -> SwivelSweep:
    """How close hand `axis` can get to `direction` at each wrist point, over every swivel angle.

    Parameters
    ----------
    wrist : (P, 3) [m]
        Wrist points (must be within reach).
    axis : "palm" | "thumb"
    direction : (3,) or (P, 3)
        Target direction per point.
    upper_arm, forearm : float [m]
    limits_rad : (5, 2)
        Joint ranges the posture must stay in (the NESM joints filter the swivel angles, wPS is
        clamped into its range).
    n_gamma : int
        Swivel grid size over (-pi, pi].

    Returns
    -------
    SwivelSweep
    """
    wrist = np.atleast_2d(np.asarray(wrist, float))
    limits_rad = np.asarray(limits_rad, float)
    gamma = np.linspace(-np.pi, np.pi, n_gamma, endpoint=False) + np.pi / n_gamma
    d = np.broadcast_to(np.asarray(direction, float), wrist.shape)
    q = kin.inverse_kinematics_swivel(wrist[:, None, :], gamma[None, :], upper_arm, forearm)
    phase, reach = kin.wps_phase(q, axis, d[:, None, :])
    q[..., 4] = clamp_wps(phase, limits_rad[4, 0], limits_rad[4, 1])
    error = np.arccos(np.clip(reach * np.cos(q[..., 4] - phase), -1.0, 1.0))
    inside = np.all((q[..., :4] >= limits_rad[:4, 0] - 1e-9)
                    & (q[..., :4] <= limits_rad[:4, 1] + 1e-9), axis=-1)
    return SwivelSweep(gamma=gamma, q=q, error=np.where(inside, error, np.inf))


def binding_joint(
    wrist: np.ndarray,
    axis: str,
    direction: np.ndarray,
    upper_arm: float,
    forearm: float,
    limits_rad: np.ndarray,
    threshold_rad: float,
    relax_rad: float = np.deg2rad(45.0),
    n_gamma: int = 360,
) -> np.ndarray:
    """Which joint limit keeps each point from meeting `threshold_rad`: the (joint, side) whose
    relaxation alone by `relax_rad` makes the threshold reachable, as "sAA upper" etc.; "" where
    it is already met, "no single limit" where no single relaxation by `relax_rad` suffices
    (str array (P,))."""
    base = orientation_sweep(wrist, axis, direction, upper_arm, forearm, limits_rad,
                             n_gamma).best()[0]
    out = np.full(len(base), "no single limit", dtype=object)
    out[base <= threshold_rad] = ""
    todo = base > threshold_rad
    for j, name in enumerate(kin.JOINTS):
        for side, label in ((0, "lower"), (1, "upper")):
            if not np.any(todo):
                break
            relaxed = np.array(limits_rad, float)
            relaxed[j, side] += relax_rad * (1 if side else -1)
            err = orientation_sweep(np.atleast_2d(wrist)[todo], axis,
                                    np.broadcast_to(direction, np.atleast_2d(wrist).shape)[todo],
                                    upper_arm, forearm, relaxed, n_gamma).best()[0]
            fixed = np.flatnonzero(todo)[err <= threshold_rad]
            out[fixed] = f"{name} {label}"
            todo[fixed] = False
    return out.astype(str)
