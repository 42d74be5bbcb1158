"""The scene and the protocol's object positions (paper 2.6.1, Figure 9).

Pure functions of `ProtocolParams` and a seed. Every object's *wrist target* (object + grasp
offset, or the pour point) lies in one annular sector around the shoulder: 3-D shoulder-wrist
distance d in ``workspace.distance_m``, azimuth in ``workspace.azimuth_deg``. With
d in [0.41, 0.53] m every target is reachable inside the mechanical ranges by every GCA arm:
eFE <= 120 deg needs d >= 2 * 0.38 m * sin(30 deg) = 0.38 m for the 0.38/0.38 arm (eq. 20), and
0.30/0.30 reaches at most 0.60 m (``tests/test_sim_scene.py`` checks it with the kinematics).

* Training positions follow the figure's layout: a fan of rings and rays filling the sector
  (41 glass positions, 15 bottle/glass placements, 25 sphere starts with their targets).
* Evaluation positions (238 / 75 / 125) are uniform by area in the same sector shrunk by
  ``eval_margin_*``, so the training positions cover them with a margin.
* With an `OrientationFeasibility` (``workspace.orientation_feasible``, the default) both keep
  only the part of the sector where the task can be done as the paper scores it: at every scored
  subtask with a fixed hand orientation (1-1, 2-1: palm normal; 3-1, 3-2: thumb side to +y_B,
  eqs 29-30), for the volunteer and every GCA-sim arm, some posture inside the mechanical and
  physiological ranges brings the axis within ``workspace.orientation_deg`` (pi/12 less 1 deg).
  Figure 9's workspace is "the workspace reached during the assistive tasks"; a lab places
  objects where the device can do the task, and the paper's DMP succeeds at all of its
  positions. Without it, the sector's medial part (a palm normal on +y_B needs the forearm near
  the x-z plane, and the NESM has no shoulder adduction) asks for grasps no in-range posture can
  make.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from pipeline.core import targets as tg
from pipeline.core.errors import ParamsError
from pipeline.core.tasks import OBJECT_COLUMNS, OBJECTS, TASKS
from pipeline.simulate.params import ProtocolParams

TASK_OBJECTS: dict[str, tuple[str, ...]] = {t: task.objects for t, task in TASKS.items()}
POSITION_COLUMNS = ["task", "position_index", *OBJECT_COLUMNS]


@dataclass(frozen=True)
class Scene:
    """Fixed scene geometry (base frame, m)."""

    table_z: float  # objects' reference points (their bases) stand on the table
    mouth: np.ndarray  # (3,)
    rest: np.ndarray
    head: np.ndarray
    grasp_offset: dict[str, np.ndarray]  # object -> wrist minus object (3,)
    pour_offset: np.ndarray  # pour point (wrist) minus glass
    tracker_rotation: np.ndarray  # (3, 3) R, p_base = R p_tracker + t
    tracker_translation: np.ndarray  # (3,)

    @classmethod
    def from_params(cls, p: ProtocolParams) -> Scene:
        rot = Rotation.from_euler("xyz", p.tracker_to_base.rpy_deg, degrees=True).as_matrix()
        return cls(
            table_z=p.table_z_m,
            mouth=np.array(p.mouth_m),
            rest=np.array(p.rest_m),
            head=np.array(p.head_m),
            grasp_offset={o: np.array(getattr(p.grasp_offset_m, o)) for o in OBJECTS},
            pour_offset=np.array(p.pour.offset_m),
            tracker_rotation=rot,
            tracker_translation=np.array(p.tracker_to_base.translation_m),
        )

    def target_z(self, obj: str) -> float:
        """Height of the wrist target of an object standing on the table."""
        return float(self.table_z + self.grasp_offset[obj][2])

    def base_to_tracker(self, p_base: np.ndarray) -> np.ndarray:
        """Points (..., 3) from the base frame to the tracker frame."""
        return (np.asarray(p_base) - self.tracker_translation) @ self.tracker_rotation

    def to_json(self) -> str:
        quat = Rotation.from_matrix(self.tracker_rotation).as_quat()
        t = np.eye(4)
        t[:3, :3], t[:3, 3] = self.tracker_rotation, self.tracker_translation
        doc = {
            "frame": "base: right shoulder centre, x forward, y left, z up; metres",
            "table_z": self.table_z,
            "mouth": self.mouth.tolist(),
            "rest": self.rest.tolist(),
            "head": self.head.tolist(),
            "grasp_offset": {k: v.tolist() for k, v in self.grasp_offset.items()},
            "pour_offset": self.pour_offset.tolist(),
            "tracker_to_base": {
                "convention": "p_base = R p_tracker + translation",
                "translation": self.tracker_translation.tolist(),
                "quaternion_xyzw": quat.tolist(),
                "matrix": t.tolist(),
            },
        }
        return json.dumps(doc, indent=2, sort_keys=True) + "\n"


@dataclass(frozen=True, eq=False)
class OrientationFeasibility:
    """Where the scored hand orientations can be met inside the joint ranges, for every arm.

    Attributes
    ----------
    arms : (A, 2) [m]
        Upper arm and forearm lengths of every arm the positions must suit (the volunteer and
        the GCA-sim grid, which holds the default CA subject).
    limits_rad : (5, 2)
        Ranges the posture must stay in (mechanical and physiological, intersected).
    threshold_rad : float
        The largest hand-axis error allowed (eq. 36's pi/12 less the margin).
    n_gamma : int
        Swivel grid of `pipeline.core.targets.orientation_sweep`.
    """

    arms: np.ndarray
    limits_rad: np.ndarray
    threshold_rad: float
    n_gamma: int = 180

    def subtasks(self, task: str) -> list[tuple[str, str, str]]:
        """``(subtask id, object, hand axis)`` of `task`'s scored subtasks with a fixed
        orientation target."""
        out = []
        for sub in TASKS[task].subtasks:
            fixed = tg.fixed_orientation(sub.id)
            if sub.scored and fixed is not None and sub.target in OBJECTS:
                out.append((sub.id, sub.target, fixed[0]))
        return out

    def feasible(self, task: str, wrist: dict[str, np.ndarray]) -> np.ndarray:
        """(n,) bool: every checked subtask whose object is in `wrist` (object -> wrist targets
        (n, 3) [m]) can be met by every arm (targets out of an arm's reach cannot)."""
        n = len(next(iter(wrist.values())))
        ok = np.ones(n, bool)
        for _sid, obj, axis in self.subtasks(task):
            if obj not in wrist:
                continue
            points = np.asarray(wrist[obj], float)
            dist = np.linalg.norm(points, axis=-1)
            for upper, fore in self.arms:
                reach = (dist < upper + fore - 1e-9) & (dist > abs(upper - fore) + 1e-9) & ok
                err = np.full(n, np.inf)
                if reach.any():
                    err[reach] = tg.orientation_sweep(
                        points[reach], axis, tg.LEFT, float(upper), float(fore),
                        self.limits_rad, self.n_gamma).best()[0]
                ok &= err <= self.threshold_rad
        return ok


def fan_point(distance: np.ndarray, azimuth: np.ndarray, z: float | np.ndarray) -> np.ndarray:
    """Points (..., 3) at 3-D shoulder distance `distance` [m], azimuth [rad] and height z."""
    distance, azimuth = np.asarray(distance, float), np.asarray(azimuth, float)
    horizontal = np.sqrt(np.maximum(distance**2 - np.asarray(z) ** 2, 0.0))
    z = np.broadcast_to(np.asarray(z, float), horizontal.shape)
    return np.stack([horizontal * np.cos(azimuth), horizontal * np.sin(azimuth), z], -1)


def polar(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3-D distance, azimuth [rad]) of points (..., 3)."""
    points = np.asarray(points, float)
    return np.linalg.norm(points, axis=-1), np.arctan2(points[..., 1], points[..., 0])


def fan_grid(n: int, d_range: tuple[float, float], az_range: tuple[float, float]) -> np.ndarray:
    """`n` (distance, azimuth) pairs (n, 2) on rings x rays filling the sector, like Figure 9:
    rings evenly spaced in distance, points per ring in proportion to the ring's arc length,
    ends of every ring on the sector's edges."""
    n_rings = max(1, round(np.sqrt(n / 2.0)))
    d = np.linspace(*d_range, n_rings) if n_rings > 1 else np.array([np.mean(d_range)])
    share = d / d.sum() * n
    counts = np.maximum(1, np.floor(share).astype(int))
    for k in np.argsort(counts - share)[: n - counts.sum()]:  # largest remainders first
        counts[k] += 1
    while counts.sum() > n:
        counts[np.argmax(counts)] -= 1
    pairs = []
    for dk, ck in zip(d, counts, strict=True):
        az = np.linspace(*az_range, ck) if ck > 1 else np.array([np.mean(az_range)])
        pairs.extend((dk, a) for a in az)
    return np.array(pairs)


def _sector_uniform(rng: np.random.Generator, n: int, d_range, az_range) -> np.ndarray:
    """`n` (distance, azimuth) pairs uniform by area in the sector."""
    d = np.sqrt(rng.uniform(d_range[0] ** 2, d_range[1] ** 2, n))
    return np.stack([d, rng.uniform(*az_range, n)], -1)


def _rows(task: str, wrist: dict[str, np.ndarray], scene: Scene, pour: bool) -> pd.DataFrame:
    """Object positions from wrist targets; for pour the glass comes from the pour point."""
    n = len(next(iter(wrist.values())))
    data: dict[str, object] = {"task": [task] * n, "position_index": np.arange(n)}
    for obj in OBJECTS:
        if obj in wrist:
            offset = scene.pour_offset if (pour and obj == "glass") else scene.grasp_offset[obj]
            pos = wrist[obj] - offset
        else:
            pos = np.full((n, 3), np.nan)
        for k, a in enumerate("xyz"):
            data[f"{obj}_{a}"] = pos[:, k]
    return pd.DataFrame(data, columns=POSITION_COLUMNS)


FIRST_OBJECT = {"drink": "glass", "pour": "bottle", "shap": "sphere"}


def _shap_target_pairs(d: np.ndarray, az: np.ndarray, params: ProtocolParams,
                       rng: np.random.Generator, az_range, d_range) -> np.ndarray:
    """(distance, azimuth) pairs (n, 2) of the SHAP targets of spheres at (d, az): an azimuth
    step either side (flipped when it would leave the sector) and a radial step."""
    sp = params.shap
    step = np.deg2rad(rng.uniform(sp.move_azimuth_deg.lo, sp.move_azimuth_deg.hi, len(d)))
    side = np.where(rng.random(len(d)) < 0.5, -1.0, 1.0)
    leaves = (az + side * step < az_range[0]) | (az + side * step > az_range[1])
    side = np.where(leaves, -side, side)
    az_t = np.clip(az + side * step, *az_range)
    d_t = np.clip(d + rng.uniform(sp.move_distance_m.lo, sp.move_distance_m.hi, len(d)),
                  *d_range)
    return np.stack([d_t, az_t], -1)


def task_positions(
    task: str, pairs: np.ndarray, params: ProtocolParams, scene: Scene,
    rng: np.random.Generator, az_range: tuple[float, float], d_range: tuple[float, float],
    feasibility: OrientationFeasibility | None = None, redraws: int = 20,
) -> pd.DataFrame:
    """Object positions of one task from (distance, azimuth) pairs of its first wrist target.

    Drink: the glass target. Pour: the bottle target; the pour point lies medially by an azimuth
    step (``pour.azimuth_deg``) at the pour height. SHAP: the sphere target; the target lies an
    azimuth step either side (towards the sector's centre when the step would leave it) and a
    radial step away, clipped into the sector (the azimuth range must exceed the largest step).
    With `feasibility`, a SHAP target where the orientation cannot be met is drawn again (up to
    `redraws` times); rows still infeasible keep it (the caller filters with `feasible_rows`).
    """
    d, az = pairs[:, 0], pairs[:, 1]
    if task == "drink":
        return _rows(task, {"glass": fan_point(d, az, scene.target_z("glass"))}, scene,
                     pour=False)
    if task == "pour":
        step = np.deg2rad(rng.uniform(params.pour.azimuth_deg.lo, params.pour.azimuth_deg.hi,
                                      len(d)))
        bottle = fan_point(d, az, scene.target_z("bottle"))
        pour_z = scene.table_z + scene.pour_offset[2]  # the glass stands on the table
        pour_point = fan_point(d, np.minimum(az + step, az_range[1]), pour_z)
        return _rows(task, {"bottle": bottle, "glass": pour_point}, scene, pour=True)
    if task == "shap":
        t = _shap_target_pairs(d, az, params, rng, az_range, d_range)
        z_t = scene.target_z("target")
        if feasibility is not None:
            bad = ~feasibility.feasible(task, {"target": fan_point(t[:, 0], t[:, 1], z_t)})
            for _ in range(redraws):
                if not bad.any():
                    break
                t[bad] = _shap_target_pairs(d[bad], az[bad], params, rng, az_range, d_range)
                bad[bad] = ~feasibility.feasible(
                    task, {"target": fan_point(t[bad, 0], t[bad, 1], z_t)})
        return _rows(task, {"sphere": fan_point(d, az, scene.target_z("sphere")),
                            "target": fan_point(t[:, 0], t[:, 1], z_t)},
                     scene, pour=False)
    raise KeyError(f"unknown task {task!r}")


def feasible_rows(positions: pd.DataFrame, scene: Scene,
                  feasibility: OrientationFeasibility) -> np.ndarray:
    """(n,) bool per row of one task's `positions`: `feasibility` holds at all its objects."""
    task = str(positions["task"].iloc[0])
    wrist = {obj: positions[[f"{obj}_{a}" for a in "xyz"]].to_numpy(float)
             + scene.grasp_offset[obj] for _sid, obj, _axis in feasibility.subtasks(task)}
    return feasibility.feasible(task, wrist)


def sector_feasible_share(params: ProtocolParams, feasibility: OrientationFeasibility,
                          seed: int, n: int = 400) -> dict[str, float]:
    """Per task, the share of positions uniform in the whole sector (no eval margin) that
    `feasibility` keeps: how much of the declared workspace the protocol can use."""
    scene = Scene.from_params(params)
    d_range, az_range = _ranges(params, margin=False)
    out = {}
    for k, task in enumerate(("drink", "pour", "shap")):
        rng = np.random.default_rng([seed, 303, k])
        pairs = _sector_uniform(rng, n, d_range, _first_target_ranges(task, params, az_range))
        rows = task_positions(task, pairs, params, scene, rng, az_range, d_range)
        out[task] = float(np.mean(feasible_rows(rows, scene, feasibility)))
    return out


def _first_feasible(task: str, pairs: np.ndarray, scene: Scene,
                    feasibility: OrientationFeasibility | None) -> np.ndarray:
    """(n,) bool: the first wrist target at (distance, azimuth) `pairs` is feasible."""
    if feasibility is None:
        return np.ones(len(pairs), bool)
    obj = FIRST_OBJECT[task]
    return feasibility.feasible(
        task, {obj: fan_point(pairs[:, 0], pairs[:, 1], scene.target_z(obj))})


def feasible_fan(task: str, n: int, d_range: tuple[float, float], az_range: tuple[float, float],
                 scene: Scene, feasibility: OrientationFeasibility | None,
                 az_step: float = np.deg2rad(0.5)) -> np.ndarray:
    """`fan_grid` over the feasible part of the sector: rings evenly spaced over the distances
    where some azimuth is feasible, each ring's points spread evenly over the azimuths (on an
    `az_step` grid) where the first wrist target is feasible, points per ring in proportion to
    the feasible arc length (pairs (n, 2))."""
    if feasibility is None:
        return fan_grid(n, d_range, az_range)
    # Rings span the distances where some azimuth is feasible (scanned on a coarse grid).
    d_scan = np.linspace(*d_range, 11)
    az_scan = np.linspace(*az_range, 19)
    dd, aa = np.meshgrid(d_scan, az_scan, indexing="ij")
    ok = _first_feasible(task, np.stack([dd.ravel(), aa.ravel()], -1), scene,
                         feasibility).reshape(dd.shape).any(axis=1)
    if ok.any():
        d_range = (float(d_scan[ok].min()), float(d_scan[ok].max()))
    n_rings = max(1, round(np.sqrt(n / 2.0)))
    d = np.linspace(*d_range, n_rings) if n_rings > 1 else np.array([np.mean(d_range)])
    grid = np.linspace(*az_range, max(2, int(np.ceil((az_range[1] - az_range[0]) / az_step)) + 1))
    feasible_az = []
    for dk in d:
        pairs = np.stack([np.full_like(grid, dk), grid], -1)
        feasible_az.append(grid[_first_feasible(task, pairs, scene, feasibility)])
    arc = np.array([dk * len(a) for dk, a in zip(d, feasible_az, strict=True)], float)
    if arc.sum() == 0:
        raise ParamsError(
            f"protocol.workspace: no {task} position in the sector (distance {d_range} m, "
            f"azimuth {np.rad2deg(az_range).round(1).tolist()} deg) lets every evaluated arm "
            f"meet the scored hand orientation inside the joint ranges")
    share = arc / arc.sum() * n
    counts = np.where(arc > 0, np.maximum(1, np.floor(share)), 0).astype(int)
    for k in np.argsort(counts - share)[: max(0, n - counts.sum())]:
        counts[k] += 1
    while counts.sum() > n:
        counts[np.argmax(counts)] -= 1
    out = []
    for dk, az, ck in zip(d, feasible_az, counts, strict=True):
        if ck == 0:
            continue
        idx = np.unique(np.round(np.linspace(0, len(az) - 1, ck)).astype(int))
        out.extend((dk, a) for a in az[idx])
    return np.array(out)


def _ranges(params: ProtocolParams, margin: bool) -> tuple[tuple[float, float], tuple]:
    w = params.workspace
    dm = w.eval_margin_m if margin else 0.0
    am = np.deg2rad(w.eval_margin_deg) if margin else 0.0
    d_range = (w.distance_m.lo + dm, w.distance_m.hi - dm)
    az_range = (np.deg2rad(w.azimuth_deg.lo) + am, np.deg2rad(w.azimuth_deg.hi) - am)
    return d_range, az_range


def _first_target_ranges(task: str, params: ProtocolParams, az_range: tuple[float, float]):
    """The pour point lies medially of the bottle: keep room for its azimuth step."""
    if task == "pour":
        return az_range[0], az_range[1] - np.deg2rad(params.pour.azimuth_deg.hi)
    return az_range


def train_positions(params: ProtocolParams, seed: int,
                    feasibility: OrientationFeasibility | None = None) -> pd.DataFrame:
    """Training positions of every task (Figure 9 layout), columns `POSITION_COLUMNS`.

    With `feasibility`, the fan covers the feasible part of the sector (`feasible_fan`); a
    position whose second object stays infeasible after its redraws is dropped (logged by the
    stage through `workspace_summary`)."""
    scene = Scene.from_params(params)
    d_range, az_range = _ranges(params, margin=False)
    frames = []
    for k, task in enumerate(("drink", "pour", "shap")):
        rng = np.random.default_rng([seed, 101, k])
        pairs = feasible_fan(task, getattr(params.train_counts, task), d_range,
                             _first_target_ranges(task, params, az_range), scene, feasibility)
        rows = task_positions(task, pairs, params, scene, rng, az_range, d_range, feasibility)
        if feasibility is not None:
            rows = rows[feasible_rows(rows, scene, feasibility)]
            rows = rows.assign(position_index=np.arange(len(rows)))
        frames.append(rows)
    return pd.concat(frames, ignore_index=True)


def eval_positions(params: ProtocolParams, seed: int,
                   feasibility: OrientationFeasibility | None = None,
                   max_rounds: int = 200) -> pd.DataFrame:
    """Evaluation positions: uniform in the sector shrunk by the eval margins; with
    `feasibility`, uniform over its feasible part (rejection sampling).

    Raises
    ------
    ParamsError
        Fewer than the requested positions were feasible after `max_rounds` draws.
    """
    scene = Scene.from_params(params)
    d_range, az_range = _ranges(params, margin=True)
    frames = []
    for k, task in enumerate(("drink", "pour", "shap")):
        rng = np.random.default_rng([seed, 202, k])
        n = getattr(params.eval_counts, task)
        first_range = _first_target_ranges(task, params, az_range)
        if feasibility is None:
            pairs = _sector_uniform(rng, n, d_range, first_range)
            frames.append(task_positions(task, pairs, params, scene, rng, az_range, d_range))
            continue
        kept: list[pd.DataFrame] = []
        have = 0
        for _ in range(max_rounds):
            pairs = _sector_uniform(rng, n, d_range, first_range)
            pairs = pairs[_first_feasible(task, pairs, scene, feasibility)]
            if len(pairs):
                rows = task_positions(task, pairs, params, scene, rng, az_range, d_range,
                                      feasibility)
                rows = rows[feasible_rows(rows, scene, feasibility)]
                kept.append(rows)
                have += len(rows)
            if have >= n:
                break
        if have < n:
            raise ParamsError(
                f"protocol.workspace: only {have} of {n} {task} evaluation positions found "
                f"where every evaluated arm can meet the scored hand orientation, after "
                f"{max_rounds} x {n} draws; widen the sector or relax the arms")
        rows = pd.concat(kept, ignore_index=True).iloc[:n]
        frames.append(rows.assign(position_index=np.arange(n)))
    return pd.concat(frames, ignore_index=True)


def gca_subjects(params: ProtocolParams) -> pd.DataFrame:
    """The GCA-sim anthropometries: upper arm x forearm on the grid (25 rows by default)."""
    g = params.gca
    sizes = np.round(np.arange(g.arm_min_m, g.arm_max_m + g.step_m / 2, g.step_m), 4)
    ua, fa = np.meshgrid(sizes, sizes, indexing="ij")
    ua, fa = ua.ravel(), fa.ravel()
    ids = [f"gca-{round(u * 100)}-{round(f * 100)}" for u, f in zip(ua, fa, strict=True)]
    return pd.DataFrame({"subject_id": ids, "upper_arm_m": ua, "forearm_m": fa})


def subsample(positions: pd.DataFrame, per_task: int | None) -> pd.DataFrame:
    """Keep `per_task` positions per task, evenly spread over each task's list (small profile)."""
    if per_task is None:
        return positions
    keep = []
    for _, group in positions.groupby("task", sort=False):
        n = len(group)
        idx = np.unique(np.round(np.linspace(0, n - 1, min(per_task, n))).astype(int))
        keep.append(group.iloc[idx])
    return pd.concat(keep)


def wrist_targets(row: pd.Series, task: str, scene: Scene) -> dict[str, np.ndarray]:
    """Wrist targets of a task at one position row: object targets, pour point, mouth, rest."""
    obj = {o: np.array([row[f"{o}_{a}"] for a in "xyz"]) for o in TASK_OBJECTS[task]}
    out = {o: p + scene.grasp_offset[o] for o, p in obj.items()}
    if task == "pour":
        out["pour_point"] = obj["glass"] + scene.pour_offset
    out["mouth"] = scene.mouth.copy()
    out["rest"] = scene.rest.copy()
    return out
