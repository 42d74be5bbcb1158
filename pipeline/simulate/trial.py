"""One simulated trial, end to end: plan the movement, sample every sensor, build the logs and
the ground truth. Pure: a `TrialSpec` and the params in, numpy/pandas out (no file I/O)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from pipeline.core import kinematics as kin
from pipeline.simulate import sensors
from pipeline.simulate.motor import TrialPlan, check_plan, plan_trial
from pipeline.simulate.params import ProtocolParams, SimParams
from pipeline.simulate.scene import TASK_OBJECTS, Scene
from pipeline.simulate.writers import (
    EventSeries,
    ImuLog,
    ImuSeries,
    JointStateSeries,
    NesmLog,
    PoseSeries,
    Topics,
)

# Which subtasks carry which object (the object moves rigidly with the hand through them).
CARRIED: dict[str, tuple[str, tuple[str, ...]]] = {
    "drink": ("glass", ("1-2", "1-3")),
    "pour": ("bottle", ("2-2", "2-3")),
    "shap": ("sphere", ("3-2",)),
}


@dataclass(frozen=True)
class TrialSpec:
    trial_id: str
    trial_index: int  # global index: seeds the trial and picks its log format
    task: str
    position_index: int
    repetition: int
    subject_id: str
    upper_arm: float
    forearm: float
    objects: dict[str, np.ndarray]  # object -> initial position (3,), base frame
    targets: dict[str, np.ndarray]  # wrist targets (see `scene.wrist_targets`)
    t0_ns: int  # NESM clock at the trial start


@dataclass(frozen=True)
class TrialData:
    plan: TrialPlan
    nesm: NesmLog
    imu: ImuLog
    joints: pd.DataFrame  # truth tables, contracts.md
    boundaries: pd.DataFrame
    clock: pd.DataFrame
    objects: pd.DataFrame
    stats: dict[str, float]


def topics_from_params(sim: SimParams) -> Topics:
    t = sim.topics
    return Topics(t.joint_states, t.events, t.object_pose,
                  {"forearm": t.imu_forearm, "hand": t.imu_hand})


def object_poses(
    plan: TrialPlan, task: str, objects: dict[str, np.ndarray], t: np.ndarray
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Base-frame positions (T, 3) and rotations (T, 3, 3) of the task's objects at times `t`."""
    carried, through = CARRIED[task]
    moves = {m.subtask: m for m in plan.movements}
    t_grab, t_drop = moves[through[0]].start, moves[through[-1]].end
    q, wrist = plan.evaluate(np.concatenate([t, [t_grab]]))
    hand = kin.forward_kinematics(q, plan.upper_arm, plan.forearm).hand
    tc = np.clip(t, t_grab, t_drop)
    qc, wc = plan.evaluate(tc)
    hc = kin.forward_kinematics(qc, plan.upper_arm, plan.forearm).hand
    grabbed = t >= t_grab
    out = {}
    for obj in TASK_OBJECTS[task]:
        pos = np.broadcast_to(objects[obj], (len(t), 3)).copy()
        rot = np.broadcast_to(np.eye(3), (len(t), 3, 3)).copy()
        if obj == carried:
            rel = hc @ hand[-1].T  # the hand's rotation since the grasp
            pos = np.where(grabbed[:, None], objects[obj] + (wc - wrist[-1]), pos)
            rot = np.where(grabbed[:, None, None], rel, rot)
        out[obj] = (pos, rot)
    return out


def pour_tilt(glass: np.ndarray | None, protocol: ProtocolParams) -> float:
    """The pronation [rad] the demonstrator pours with, before repetition scatter.

    It depends on where the glass stands, smoothly: from `pour.tilt_rad.lo` for a glass whose
    wrist target lies at the near edge of the workspace to `.hi` at the far edge (a farther
    pour is made with a more extended arm and a longer stream). A draw per position, as this
    simulator once had, is a target no context-to-goal map can learn: the test positions'
    wPS goal of 2-2 was then noise to the networks.
    """
    lo, hi = protocol.pour.tilt_rad.lo, protocol.pour.tilt_rad.hi
    if glass is None:
        return 0.5 * (lo + hi)
    near, far = protocol.workspace.distance_m.lo, protocol.workspace.distance_m.hi
    reach = float(np.linalg.norm(np.asarray(glass, float) + protocol.grasp_offset_m.glass))
    u = float(np.clip((reach - near) / (far - near), 0.0, 1.0))
    return lo + u * (hi - lo)


def plan_movement(
    spec: TrialSpec,
    sim: SimParams,
    protocol: ProtocolParams,
    limits_rad: np.ndarray,
    seed: int,
) -> tuple[TrialPlan, np.random.Generator, float]:
    """The volunteer's movement of one trial, exactly as `simulate_trial` makes it: the plan,
    the trial's generator after planning (the sensors draw from it next) and the pour tilt.

    Raises `kinematics.JointLimitError` / `motor.MotorModelError` (with the failing ``pose``)
    when the motor model would leave the joint ranges (`limits_rad` (5, 2)).
    """
    rng = np.random.default_rng([seed, 7, spec.trial_index])
    scene = Scene.from_params(protocol)
    tilt = pour_tilt(spec.objects.get("glass"), protocol)
    tilt += protocol.pour.tilt_sd_rad * rng.standard_normal()
    plan = plan_trial(spec.task, spec.targets, scene.head, spec.upper_arm, spec.forearm,
                      limits_rad, sim.motor, tilt, rng)
    check_plan(plan, limits_rad, f"trial {spec.trial_id}")
    return plan, rng, tilt


def simulate_trial(
    spec: TrialSpec,
    sim: SimParams,
    protocol: ProtocolParams,
    limits_rad: np.ndarray,
    seed: int,
) -> TrialData:
    """Simulate one trial. Deterministic in (`seed`, `spec.trial_index`).

    Raises `kinematics.JointLimitError` / `motor.MotorModelError` when the motor model would leave
    the joint ranges (`limits_rad` (5, 2): mechanical ∩ physiological).
    """
    plan, rng, tilt = plan_movement(spec, sim, protocol, limits_rad, seed)
    scene = Scene.from_params(protocol)
    timing = sim.timing

    # NESM joint states
    t_js = sensors.nominal_times(0.0, plan.duration, sim.nesm.rate_hz)
    q, _ = plan.evaluate(t_js)
    qd = sensors.joint_velocity(plan, t_js)
    pos, vel, eff = sensors.encoders(rng, q[:, :4], qd[:, :4], sim.nesm)
    js_stream = sensors.apply_timing(rng, t_js, timing, keep_first=True)
    i = js_stream.index
    js = JointStateSeries(kin.NESM_JOINTS, sensors.to_ns(spec.t0_ns, js_stream.stamp),
                          sensors.to_ns(spec.t0_ns, js_stream.log), pos[i], vel[i], eff[i])

    # Events: the trigger precedes motion onset, the FSM notices the end a little late; the
    # FSM never starts a subtask before it has ended the previous one.
    ev_t, ev_text = [], []
    bounds = plan.boundaries()
    for k, (sub, start, end) in enumerate(bounds):
        t_start = start - rng.uniform(*sim.nesm.event_latency_s)
        next_start = bounds[k + 1][1] if k + 1 < len(bounds) else plan.duration
        t_end = min(end + rng.uniform(*sim.nesm.event_latency_s), 0.5 * (end + next_start))
        ev_t += [max(t_start, ev_t[-1] + 1e-3) if ev_t else t_start, t_end]
        ev_text += [f"start:{sub}", f"end:{sub}"]
    events = EventSeries(sensors.to_ns(spec.t0_ns, np.array(ev_t)), tuple(ev_text))

    # Tracker
    period = 1.0 / sim.tracker.rate_hz
    t_tr = sensors.nominal_times(rng.uniform(0.0, period), plan.duration, sim.tracker.rate_hz)
    poses, tracker_counts = {}, {}
    for obj, (p, r) in object_poses(plan, spec.task, spec.objects, t_tr).items():
        st = sensors.apply_timing(rng, t_tr, timing, keep_first=False)
        p_tr = scene.base_to_tracker(p) + rng.normal(0.0, sim.tracker.noise_m, p.shape)
        quat = Rotation.from_matrix(scene.tracker_rotation.T @ r).as_quat(canonical=True)
        poses[obj] = PoseSeries(sensors.to_ns(spec.t0_ns, st.stamp),
                                sensors.to_ns(spec.t0_ns, st.log), p_tr[st.index],
                                quat[st.index])
        tracker_counts[obj] = st

    # IMUs, on the logger's own clock
    truth = sensors.draw_imu_truth(rng, sim.imu, plan.duration)
    lead = sim.imu.lead_s
    t_imu = sensors.nominal_times(sensors.imu_clock(truth, np.array(-lead)),
                                  sensors.imu_clock(truth, np.array(plan.duration + lead)),
                                  sim.imu.rate_hz)
    samples = sensors.imu_samples(rng, plan, truth, sensors.nesm_time(truth, t_imu), sim.imu)
    streams, imu_counts = {}, {}
    for seg, s in samples.items():
        st = sensors.apply_timing(rng, t_imu, timing, keep_first=False)
        stamp = sensors.to_ns(spec.t0_ns, st.stamp)
        streams[seg] = ImuSeries(
            stamp, stamp, s["orientation"][st.index], s["angular_velocity"][st.index],
            s["linear_acceleration"][st.index], frame_id=f"imu_{seg}",
            orientation_cov=np.deg2rad(sim.imu.orientation_noise_deg) ** 2,
            angular_velocity_cov=sim.imu.gyro_noise_rad_s**2,
            linear_acceleration_cov=sim.imu.accel_noise_m_s2**2,
        )
        imu_counts[seg] = st

    # Truth
    t_truth = sensors.nominal_times(0.0, plan.duration, sim.truth_rate_hz)
    q_truth, _ = plan.evaluate(t_truth)
    joints = pd.DataFrame({"trial_id": spec.trial_id, "t": t_truth,
                           **{j: q_truth[:, k] for k, j in enumerate(kin.JOINTS)}})
    boundaries = pd.DataFrame(
        [(spec.trial_id, sub, start, end) for sub, start, end in plan.boundaries()],
        columns=["trial_id", "subtask", "t_start", "t_end"])
    clock = pd.DataFrame({"trial_id": [spec.trial_id], "offset_s": [truth.clock_offset_s],
                          "drift_ppm": [truth.clock_drift_ppm], "nesm_t0_ns": [spec.t0_ns]})
    objects = pd.DataFrame(
        [(spec.trial_id, o, *spec.objects[o]) for o in TASK_OBJECTS[spec.task]],
        columns=["trial_id", "object", "x", "y", "z"])

    all_streams = [js_stream, *tracker_counts.values(), *imu_counts.values()]
    stats = {
        "duration_s": plan.duration,
        "messages": float(sum(len(s.index) for s in all_streams) + len(ev_text)),
        "dropped": float(sum(s.n_dropped for s in all_streams)),
        "duplicated": float(sum(s.n_duplicated for s in all_streams)),
        "nominal": float(len(t_js) + len(t_tr) * len(poses) + 2 * len(t_imu)),
        "disturbances": float(sum(len(b) for b in truth.bursts.values())),
        "pour_tilt_rad": tilt if spec.task == "pour" else float("nan"),
    }
    return TrialData(plan, NesmLog(js, events, poses), ImuLog(streams), joints, boundaries,
                     clock, objects, stats)
