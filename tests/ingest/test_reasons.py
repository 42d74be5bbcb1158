"""Every quarantine reason in pipeline/ingest/ names its rule, and the params key that bounds it.

A walk over the source: every `RecordingError` and `ClockAlignmentError` built in
``pipeline/ingest/`` passes a rule of `pipeline.ingest.errors.RULES`; where that table says a
params key bounds the rule, the message text itself names the key (or, for the plausibility
rules, `PlausibilityLimits.keys` does, which is checked on every rule by triggering it). Then
the reasons as a user reads them: every rule carries a time or says "whole file".
"""

from __future__ import annotations

import ast

import numpy as np
import pytest

from pipeline.core.params import Limits
from pipeline.ingest import clock
from pipeline.ingest.errors import RULES, WHOLE_FILE, RecordingError
from pipeline.ingest.plausibility import RULE_KEYS, PlausibilityLimits, check_imu, check_nesm
from pipeline.ingest.readers import ImuRecording, NesmRecording, QuarantineReason, Stream
from tests.helpers.params import ingest_params
from tests.helpers.repo import ROOT

INGEST = ROOT / "pipeline" / "ingest"
ERRORS = ("RecordingError", "ClockAlignmentError")


def _calls() -> list[tuple[str, ast.Call]]:
    out = []
    for path in sorted(INGEST.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and \
                    node.func.id in (*ERRORS, "_fail"):
                out.append((f"{path.name}:{node.lineno}", node))
    return out


def _text(node: ast.AST) -> str:
    """The literal text of a message expression (f-string parts, concatenations)."""
    return "".join(n.value for n in ast.walk(node)
                   if isinstance(n, ast.Constant) and isinstance(n.value, str))


def _rule(call: ast.Call) -> ast.AST | None:
    if call.func.id == "_fail":  # _fail(file, stream, k, rule, what, limits)
        return call.args[3]
    return next((k.value for k in call.keywords if k.arg == "rule"), None)


def test_the_walk_finds_the_reasons() -> None:
    calls = _calls()
    assert len(calls) > 40  # readers, trial, clock, plausibility: a walk that found nothing fails
    assert {c.func.id for _, c in calls} == {*ERRORS, "_fail"}


@pytest.mark.parametrize(("where", "call"), _calls(), ids=lambda v: v if isinstance(v, str) else "")
def test_every_reason_has_a_known_rule_and_names_its_key(where: str, call: ast.Call) -> None:
    rule = _rule(call)
    assert rule is not None, f"{where}: no rule"
    if isinstance(rule, ast.Attribute):  # re-raised with the wrapped error's own rule
        assert rule.attr == "rule", where
        return
    if isinstance(rule, ast.Name):  # check_imu's loop over its two range rules
        assert where.startswith("plausibility.py"), where
        return
    assert isinstance(rule, ast.Constant) and rule.value in RULES, f"{where}: {ast.dump(rule)}"
    key = RULES[rule.value]
    if key is None:
        return
    if call.func.id == "_fail":  # the plausibility rules append their keys themselves
        assert rule.value in RULE_KEYS, where
        return
    message = call.args[1] if call.func.id == "RecordingError" else call.args[0]
    assert key in _text(message), f"{where}: the {rule.value} reason does not name {key}"


# ------------------------------------------------------------------- the reasons themselves

CFG = ingest_params()
LIMITS = PlausibilityLimits.from_params(
    Limits.model_validate({
        "mechanical_deg": {"sAA": [-90, 0], "sFE": [-90, 0], "sIE": [-75, 25], "eFE": [0, 120],
                           "wPS": [-100, 100]},
        "physiological_deg": {"sAA": [-95, 10], "sFE": [-110, 10], "sIE": [-80, 35],
                              "eFE": [-5, 140], "wPS": [-95, 95]},
        "velocity_deg_s": {"sAA": 180, "sFE": 180, "sIE": 180, "eFE": 240, "wPS": 300},
    }).mechanical_deg.as_array_rad()[:4], CFG.plausibility)
T0 = 1_555_000_000 * 10**9


def _joints(n: int = 400) -> Stream:
    t = np.arange(n) / 200.0
    q = np.array([-0.6, -0.6, -0.3, 1.0]) + 0.3 * np.sin(np.pi * t)[:, None]
    v = np.repeat((0.3 * np.pi * np.cos(np.pi * t))[:, None], 4, axis=1)
    stamp = T0 + np.round(t * 1e9).astype(np.int64)
    return Stream("/nesm/joint_states", stamp, stamp + 1_000_000,
                  {"position": q, "velocity": v, "effort": np.zeros_like(q)})


def _pose(n: int = 60) -> Stream:
    stamp = T0 + np.round(np.arange(n) / 30 * 1e9).astype(np.int64)
    return Stream("/optitrack/glass/pose", stamp, stamp + 1_000_000,
                  {"position": np.tile([0.4, 0.1, -0.3], (n, 1)),
                   "orientation": np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))})


def _imu(n: int = 200) -> Stream:
    stamp = T0 + np.round(np.arange(n) / 100 * 1e9).astype(np.int64)
    return Stream("/imu/forearm", stamp, stamp.copy(), {
        "orientation": np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
        "angular_velocity": np.full((n, 3), 0.5),
        "linear_acceleration": np.tile([0.0, 0.0, 9.81], (n, 1))})


def _set(stream: Stream, name: str, k: int, j: int, value: float) -> Stream:
    fields = {f: v.copy() for f, v in stream.fields.items()}
    fields[name][k, j] = value
    return Stream(stream.topic, stream.stamp_ns, stream.log_ns.copy(), fields)


def _nesm(joints: Stream | None = None, pose: Stream | None = None) -> NesmRecording:
    return NesmRecording("nesm/t.bag", "ros1", ["sAA", "sFE", "sIE", "eFE"],
                         joints or _joints(), [], {"glass": pose or _pose()})


def _late(stream: Stream) -> Stream:
    log = stream.log_ns.copy()
    log[50] += 2_000_000_000
    return Stream(stream.topic, stream.stamp_ns, log, stream.fields)


FAULTS = {
    "joint_range": lambda: check_nesm(_nesm(_set(_joints(), "position", 100, 1, -2.2)), LIMITS),
    "joint_speed": lambda: check_nesm(_nesm(_set(_joints(), "velocity", 100, 1, 20.0)), LIMITS),
    "position_velocity": lambda: check_nesm(
        _nesm(_set(_joints(), "position", 100, 1, _joints().fields["position"][100, 1] + 0.03)),
        LIMITS),
    "velocity_difference": lambda: check_nesm(
        _nesm(_set(_joints(), "velocity", 100, 1, _joints().fields["velocity"][100, 1] + 1.75)),
        LIMITS),
    "object_jump": lambda: check_nesm(_nesm(pose=_set(_pose(), "position", 30, 0, 1.4)), LIMITS),
    "quaternion_norm": lambda: check_nesm(_nesm(pose=_set(_pose(), "orientation", 30, 3, 1.2)),
                                          LIMITS),
    "stamp_latency": lambda: check_nesm(_nesm(_late(_joints())), LIMITS),
    "imu_gyro_range": lambda: check_imu(ImuRecording("imu/t.mcap", {
        "forearm": _set(_imu(), "angular_velocity", 20, 0, 40.0)}), LIMITS),
    "imu_accel_range": lambda: check_imu(ImuRecording("imu/t.mcap", {
        "forearm": _set(_imu(), "linear_acceleration", 20, 2, 200.0)}), LIMITS),
}


@pytest.mark.parametrize("rule", sorted(FAULTS))
def test_a_plausibility_reason_names_its_rule_time_and_keys(rule: str) -> None:
    with pytest.raises(RecordingError) as info:
        FAULTS[rule]()
    err = info.value
    assert err.rule == rule and err.time_ns is not None
    reason = QuarantineReason.from_error("t", err)
    assert reason.at == f"t={err.time_ns}" and reason.rule == rule
    for key in RULE_KEYS[rule]:
        value = getattr(CFG.plausibility, key)
        assert f"ingest.plausibility.{key} = {value:g}" in err.reason, err.reason


def test_every_plausibility_rule_with_a_key_is_triggered_above_or_elsewhere() -> None:
    # joint_jump needs a step the speed cannot make and the position rule does not see first;
    # stamp_order is raised by the readers (tests/ingest/test_plausibility.py covers both).
    assert set(RULE_KEYS) - set(FAULTS) == {"joint_jump", "stamp_order"}


def test_a_clock_reason_is_about_the_whole_file_and_names_its_key() -> None:
    t = np.arange(0.0, 12.0, 0.01)
    speed = np.abs(np.sin(t)) * (t > 1)
    with pytest.raises(clock.ClockAlignmentError) as info:
        clock.estimate_clock(t, speed, t + 0.3, np.random.default_rng(0).random(t.size))
    err = RecordingError("imu/t.mcap", str(info.value), "/imu/forearm", rule=info.value.rule)
    reason = QuarantineReason.from_error("t", err)
    assert (reason.rule, reason.at, reason.time_ns) == ("clock_correlation", WHOLE_FILE, None)
    assert "ingest.clock.min_correlation = 0.6" in reason.reason
