"""The simulated volunteer's motor model: how a healthy person moves the arm through a task.

Models and sources
------------------
* Hand path and speed: minimum-jerk point-to-point movement (Flash & Hogan, J. Neurosci.
  5(7):1688, 1985): the wrist follows p(s) = p_a + (p_b - p_a) sigma(s),
  sigma(s) = 10 s^3 - 15 s^4 + 6 s^5, s = t / T, which gives straight paths with a single
  bell-shaped speed peak. Real paths curve slightly: a lateral/vertical deviation c b(s) with
  b(s) = 64 s^3 (1 - s)^3 (zero position, velocity and acceleration at both ends, so the joint
  trajectories stay C2 across pauses), |c| up to `motor.curvature` x distance.
* Movement time grows with distance as in Fitts' law, Shannon form (MacKenzie, Human-Computer
  Interaction 7:91, 1992): T = a + b log2(1 + D / W) with D the wrist travel [m], W the target
  width [m]; a = 0.45 s, b = 0.16 s/bit, W = 0.04 m give 0.9-1.2 s for 0.15-0.45 m reaches,
  within the range of natural reaching. Trial-to-trial: T x lognormal(0, `duration_cv`).
* Swivel angle: Kim, Miller, Byl, Abrams & Rosen, "Redundancy resolution of the human arm and an
  upper limb exoskeleton", IEEE TBME 59(6):1770-1779, 2012. The elbow swivel gamma is the one
  that maximises the projection of the arm's manipulability ellipsoid onto the unit vector u from
  the wrist to the head: h(gamma) = ||J_p(q(gamma))^T u|| (the ellipsoid {J_p qdot : |qdot| <= 1}
  extends ||J_p^T u|| along u), J_p the wrist-position rows of the four NESM joints. We search
  gamma on a 1-D grid, keep candidates inside the mechanical and physiological ranges (wPS
  included), and take the best. It is solved at each movement's end points and mid-point and
  blended in time with the same min-jerk profile (plus a C2 bump for the mid-point), which is
  the "smoothed in time" swivel. A per-trial posture offset (N(0, `swivel_sd_deg`)) adds
  repetition-to-repetition variation.
* Hand orientation: the demonstrator turns the hand the way the paper's indices score it
  (`Subtask.orientation`, `pipeline.core.targets`): the glass and the bottle are grasped,
  carried and released with the palm normal towards +y_B (eq. 29: the palm facing the object,
  the forearm near neutral), the sphere is grasped and moved with the thumb side towards +y_B
  (eq. 30, palm down), the mouth is reached with the palm as close to +y_B as the arm allows,
  and the hand rests palm down on the table (eq. 24). Where the subtask fixes an orientation the
  swivel angle is not free: of the swivel angles whose best wPS brings that hand axis within
  `motor.orientation_tolerance_deg` of its direction (inside the ranges), the demonstrator takes
  the one nearest Kim et al.'s optimum; where no swivel angle does (the NESM's sAA range stops
  the adduction a left-side target needs, `core.targets.orientation_sweep`), the one that comes
  closest. A hand rule may use the ranges up to `motor.orientation_limit_margin_deg` from their
  ends (the free swivel keeps `limit_margin_deg`); the repetition's swivel offset is dropped
  at the via points where the ranges bind the hand rule, and wherever it would push a via point
  out of the ranges.
  wPS then follows from the hand-axis constraint (eqs. 24-25 construction, `kinematics.wps_phase`,
  clamped into its range); at an orientation change the two wPS solutions are blended with
  sigma(s). The pour (2-2) pronates by the tilt beta (`trial.pour_tilt`, from the glass
  position), held while pouring and undone in 2-3.
* Pauses: grasp, release, drinking and pouring holds; a still `motor.still_s` >= 1 s at rest at
  the start and end of every trial (the pose the IMU alignment calibrates from).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.core import kinematics as kin
from pipeline.core.targets import DOWN, LEFT, clamp_wps
from pipeline.core.tasks import TASKS
from pipeline.simulate.errors import MotorModelError
from pipeline.simulate.params import Motor

GRAVITY = np.array([0.0, 0.0, -9.81])


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk phase sigma(s) = 10 s^3 - 15 s^4 + 6 s^5 for s in [0, 1] (Flash & Hogan)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def bump(s: np.ndarray) -> np.ndarray:
    """C2 bump 64 s^3 (1 - s)^3: 1 at s = 0.5, zero value/slope/curvature at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return 64.0 * s**3 * (1.0 - s) ** 3


def fitts_duration(distance: np.ndarray, motor: Motor) -> np.ndarray:
    """Movement time [s] for wrist travel `distance` [m]: T = a + b log2(1 + D / W)."""
    bits = np.log2(1.0 + np.asarray(distance) / motor.target_width_m)
    return motor.fitts_a_s + motor.fitts_b_s * bits


def directional_manipulability(
    q: np.ndarray, upper_arm: float, forearm: float, direction: np.ndarray
) -> np.ndarray:
    """||J_p^T u|| (...): extent of the wrist-velocity manipulability ellipsoid of the four NESM
    joints along unit vectors `direction` (..., 3) (Kim et al. 2012)."""
    jp = kin.geometric_jacobian(q, upper_arm, forearm)[..., :3, :4]
    u = direction / np.linalg.norm(direction, axis=-1, keepdims=True)
    return np.linalg.norm(np.einsum("...ij,...i->...j", jp, u), axis=-1)


HandRule = tuple[str, np.ndarray] | None
"""A hand-orientation constraint: (hand axis "palm" | "thumb", direction (3,)), or None."""


def hand_rule(orientation: str) -> HandRule:
    """The demonstrator's hand constraint for a `Subtask.orientation` rule (module docstring):
    palm left for the glass, the bottle, the mouth and the pour; thumb left for the sphere; none
    (Kim's swivel, palm down) at rest."""
    if orientation in ("palm_left", "mouth", "pour"):
        return "palm", LEFT.copy()
    if orientation == "thumb_left":
        return "thumb", LEFT.copy()
    return None


def best_swivel(
    wrist: np.ndarray,
    palm: np.ndarray,
    head: np.ndarray,
    upper_arm: float,
    forearm: float,
    limits_rad: np.ndarray,
    n_grid: int,
    hands: list[HandRule] | None = None,
    tolerance_rad: float = 0.0,
    hand_limits_rad: np.ndarray | None = None,
    with_bound: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Kim et al. swivel angle (P,) [rad] for wrist points (P, 3) with palm directions (P, 3).

    Grid search over gamma in (-pi, pi] for the maximum of the manipulability along the
    wrist-to-head direction; where that posture leaves `limits_rad` (5, 2) (IK with wPS from the
    palm), the nearest feasible gamma. Where `hands[i]` gives a hand constraint, the candidates
    are the feasible swivel angles whose best wPS (clamped into its range) brings that hand axis
    within `tolerance_rad` of its direction, or, if none does, the feasible one that brings it
    closest; those points are checked against `hand_limits_rad` (default `limits_rad`), which
    lets a hand rule use more of the ranges than the free swivel. With `with_bound`, also the
    mask (P,) of the points whose hand rule the ranges bind (no swivel angle within the
    tolerance). Raises `MotorModelError` naming the point when no gamma is feasible.
    """
    wrist = np.atleast_2d(wrist)
    palm = np.broadcast_to(palm, wrist.shape)
    hands = list(hands) if hands is not None else [None] * len(wrist)
    grid = np.linspace(-np.pi, np.pi, n_grid, endpoint=False) + np.pi / n_grid
    w = np.broadcast_to(wrist[:, None, :], (len(wrist), n_grid, 3))
    q = kin.inverse_kinematics_swivel(w, grid[None, :], upper_arm, forearm)
    q[..., 4] = kin.wps_for_palm(q, palm[:, None, :])
    accept = np.ones((len(wrist), n_grid), dtype=bool)
    bound = np.zeros(len(wrist), dtype=bool)
    hand_limits = limits_rad if hand_limits_rad is None else np.asarray(hand_limits_rad, float)
    row_limits = np.broadcast_to(limits_rad, (len(wrist), 5, 2)).copy()
    for axis in ("palm", "thumb"):
        rows = np.array([h is not None and h[0] == axis for h in hands])
        if not rows.any():
            continue
        d = np.stack([hands[i][1] for i in np.flatnonzero(rows)])[:, None, :]
        phase, reach = kin.wps_phase(q[rows], axis, d)
        wps = clamp_wps(phase, hand_limits[4, 0], hand_limits[4, 1])
        q[rows, :, 4] = wps
        row_limits[rows] = hand_limits
        error = np.arccos(np.clip(reach * np.cos(wps - phase), -1.0, 1.0))
        inside = kin.within_limits(q[rows], hand_limits)
        error = np.where(inside, error, np.inf)
        close = error <= tolerance_rad
        # No swivel angle within the tolerance: keep only the closest (the ranges bind).
        best = error <= np.min(error, axis=1, keepdims=True)
        accept[rows] = np.where(close.any(axis=1, keepdims=True), close, best)
        bound[rows] = ~close.any(axis=1)
    lo, hi = row_limits[:, None, :, 0], row_limits[:, None, :, 1]
    ok = np.all((q >= lo - 1e-9) & (q <= hi + 1e-9), axis=-1) & accept
    score = directional_manipulability(q, upper_arm, forearm, head - w)
    # Kim et al.'s optimum over the whole circle varies smoothly with the target; where the
    # joint ranges (or the hand constraint) exclude it, take the admissible angle nearest to it.
    # (The maximum over the feasible set instead jumps between distant angles at neighbouring
    # targets, and a posture that jumps is neither human nor learnable.)
    optimum = grid[np.argmax(score, axis=1)]
    distance = np.abs(np.angle(np.exp(1j * (grid[None, :] - optimum[:, None]))))
    distance = np.where(ok, distance, np.inf)
    best = np.argmin(distance, axis=1)
    bad = ~np.isfinite(distance[np.arange(len(wrist)), best])
    if np.any(bad):
        i = int(np.argmax(bad))
        raise MotorModelError(
            f"no swivel angle keeps the arm ({upper_arm:.2f}/{forearm:.2f} m) inside the joint "
            f"ranges at wrist {np.round(wrist[i], 3).tolist()} with palm {palm[i].tolist()}",
            index=i)
    return (grid[best], bound) if with_bound else grid[best]


@dataclass(frozen=True)
class Movement:
    """One subtask's reach: from p_a to p_b starting at `start` [s] for `duration` [s]."""

    subtask: str
    start: float
    duration: float
    p_a: np.ndarray  # (3,) wrist
    p_b: np.ndarray
    curve: np.ndarray  # (3,) peak path deviation
    gamma_a: float
    gamma_b: float
    gamma_bump: float
    palm_a: np.ndarray  # (3,) direction of the constrained hand axis at the start / end
    palm_b: np.ndarray
    tilt_a: float  # pronation offset [rad] at the start / end
    tilt_b: float
    thumb_a: bool = False  # the constrained hand axis is the thumb side y_H (else the palm x_H)
    thumb_b: bool = False

    @property
    def end(self) -> float:
        return self.start + self.duration


@dataclass(frozen=True)
class TrialPlan:
    """A whole trial as a sequence of movements with holds between them; t in [0, duration]."""

    task: str
    upper_arm: float
    forearm: float
    movements: tuple[Movement, ...]
    duration: float
    wps_range: tuple[float, float] = (-np.pi, np.pi)  # [rad] the hand rules clamp wPS into

    def _stack(self, name: str) -> np.ndarray:
        return np.array([getattr(m, name) for m in self.movements], dtype=float)

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (T, 5) [rad] and wrist positions (T, 3) [m] at times `t` (T,) [s].

        Times outside [0, duration] hold the first/last pose (the still at rest)."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        starts = self._stack("start")
        m = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
        s = (t - starts[m]) / self._stack("duration")[m]
        sig, b = min_jerk(s)[:, None], bump(s)[:, None]
        p_a, p_b = self._stack("p_a")[m], self._stack("p_b")[m]
        wrist = p_a + sig * (p_b - p_a) + b * self._stack("curve")[m]
        ga, gb = self._stack("gamma_a")[m], self._stack("gamma_b")[m]
        gamma = ga + sig[:, 0] * (gb - ga) + b[:, 0] * self._stack("gamma_bump")[m]
        q = kin.inverse_kinematics_swivel(wrist, gamma, self.upper_arm, self.forearm)
        wps_a = self._wps(q, self._stack("palm_a")[m], self._stack("thumb_a")[m] > 0)
        wps_b = self._wps(q, self._stack("palm_b")[m], self._stack("thumb_b")[m] > 0)
        ta, tb = self._stack("tilt_a")[m], self._stack("tilt_b")[m]
        tilt = ta + sig[:, 0] * (tb - ta)
        q[:, 4] = (1.0 - sig[:, 0]) * wps_a + sig[:, 0] * wps_b - tilt  # pronation lowers wPS
        return q, wrist

    def _wps(self, q: np.ndarray, direction: np.ndarray, thumb: np.ndarray) -> np.ndarray:
        """wPS (T,) turning the palm normal (or, where `thumb`, the thumb side) towards
        `direction` (T, 3), nearest inside `wps_range` (eqs. 24-25 construction)."""
        palm = kin.wps_phase(q, "palm", direction)[0]
        side = kin.wps_phase(q, "thumb", direction)[0]
        return clamp_wps(np.where(thumb, side, palm), *self.wps_range)

    def boundaries(self) -> list[tuple[str, float, float]]:
        return [(m.subtask, m.start, m.end) for m in self.movements]


def _via_inside(wrist: np.ndarray, gamma: np.ndarray, palms: list[np.ndarray],
                thumbs: list[bool], upper_arm: float, forearm: float,
                limits_rad: np.ndarray) -> bool:
    """Whether the via postures (IK at `gamma`, wPS from each via's hand rule) are inside."""
    q = kin.inverse_kinematics_swivel(wrist, gamma, upper_arm, forearm)
    d = np.array(palms)
    wps = np.where(np.array(thumbs), kin.wps_phase(q, "thumb", d)[0],
                   kin.wps_phase(q, "palm", d)[0])
    q[:, 4] = clamp_wps(wps, limits_rad[4, 0], limits_rad[4, 1])
    return bool(np.all(kin.within_limits(q, limits_rad)))


_PAUSE_AFTER = {
    "1-1": "grasp_pause_s", "1-2": "drink_pause_s", "1-3": "release_pause_s",
    "2-1": "grasp_pause_s", "2-2": "pour_pause_s", "2-3": "release_pause_s",
    "3-1": "grasp_pause_s", "3-2": "release_pause_s",
}


def plan_trial(
    task: str,
    targets: dict[str, np.ndarray],
    head: np.ndarray,
    upper_arm: float,
    forearm: float,
    limits_rad: np.ndarray,
    motor: Motor,
    pour_tilt: float,
    rng: np.random.Generator,
) -> TrialPlan:
    """Plan one trial of `task` through the wrist `targets` (object targets, ``pour_point``,
    ``mouth``, ``rest``). `limits_rad` (5, 2) is the intersection of the mechanical and
    physiological ranges; `rng` draws this repetition's variation."""
    subtasks = TASKS[task].subtasks
    # Endpoint scatter: the hand never lands twice on the same point; rest at start is exact-ish.
    via = [targets["rest"] + rng.normal(0.0, motor.endpoint_sd_m, 3)]
    rules: list[HandRule] = [None]  # at rest: Kim's swivel, palm down on the table (eq. 24)
    tilts = [0.0]
    for sub in subtasks:
        via.append(targets[sub.target] + rng.normal(0.0, motor.endpoint_sd_m, 3))
        rules.append(hand_rule(sub.orientation))
        tilts.append(pour_tilt if sub.orientation == "pour" else 0.0)
    palms = [DOWN.copy() if r is None else r[1] for r in rules]
    thumbs = [r is not None and r[0] == "thumb" for r in rules]
    via_arr = np.array(via)
    n = len(subtasks)
    # Path curvature: hand paths of one person bow consistently (Flash & Hogan 1985 report
    # slightly curved, repeatable paths), so the deviation orthogonal to the chord points
    # upwards (lifting over the table) in every repetition, with a small random part.
    chords = via_arr[1:] - via_arr[:-1]
    dist = np.linalg.norm(chords, axis=1)
    up = np.array([0.0, 0.0, 1.0]) - (chords @ [0.0, 0.0, 1.0])[:, None] * chords / np.maximum(
        dist[:, None] ** 2, 1e-12)
    up_norm = np.linalg.norm(up, axis=1, keepdims=True)
    t1, _ = kin.tangent_basis(chords)
    up = np.where(up_norm > 1e-6, up / np.maximum(up_norm, 1e-12), t1)
    side = np.cross(chords / np.maximum(dist[:, None], 1e-12), up)
    ang = rng.normal(0.0, motor.curvature_direction_sd_deg, n) * np.pi / 180.0
    size = (1.0 + motor.curvature_cv * rng.standard_normal(n)) * motor.curvature * dist
    curves = size[:, None] * (np.cos(ang)[:, None] * up + np.sin(ang)[:, None] * side)
    # Chords that pass close to the shoulder (glass -> mouth) would need more elbow flexion than
    # the NESM allows; people arc such paths outwards, so push the mid-point out to the distance
    # at which eFE sits 3 x `limit_margin_deg` below its upper limit.
    e_max = limits_rad[3, 1] - 3 * np.deg2rad(motor.limit_margin_deg)
    d_safe = np.sqrt(upper_arm**2 + forearm**2 + 2 * upper_arm * forearm * np.cos(e_max))  # eq. 20
    mids = 0.5 * (via_arr[1:] + via_arr[:-1]) + curves
    d_mid = np.linalg.norm(mids, axis=1)
    push = np.maximum(d_safe - d_mid, 0.0)[:, None] * mids / d_mid[:, None]
    curves, mids = curves + push, mids + push
    # Swivel (Kim et al. 2012) at via points and mid-points, plus this trial's posture offset.
    # The search keeps a margin inside the ranges so that the posture offset and the blending
    # between solved points stay inside them too.
    palm_arr = np.array(palms)
    inner = limits_rad + np.deg2rad(motor.limit_margin_deg) * np.array([1.0, -1.0])
    hand_inner = limits_rad + np.deg2rad(motor.orientation_limit_margin_deg) * np.array([1.0, -1.0])
    poses = ["rest"] + [f"{sub.id} {sub.target}" for sub in subtasks]
    try:
        g_via, bound = best_swivel(via_arr, palm_arr, head, upper_arm, forearm, inner,
                                   motor.swivel_grid, rules,
                                   np.deg2rad(motor.orientation_tolerance_deg), hand_inner,
                                   with_bound=True)
    except MotorModelError as exc:
        pose = poses[exc.index] if exc.index is not None else None
        raise MotorModelError(f"{pose} pose: {exc}", exc.index, pose) from None
    # Mid-points are in transit: Kim's swivel, feasibility checked with the end's palm (the
    # thumb-side rule of the sphere is close to palm down).
    mid_palms = np.array([DOWN if t else p for p, t in zip(palms[1:], thumbs[1:], strict=True)])
    try:
        g_mid = best_swivel(mids, mid_palms, head, upper_arm, forearm, inner, motor.swivel_grid)
    except MotorModelError as exc:
        pose = f"{subtasks[exc.index].id} transit" if exc.index is not None else None
        raise MotorModelError(f"{pose} pose: {exc}", exc.index, pose) from None
    offset = np.deg2rad(np.clip(rng.normal(0.0, motor.swivel_sd_deg), -2 * motor.swivel_sd_deg,
                                2 * motor.swivel_sd_deg))
    # Where the ranges bind a hand rule the posture sits at a limit: no repetition offset there.
    via_offset = np.where(bound, 0.0, offset)
    if not _via_inside(via_arr, g_via + via_offset, palms, thumbs, upper_arm, forearm,
                       limits_rad):
        via_offset = np.zeros_like(via_offset)
    g_via, g_mid = g_via + via_offset, g_mid + offset
    durations = fitts_duration(dist, motor) * rng.lognormal(0.0, motor.duration_cv, n)
    t = motor.still_s
    moves = []
    for k, sub in enumerate(subtasks):
        moves.append(Movement(
            subtask=sub.id, start=t, duration=float(durations[k]),
            p_a=via_arr[k], p_b=via_arr[k + 1], curve=curves[k],
            gamma_a=float(g_via[k]), gamma_b=float(g_via[k + 1]),
            gamma_bump=float(g_mid[k] - 0.5 * (g_via[k] + g_via[k + 1])),
            palm_a=palm_arr[k], palm_b=palm_arr[k + 1], tilt_a=tilts[k], tilt_b=tilts[k + 1],
            thumb_a=thumbs[k], thumb_b=thumbs[k + 1],
        ))
        pause = getattr(motor, _PAUSE_AFTER[sub.id]) if sub.id in _PAUSE_AFTER else 0.0
        t += float(durations[k]) + pause * float(rng.lognormal(0.0, motor.pause_cv))
    return TrialPlan(task, upper_arm, forearm, tuple(moves), t + motor.still_s,
                     (float(hand_inner[4, 0]), float(hand_inner[4, 1])))


def check_plan(plan: TrialPlan, limits_rad: np.ndarray, what: str, rate_hz: float = 200.0) -> None:
    """Sample the plan densely and raise `kinematics.JointLimitError` if any sample leaves
    `limits_rad`, or `MotorModelError` if the joint path jumps (an IK branch flip)."""
    t = np.arange(0.0, plan.duration, 1.0 / rate_hz)
    q, _ = plan.evaluate(t)
    kin.check_limits(q, limits_rad, what)
    step = np.abs(np.diff(q, axis=0)).max(axis=0)
    if np.any(step > 0.1):  # 0.1 rad in 5 ms = 20 rad/s: not a human movement
        j = int(np.argmax(step))
        raise MotorModelError(f"{what}: {kin.JOINTS[j]} jumps by {step[j]:.3f} rad between samples")
