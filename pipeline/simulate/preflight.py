"""Every pose the volunteer's motor model needs, checked before simulate writes anything.

The workspace rules of `pipeline.simulate.scene` check the shoulder-wrist distance against the
arm's reach and the scored grasp orientations against the joint ranges. The motor model needs
more: the rest pose, every grasp, the mouth, the pour point with its palm rule, the release,
the transits between them, each with the repetition's endpoint scatter, inside the mechanical
and physiological ranges. A world where one of these fails used to stop simulate minutes into
the run (`MotorModelError` at the 269th trial of 405). Here every trial's movement is planned
exactly as `pipeline.simulate.trial.simulate_trial` will plan it (same generator, same draws),
before any file exists:

* with ``protocol.workspace.orientation_feasible`` on, the positions some pose of which fails
  are dropped, like the positions whose scored orientation cannot be met, and the protocol is
  planned again (the trial indices that seed the repetitions shift with it);
* with it off, or when a task is left without positions, simulate refuses with a `ParamsError`
  naming the poses and the keys that place them.

Pure: params and positions in, positions (and what was dropped) out.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from joblib import Parallel, delayed

from pipeline.core import kinematics as kin
from pipeline.core.compute import parallel_backend
from pipeline.core.errors import JointLimitError, ParamsError
from pipeline.core.params import Params
from pipeline.simulate import scene as sc
from pipeline.simulate.errors import MotorModelError
from pipeline.simulate.trial import TrialSpec, plan_movement

log = logging.getLogger("pipeline.simulate")

MAX_ROUNDS = 6  # dropping positions re-seeds the later trials: plan again until none fails


@dataclass(frozen=True)
class PoseFailure:
    """One trial whose movement the motor model cannot make inside the joint ranges."""

    trial_id: str
    task: str
    position_index: int
    pose: str  # "rest", "2-2 pour_point", "1-2 transit", or "path" (a sample of the movement)
    first_target_m: float  # shoulder distance of the position's first wrist target
    message: str


def limits_rad(params: Params) -> np.ndarray:
    """The ranges the volunteer moves in: mechanical and physiological, intersected (5, 2)."""
    return kin.intersect_ranges(params.limits.mechanical_deg.as_array_rad(),
                                params.limits.physiological_deg.as_array_rad())


def _plan_chunk(specs: Sequence[TrialSpec], params: Params) -> list[PoseFailure]:
    limits = limits_rad(params)
    out = []
    for spec in specs:
        try:
            plan_movement(spec, params.sim, params.protocol, limits, params.seed)
        except (MotorModelError, JointLimitError) as exc:
            pose = getattr(exc, "pose", None) or "path"
            first = spec.targets[sc.FIRST_OBJECT[spec.task]]
            out.append(PoseFailure(spec.trial_id, spec.task, spec.position_index, pose,
                                   float(np.linalg.norm(first)), str(exc)))
    return out


def plan_failures(params: Params, specs: Sequence[TrialSpec]) -> list[PoseFailure]:
    """The trials of `specs` whose movement the motor model cannot plan, in trial order."""
    n_jobs = params.sim.n_jobs
    size = max(1, int(np.ceil(len(specs) / (4 * n_jobs))))
    chunks = [specs[i:i + size] for i in range(0, len(specs), size)]
    with parallel_backend(params.compute, n_jobs):
        results = Parallel()(delayed(_plan_chunk)(c, params) for c in chunks)
    return [f for chunk in results for f in chunk]


def _keys(params: Params, failures: Sequence[PoseFailure]) -> str:
    """The params keys that place the failing poses, with their values and a way out."""
    p, s = params.protocol, params.subject
    w = p.workspace
    reach = s.upper_arm_m + s.forearm_m
    nearest = min(f.first_target_m for f in failures)
    keys = [
        f"protocol.workspace.distance_m = {{lo: {w.distance_m.lo:g}, hi: {w.distance_m.hi:g}}} "
        f"(the nearest failing position's first wrist target lies {nearest:.3f} m from the "
        f"shoulder: e.g. hi <= {np.floor((nearest - 0.005) * 100) / 100:.2f})",
        f"protocol.workspace.azimuth_deg = {{lo: {w.azimuth_deg.lo:g}, hi: {w.azimuth_deg.hi:g}}}",
    ]
    if any(f.task == "pour" for f in failures):
        keys.append(f"protocol.pour.offset_m = {list(p.pour.offset_m)}, protocol.pour."
                    f"azimuth_deg = {{lo: {p.pour.azimuth_deg.lo:g}, hi: "
                    f"{p.pour.azimuth_deg.hi:g}}}")
    if any(f.pose.startswith(("1-2", "rest")) or "mouth" in f.pose for f in failures):
        keys.append(f"protocol.mouth_m = {list(p.mouth_m)}, protocol.rest_m = {list(p.rest_m)}")
    keys.append(f"subject.upper_arm_m = {s.upper_arm_m:g}, subject.forearm_m = "
                f"{s.forearm_m:g} (reach {reach:.2f} m)")
    return "; ".join(keys)


def _listing(failures: Sequence[PoseFailure], limit: int = 4) -> str:
    shown = [f"{f.trial_id}: {f.message}" for f in failures[:limit]]
    more = f"; and {len(failures) - limit} more" if len(failures) > limit else ""
    return "; ".join(shown) + more


def refusal(params: Params, failures: Sequence[PoseFailure], why: str) -> ParamsError:
    """The `ParamsError` for `failures`: which poses, and the keys that place them."""
    s = params.subject
    poses = sorted({f.pose for f in failures})
    return ParamsError(
        f"simulate: the volunteer's arm (subject.upper_arm_m = {s.upper_arm_m:g} m, "
        f"subject.forearm_m = {s.forearm_m:g} m) cannot make the {', '.join(poses)} pose(s) of "
        f"{len(failures)} trial(s) inside the joint ranges (limits.mechanical_deg and "
        f"limits.physiological_deg, sim.motor.limit_margin_deg = "
        f"{params.sim.motor.limit_margin_deg:g}); {why}. Nothing was simulated. Move the "
        f"objects with {_keys(params, failures)}. First failures: {_listing(failures)}")


def feasible_positions(
    params: Params,
    train: pd.DataFrame,
    specs_of: Callable[[pd.DataFrame], list[TrialSpec]],
) -> tuple[pd.DataFrame, dict[str, list[dict[str, object]]]]:
    """The training positions whose every trial the motor model can plan.

    Parameters
    ----------
    train : the protocol's training positions (`scene.train_positions`).
    specs_of : the trials simulate makes of a set of positions (`stage.trial_specs`).

    Returns
    -------
    The positions kept (``position_index`` renumbered per task, as the orientation rule does)
    and, per task, the positions dropped with the pose that failed.

    Raises
    ------
    ParamsError
        A pose fails while ``protocol.workspace.orientation_feasible`` is off, or a task keeps
        no position, or dropping does not converge; the message names the poses and the keys.
    """
    keep_feasible = params.protocol.workspace.orientation_feasible
    dropped: dict[str, list[dict[str, object]]] = {}
    for _ in range(MAX_ROUNDS):
        failures = plan_failures(params, specs_of(train))
        if not failures:
            return train, dropped
        if not keep_feasible:
            raise refusal(params, failures, "protocol.workspace.orientation_feasible is off, "
                                            "so no position is dropped")
        bad = {(f.task, f.position_index) for f in failures}
        for task, index in sorted(bad):
            row = train[(train["task"] == task) & (train["position_index"] == index)].iloc[0]
            dropped.setdefault(task, []).append({
                "objects": {c: round(float(v), 4) for c, v in row.items()
                            if str(c).endswith(("_x", "_y", "_z")) and np.isfinite(v)},
                "failed": {f.trial_id: f.pose for f in failures
                           if (f.task, f.position_index) == (task, index)},
            })
        mask = np.array([(t, int(i)) not in bad
                         for t, i in zip(train["task"], train["position_index"], strict=True)])
        left = train[mask]
        empty = [t for t in params.protocol.tasks if not (left["task"] == t).any()]
        if empty:
            raise refusal(params, [f for f in failures if f.task in empty],
                          f"no {', '.join(empty)} position is left where every pose is possible")
        log.warning("simulate: dropped %d training position(s) the volunteer cannot reach in "
                    "every pose (%s)", len(bad), _listing(failures, 2))
        frames = [g.assign(position_index=np.arange(len(g)))
                  for _, g in left.groupby("task", sort=False)]
        train = pd.concat(frames, ignore_index=True)
    raise refusal(params, failures, f"dropping positions did not settle in {MAX_ROUNDS} rounds")
