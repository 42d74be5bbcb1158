"""Performance indices of the paper (section 2.6.2.3–2.6.2.8), batched over positions.

Every planner is scored here against the one `pipeline.core.targets.Targets` object it was given
(`score_task`). The columns named after an equation are that equation as printed, mapped to our
frames; where the print leaves a choice, the success criterion (`PRIMARY`) takes the reading
argued below and every other reading is an `ALTERNATIVES` entry whose success rate is reported
beside it (``success_<name>`` per trial, `docs/scoreboard.md` for the measured effects).

Frames (`docs/kinematics.md`): base B x forward, y left, z up; hand H with x_H the palm normal,
y_H the thumb side, z_H distal. The paper's Y_0 = [0, 1, 0] is +y_B (lateral: eq. 29 with the
palm pointing left, eq. 25, is alpha_1 = 0), its X_ee our x_H. Its X_ee = T [1, 0, 0, 1] is read
as the axis direction (the homogeneous 1 would make it a point).

Primary columns (the success criterion, eq. 36)
-----------------------------------------------
- ``position_err_mm``: eq. 27 without its ½ — the Euclidean wrist-target distance. The printed ½
  would halve every miss and admit 30 mm for the "15 mm" threshold; the paper gives no reason
  for it, and its Table 2 errors are not enough to tell which was used. The printed ½·distance
  is ``position_err_eq27_mm``; its success is ``success_eq27_half``.
- ``orientation_err_rad``: 1-1, 2-1: eq. 29, angle(x_H, +y_B); 3-1, 3-2: eq. 30, angle(y_H,
  +y_B) (Z_ee read as the thumb side, which lies on +y_B with the palm down and the forearm
  forward; the distal-axis reading is ``forearm_axis_err_rad``, `success_eq30_forearm_axis`);
  2-2: eq. 32, |beta_t - beta| with beta_t = 0 and beta from eq. 34.
- 2-2 position: eq. 31 measures the bottle tip (eq. 33) against the glass in the base frame's
  "x, z" — with Y_0 lateral, that is the sagittal plane, which ignores a lateral miss and counts
  the tip's height above the glass's reference point, while the threshold is "the glass radius"
  (a horizontal size). The primary column is the horizontal (x_B, y_B) tip-glass distance;
  the printed x-z distance to the glass rim centre (rim ``glass_height_m`` above the glass's
  base, a stated assumption) is ``pour_err_xz_mm`` (`success_eq31_xz`).
- 2-2 tilt: eq. 32's condition "0 <= Orientation Err_2-2 <= pi/3" with Orientation Err = |beta|
  is |beta| <= pi/3; the text's "beta ... needs to range from 0 to pi/3" (beta itself in
  [0, pi/3]) is `success_eq32_signed_beta`.
- ``phjl``: eq. 35 with the max-norm over joints, at every sample of the motion: PhJL <= 1 ⇔
  every joint inside its physiological range, which is what "an acceptable value ... ranges in
  between 0 and 1" needs (with the Euclidean norm a posture with every joint inside its range
  can score up to √5). The Euclidean norm is ``phjl_euclid`` (`success_eq35_euclidean`).

Secondary columns (never the criterion): ``upright_err_rad`` (1-1, 2-1: the thumb side vs +z_B,
how upright the held object is), ``palm_down_err_rad`` (3-1, 3-2: x_H vs -z_B), and
``target_err_rad`` (every subtask: the angle to the orientation target the planner was given).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats

from pipeline.core import kinematics as kin
from pipeline.core.targets import LEFT, SubtaskTarget, Targets, angle_between, axis_angle
from pipeline.core.tasks import SUBTASKS, TASKS
from pipeline.evaluate.errors import MetricsError

UP = np.array([0.0, 0.0, 1.0])


# --- position and orientation (eqs 27-34) -----------------------------------------------------


def position_error(reached: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 27 as printed (½·distance) and the plain Euclidean distance, both (...) [m]."""
    dist = np.linalg.norm(np.asarray(reached, float) - np.asarray(target, float), axis=-1)
    return 0.5 * dist, dist  # eq. 27


def eq29_alpha(hand: np.ndarray) -> np.ndarray:
    """Eq. 29: alpha_1 = acos(X_ee . Y_0 / |X_ee||Y_0|), X_ee = x_H (palm normal) (...) [rad]."""
    return axis_angle(hand, "palm", LEFT)  # eq. 29


def eq30_alpha(hand: np.ndarray) -> np.ndarray:
    """Eq. 30: alpha_2 = acos(Z_ee . Y_0 / |Z_ee||Y_0|), Z_ee = y_H (thumb side) (...) [rad]."""
    return axis_angle(hand, "thumb", LEFT)  # eq. 30


def upright_error(hand: np.ndarray) -> np.ndarray:
    """Secondary (1-1, 2-1): angle between the thumb side y_H and +z_B [rad] — how upright a
    glass or bottle held in a palm-side grasp stands. Not the paper's index."""
    return angle_between(hand[..., :, 1], UP)


def palm_down_error(hand: np.ndarray) -> np.ndarray:
    """Secondary (3-1, 3-2): angle between the palm normal x_H and -z_B [rad] (eq. 24's palm
    down). Not the paper's index."""
    return angle_between(hand[..., :, 0], -UP)


def forearm_axis_error(hand: np.ndarray) -> np.ndarray:
    """Eq. 30 with Z_ee read as the distal (last DH joint) axis z_H: angle(z_H, +y_B) [rad]."""
    return angle_between(hand[..., :, 2], LEFT)


def pour_tilt(hand: np.ndarray) -> np.ndarray:
    """Eq. 34: β = π/2 − acos(x_H · Y_0) (...) [rad]; 0 palm down, π/2 palm left (upright)."""
    return np.pi / 2 - angle_between(hand[..., :, 0], LEFT)  # eq. 34


def bottle_tip(wrist: np.ndarray, hand: np.ndarray, tip_in_hand: np.ndarray) -> np.ndarray:
    """Eq. 33: the bottle tip (..., 3) [m] = wrist + R_H · tip offset (hand frame, (3,))."""
    return np.asarray(wrist, float) + hand @ np.asarray(tip_in_hand, float)  # eq. 33


def pour_position_error(tip: np.ndarray, glass: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 31 on the horizontal plane (x_B, y_B): ½·distance and the distance tip↔glass [m]."""
    d = np.asarray(tip, float)[..., :2] - np.asarray(glass, float)[..., :2]
    dist = np.linalg.norm(d, axis=-1)
    return 0.5 * dist, dist  # eq. 31, horizontal reading


def pour_position_error_xz(tip: np.ndarray, glass_rim: np.ndarray) -> np.ndarray:
    """Eq. 31 as printed, without its ½: sqrt((x_tip − x_glass)² + (z_tip − z_glass)²) [m], the
    glass point being its rim centre (x_B forward, z_B up; y_B, lateral, is not in eq. 31)."""
    d = np.asarray(tip, float) - np.asarray(glass_rim, float)
    return np.sqrt(d[..., 0] ** 2 + d[..., 2] ** 2)  # eq. 31, x-z as printed


def calibrate_bottle_tip(
    wrist: np.ndarray, hand: np.ndarray, glass: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The bottle tip in the hand frame (3,) [m] that puts the tip over the glass, in the least-
    squares sense, at n demonstrated pour poses (end of 2-2).

    Each pose gives two linear equations (eq. 33's horizontal part): R_H[:2] t = glass[:2] −
    wrist[:2]. Returns the offset and the remaining horizontal distances (n,) [m].
    """
    wrist, hand, glass = (np.asarray(a, float) for a in (wrist, hand, glass))
    if len(wrist) < 2:
        raise MetricsError(f"bottle tip calibration needs >= 2 pour poses, got {len(wrist)}")
    a = hand[:, :2, :].reshape(-1, 3)
    b = (glass - wrist)[:, :2].reshape(-1)
    tip, *_ = np.linalg.lstsq(a, b, rcond=None)
    _, residual = pour_position_error(bottle_tip(wrist, hand, tip), glass)
    return tip, residual


# --- physiological joint limits (eq. 35) ------------------------------------------------------


def phjl_ratios(q: np.ndarray, limits_rad: np.ndarray) -> np.ndarray:
    """Eq. 35's per-joint terms r_i = 2 (q_i − q̄_i) / (q_iM − q_im) (..., 5)."""
    limits_rad = np.asarray(limits_rad, float)
    mid = limits_rad.mean(axis=1)
    span = limits_rad[:, 1] - limits_rad[:, 0]
    return 2.0 * (np.asarray(q, float) - mid) / span  # eq. 35


def phjl(q: np.ndarray, limits_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 35 per sample: r_i = 2 (q_i − q̄_i) / (q_iM − q_im); returns (max_i |r_i|, ‖r‖₂).

    Parameters
    ----------
    q : array (..., 5) [rad]
    limits_rad : array (5, 2) physiological ranges [rad]
    """
    ratio = phjl_ratios(q, limits_rad)
    return np.max(np.abs(ratio), axis=-1), np.linalg.norm(ratio, axis=-1)


def valid_mask(n_samples: int, n_valid: np.ndarray) -> np.ndarray:
    """Mask (B, T) of the samples each trajectory really has (the planner pads)."""
    return np.arange(n_samples)[None, :] < np.asarray(n_valid)[:, None]


def last_valid(q: np.ndarray, n_valid: np.ndarray) -> np.ndarray:
    """The final configuration (B, 5) of each padded trajectory (B, T, 5)."""
    idx = np.clip(np.asarray(n_valid, dtype=np.int64) - 1, 0, q.shape[1] - 1)
    return q[np.arange(q.shape[0]), idx]


# --- one subtask ---------------------------------------------------------------------------


def score_subtask(
    q: np.ndarray,
    n_valid: np.ndarray,
    target: SubtaskTarget,
    upper_arm: np.ndarray,
    forearm: np.ndarray,
    physiological_rad: np.ndarray,
    mechanical_rad: np.ndarray,
    glass_height_m: float = 0.12,
) -> dict[str, np.ndarray]:
    """Every index of one subtask for B trajectories (B, T, 5) against `target`; arrays (B,).

    Position and orientation are measured at the final valid sample (the reached pose); PhJL
    and the mechanical ranges over every valid sample. 2-2 is scored by the bottle tip over the
    glass and the tilt β (eqs 31-34), the others by the wrist and eqs 27-30 (module docstring).
    `glass_height_m`: the glass's rim above its reference point, for eq. 31's x-z reading.
    """
    subtask_id = target.subtask
    if subtask_id not in SUBTASKS:
        raise MetricsError(f"unknown subtask '{subtask_id}' (known: {', '.join(SUBTASKS)})")
    q = np.asarray(q, float)
    if q.ndim != 3 or q.shape[-1] != 5:
        raise MetricsError(f"subtask {subtask_id}: q must be (B, T, 5), got {q.shape}")
    n_pos = q.shape[0]
    if target.wrist.shape != (n_pos, 3):
        raise MetricsError(f"subtask {subtask_id}: {n_pos} trajectories but targets for "
                           f"{target.wrist.shape[0]} rows")
    upper_arm = np.broadcast_to(np.asarray(upper_arm, float), (n_pos,))
    forearm = np.broadcast_to(np.asarray(forearm, float), (n_pos,))
    pose = kin.forward_kinematics(last_valid(q, n_valid), upper_arm, forearm)
    hand = pose.hand
    nan = np.full(n_pos, np.nan)
    out: dict[str, np.ndarray] = {}
    half, dist = position_error(pose.wrist, target.wrist)
    out["wrist_err_eq27_mm"] = 1e3 * half
    out["wrist_err_mm"] = 1e3 * dist
    out["target_err_rad"] = axis_angle(hand, target.axis, target.direction)
    rule = SUBTASKS[subtask_id].orientation
    for col in ("upright_err_rad", "palm_down_err_rad", "forearm_axis_err_rad",
                "pour_tilt_rad", "pour_err_xz_mm"):
        out[col] = nan.copy()
    if rule == "pour":
        if target.glass is None or target.tip_in_hand is None:
            raise MetricsError("subtask 2-2 needs the glass position and the bottle tip offset")
        tip = bottle_tip(pose.wrist, hand, target.tip_in_hand)
        half, dist = pour_position_error(tip, target.glass)
        out["position_err_eq27_mm"] = 1e3 * half
        out["position_err_mm"] = 1e3 * dist
        rim = target.glass + np.array([0.0, 0.0, glass_height_m])
        out["pour_err_xz_mm"] = 1e3 * pour_position_error_xz(tip, rim)
        beta = pour_tilt(hand)
        out["pour_tilt_rad"] = beta
        out["orientation_err_rad"] = np.abs(0.0 - beta)  # eq. 32 with beta_t = 0
    else:
        out["position_err_eq27_mm"] = out["wrist_err_eq27_mm"]
        out["position_err_mm"] = out["wrist_err_mm"]
        if rule == "palm_left":
            out["orientation_err_rad"] = eq29_alpha(hand)
            out["upright_err_rad"] = upright_error(hand)
        elif rule == "thumb_left":
            out["orientation_err_rad"] = eq30_alpha(hand)
            out["palm_down_err_rad"] = palm_down_error(hand)
            out["forearm_axis_err_rad"] = forearm_axis_error(hand)
        else:  # not scored by the paper: the angle to the target the planner was given
            out["orientation_err_rad"] = out["target_err_rad"]
    mask = valid_mask(q.shape[1], n_valid)
    ratio = np.abs(phjl_ratios(q, physiological_rad))
    ph_max, ph_euc = ratio.max(axis=-1), np.linalg.norm(ratio, axis=-1)
    out["phjl"] = np.max(np.where(mask, ph_max, -np.inf), axis=1)
    # The joint that sets the worst sample's PhJL (index into kinematics.JOINTS).
    worst = np.argmax(np.where(mask, ph_max, -np.inf), axis=1)
    out["phjl_joint"] = np.argmax(ratio[np.arange(n_pos), worst], axis=-1)
    out["phjl_mean"] = np.sum(np.where(mask, ph_max, 0.0), axis=1) / np.maximum(mask.sum(1), 1)
    out["phjl_euclid"] = np.max(np.where(mask, ph_euc, -np.inf), axis=1)
    inside = kin.within_limits(q, mechanical_rad) | ~mask
    out["within_mechanical"] = np.all(inside, axis=1)
    return out


# --- success (eq. 36) -----------------------------------------------------------------------


@dataclass(frozen=True)
class SuccessThresholds:
    """Eq. 36's conditions (paper 2.6.2.6), SI units."""

    position_m: float = 0.015
    orientation_rad: float = np.pi / 12
    pour_position_m: float = 0.030
    pour_tilt_rad: tuple[float, float] = (0.0, np.pi / 3)
    phjl_max: float = 1.0


@dataclass(frozen=True)
class Reading:
    """One reading of eq. 36's conditions: which column each condition tests.

    Attributes
    ----------
    name : str
        ``primary`` or the alternative's name (``success_<name>`` in the per-trial table).
    position, pour_position : str
        Columns compared with the 15 mm / 30 mm thresholds.
    orientation : {orientation rule: column}
        Overrides of ``orientation_err_rad`` per `Subtask.orientation` rule.
    pour_tilt : "abs" | "signed"
        2-2: |β| <= hi (eq. 32 as printed), or lo <= β <= hi.
    phjl : str
        PhJL column compared with its threshold.
    what : str
        One line for the report.
    """

    name: str
    position: str = "position_err_mm"
    pour_position: str = "position_err_mm"
    orientation: Mapping[str, str] = field(default_factory=dict)
    pour_tilt: str = "abs"
    phjl: str = "phjl"
    what: str = ""

    def orientation_column(self, subtask_id: str) -> str:
        return self.orientation.get(SUBTASKS[subtask_id].orientation, "orientation_err_rad")


PRIMARY = Reading("primary", what="the paper's indices as printed, with the readings of the "
                  "module docstring (Euclidean eq. 27, horizontal eq. 31, |β| of eq. 32, "
                  "max-norm eq. 35)")
ALTERNATIVES: tuple[Reading, ...] = (
    Reading("eq27_half", position="position_err_eq27_mm", pour_position="position_err_eq27_mm",
            what="eqs 27 and 31 with their printed ½"),
    Reading("eq31_xz", pour_position="pour_err_xz_mm",
            what="eq. 31 in the printed x-z (sagittal) plane, to the glass rim centre"),
    Reading("eq32_signed_beta", pour_tilt="signed", what="β itself in [0, π/3] (section 2.6.2.4 "
            "text) instead of |β| <= π/3 (eq. 32)"),
    Reading("eq35_euclidean", phjl="phjl_euclid", what="eq. 35 with the Euclidean norm"),
    Reading("eq30_forearm_axis", orientation={"thumb_left": "forearm_axis_err_rad"},
            what="eq. 30 with Z_ee = the distal axis z_H"),
    Reading("upright", orientation={"palm_left": "upright_err_rad"},
            what="1-1/2-1 scored on uprightness (thumb side vs +z) instead of eq. 29"),
    Reading("palm_down", orientation={"thumb_left": "palm_down_err_rad"},
            what="3-1/3-2 scored on palm down (x_H vs −z) instead of eq. 30"),
    Reading("former_project", orientation={"palm_left": "upright_err_rad",
                                           "thumb_left": "palm_down_err_rad"},
            pour_tilt="signed", what="the criterion this project used before issue 15 "
            "(uprightness, palm down, β in [0, π/3])"),
)
READINGS: tuple[Reading, ...] = (PRIMARY, *ALTERNATIVES)


def task_success(
    task_id: str,
    scores: dict[str, dict[str, np.ndarray]],
    thresholds: SuccessThresholds,
    method_failure: np.ndarray | None = None,
    reading: Reading = PRIMARY,
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 36's per-trial test for one task at B positions, under `reading`.

    Parameters
    ----------
    task_id : "drink" | "pour" | "shap"
    scores : {subtask id: `score_subtask` output} for every subtask of the task (PhJL is
        checked over all of them; position/orientation on the scored ones, 1-1, 2-1, 2-2,
        3-1, 3-2).
    method_failure : array (B,) of str, optional
        Reasons the planner itself gave (listed first).

    Returns
    -------
    success : bool array (B,)
    reason : str array (B,), "" on success, else the failed conditions joined by "; ".
    """
    task = TASKS[task_id]
    missing = [s.id for s in task.subtasks if s.id not in scores]
    if missing:
        raise MetricsError(f"task {task_id}: scores missing for subtasks {missing}")
    n_pos = len(next(iter(scores.values()))["phjl"])
    reasons: list[list[str]] = [[] for _ in range(n_pos)]

    def flag(mask: np.ndarray, text: str) -> None:
        for i in np.flatnonzero(mask):
            reasons[i].append(text)

    if method_failure is not None:
        for i, text in enumerate(method_failure):
            if text:
                reasons[i].append(str(text))
    for sub in task.subtasks:
        if not sub.scored:
            continue
        sc = scores[sub.id]
        if sub.orientation == "pour":
            flag(~(sc[reading.pour_position] <= 1e3 * thresholds.pour_position_m),
                 f"{sub.id} pour position")
            lo, hi = thresholds.pour_tilt_rad
            beta = sc["pour_tilt_rad"]
            if reading.pour_tilt == "abs":  # eq. 32: 0 <= |beta_t - beta| <= pi/3, beta_t = 0
                ok = np.abs(beta) <= hi
            else:
                ok = (beta >= lo) & (beta <= hi)
            flag(~ok, f"{sub.id} pour tilt")
        else:
            flag(~(sc[reading.position] <= 1e3 * thresholds.position_m), f"{sub.id} position")
            flag(~(sc[reading.orientation_column(sub.id)] <= thresholds.orientation_rad),
                 f"{sub.id} orientation")
    for sub in task.subtasks:  # every sample of the whole motion, scored or not
        sc = scores[sub.id]
        over = ~(sc[reading.phjl] <= thresholds.phjl_max)
        joints = sc.get("phjl_joint")
        for i in np.flatnonzero(over):
            joint = f" ({kin.JOINTS[int(joints[i])]})" if joints is not None else ""
            reasons[i].append(f"{sub.id} PhJL > {thresholds.phjl_max:g}{joint}")
    reason = np.array(["; ".join(r) for r in reasons], dtype=object).astype(str)
    return reason == "", reason


def primary_reason(reason: str) -> str:
    """A short category of a `task_success` reason for maps and counts."""
    if not reason:
        return "success"
    first = reason.split("; ")[0]
    for key in ("singular", "unreachable", "no elbow", "pour position", "pour tilt",
                "position", "orientation", "PhJL"):
        if key in first:
            return {"no elbow": "no swivel solution", "PhJL": "PhJL"}.get(key, key)
    return first


def success_rate(success: np.ndarray) -> float:
    """Eq. 36: N_succ / N_tot · 100 [%]."""
    success = np.asarray(success, bool)
    return float(100.0 * success.sum() / max(success.size, 1))  # eq. 36


# --- statistics (2.6.2.8) and cycle time (2.6.2.7) -----------------------------------------


def wilcoxon_bonferroni(
    comparisons: Sequence[tuple[str, np.ndarray, np.ndarray]], alpha: float = 0.05
) -> pd.DataFrame:
    """Wilcoxon signed-rank tests paired per position, Bonferroni-corrected over the family.

    Parameters
    ----------
    comparisons : (name, a (n,), b (n,)) triples; pairs with a NaN on either side are dropped.
    alpha : family-wise level; each test is significant when p < alpha / n_comparisons.

    Returns
    -------
    DataFrame with name, n, median_a, median_b, statistic, p_value, threshold, significant.
    """
    n_c = max(len(comparisons), 1)
    rows = []
    for name, a, b in comparisons:
        a = np.asarray(a, float)
        b = np.asarray(b, float)
        keep = np.isfinite(a) & np.isfinite(b)
        a, b = a[keep], b[keep]
        if a.size == 0 or np.all(a == b):
            statistic, p_value = np.nan, 1.0  # no difference at all: nothing to test
        else:
            res = stats.wilcoxon(a, b, zero_method="zsplit")
            statistic, p_value = float(res.statistic), float(res.pvalue)
        rows.append(
            {
                "name": name,
                "n": int(a.size),
                "median_a": float(np.median(a)) if a.size else np.nan,
                "median_b": float(np.median(b)) if b.size else np.nan,
                "statistic": statistic,
                "p_value": p_value,
                "threshold": alpha / n_c,
                "significant": bool(p_value < alpha / n_c),
            }
        )
    return pd.DataFrame(rows)


def cycle_time(fn: Callable[[], object], repeats: int, warmup: int = 2,
               budget_s: float = float("inf"), min_repeats: int = 3) -> dict[str, float]:
    """Wall time of one call of `fn` [s]: median, mean and min over `repeats` calls, or over
    the calls that fit in `budget_s` (at least `min_repeats`) for slow methods."""
    for _ in range(warmup):
        fn()
    times = []
    spent = 0.0
    while len(times) < repeats and (len(times) < min_repeats or spent < budget_s):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
        spent += times[-1]
    arr = np.asarray(times)
    return {"median_s": float(np.median(arr)), "mean_s": float(arr.mean()),
            "min_s": float(arr.min()), "repeats": len(arr)}


# --- task chains -----------------------------------------------------------------------------


@dataclass(frozen=True)
class PlannedSubtask:
    """One subtask planned for B positions by some method."""

    q: np.ndarray  # (B, T, 5) [rad], padded by holding the last sample
    n_valid: np.ndarray  # (B,)
    failure: np.ndarray  # (B,) str, "" when the method reported nothing
    dt: float = 1e-3  # grid step of q [s]


SubtaskPlanner = Callable[[str, np.ndarray], PlannedSubtask]


def run_task_chain(task_id: str, plan: SubtaskPlanner, q_rest: np.ndarray
                   ) -> dict[str, PlannedSubtask]:
    """Plan a task as its chain of subtasks: each starts from the previous one's end state,
    the first from the rest posture `q_rest` (B, 5)."""
    q_start = np.asarray(q_rest, float)
    out = {}
    for sub in TASKS[task_id].subtasks:
        planned = plan(sub.id, q_start)
        out[sub.id] = planned
        q_start = last_valid(planned.q, planned.n_valid)
    return out


def score_task(
    planned: dict[str, PlannedSubtask],
    targets: Targets,
    physiological_rad: np.ndarray,
    mechanical_rad: np.ndarray,
    thresholds: SuccessThresholds,
    glass_height_m: float = 0.12,
    readings: Sequence[Reading] = READINGS,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Score a planned task chain at B positions against `targets` (the object the planner was
    given; its `rest_q` is the chain's start state).

    Returns
    -------
    per_subtask : one row per (position, subtask) with every index of `score_subtask`, the
        method's own failure text and the jump between the start state and the first sample.
    per_trial : one row per position: success (eq. 36, `PRIMARY`), reason, primary_reason,
        ``success_<name>`` for every other reading, PhJL over the whole task.
    """
    task_id = targets.task
    task = TASKS[task_id]
    scores = {}
    frames = []
    prev_end = np.asarray(targets.rest_q, float)
    failures = np.full(len(targets), "", dtype=object)
    for sub in task.subtasks:
        p = planned[sub.id]
        sc = score_subtask(p.q, p.n_valid, targets[sub.id], targets.upper_arm, targets.forearm,
                           physiological_rad, mechanical_rad, glass_height_m)
        sc["start_jump_rad"] = np.max(np.abs(p.q[:, 0] - prev_end), axis=-1)
        prev_end = last_valid(p.q, p.n_valid)
        scores[sub.id] = sc
        for i, text in enumerate(p.failure):
            if text and not failures[i]:
                failures[i] = f"{sub.id}: {text}"
        df = pd.DataFrame(sc)
        df.insert(0, "subtask", sub.id)
        df.insert(0, "position_index", np.arange(len(df)))
        df["scored"] = sub.scored
        df["method_failure"] = np.asarray(p.failure, dtype=str)
        frames.append(df)
    trial: dict[str, object] = {"position_index": np.arange(len(targets))}
    for reading in readings:
        success, reason = task_success(task_id, scores, thresholds, failures.astype(str),
                                       reading)
        if reading.name == PRIMARY.name:
            trial["success"] = success
            trial["reason"] = reason
            trial["primary_reason"] = [primary_reason(r) for r in reason]
        else:
            trial[f"success_{reading.name}"] = success
    trial["phjl"] = np.max(np.stack([scores[s.id]["phjl"] for s in task.subtasks]), axis=0)
    return pd.concat(frames, ignore_index=True), pd.DataFrame(trial)
