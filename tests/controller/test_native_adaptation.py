"""The C++ port of the planner's front half (controller/src/adaptation.*) against the torch
planner: networks, reach target, swivel search (mode "swivel"), palm correction, rest blend and
the 'reachable' flag of `Planner.adapted_status`, request by request.

The runtime's sources are compiled here with the runtime's flags, with the driver
controller/tests/adaptation_check.cpp, and fed the planner's buffers and requests as JSON. The
planner is built from the small synthetic fit/network data of tests/helpers (real mechanical
limits, loops 2, the default swivel settings), so nothing here reads data/.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.cli import load_all_params
from pipeline.core.kinematics import reach_shell, wrist_position
from pipeline.core.tasks import SUBTASKS, TASKS
from pipeline.planner.adaptation import _candidates, search_constants, swivel_search
from pipeline.planner.build import build_planner
from pipeline.planner.rest import rest_posture
from pipeline.planner.runtime import Planner
from tests.helpers.controller import require_native_toolchain
from tests.helpers.export_root import fake_networks
from tests.helpers.repo import ROOT
from tests.helpers.train_data import SCENE, make_dataset

# The module's fixtures are costly: one worker builds them once (not one per worker).
pytestmark = pytest.mark.xdist_group("native-adaptation")

# The runtime's sources with the runtime's flags; the driver (JSON in and out, nlohmann's
# templates: most of the compile time) unoptimised, it only times and prints them.
RUNTIME = [ROOT / "controller/src/adaptation.cpp", ROOT / "controller/src/kinematics.cpp"]
RUNTIME_FLAGS = ["-std=gnu++17", "-O3", "-ffp-contract=off", "-Wall", "-Wextra"]
DRIVER = ROOT / "controller/tests/adaptation_check.cpp"
DRIVER_FLAGS = ["-std=gnu++17", "-O0", "-Wall", "-Wextra"]
MECH = load_all_params(ROOT / "params.yaml").limits.mechanical_deg.as_array_rad()
GOAL_TOL_RAD = 1e-10
# Targets beyond the straight arm are pulled onto the shell |p| = d3 + d5, where eFE =
# pi - acos(c) with c within a few ulps of -1: one ulp of c moves eFE by 2e-8 rad. torch.sqrt,
# which computes the two square roots before it, is not correctly rounded in this wheel (MKL's
# VML: 1.2 % of inputs one ulp off, measured, with any ATEN_CPU_CAPABILITY), std::sqrt is; so
# those rows agree only to ~3e-8 rad.
STRAIGHT_ARM_TOL_RAD = 1e-7
PER_SUBTASK = 200


def _num(x: float) -> float | str:
    """A JSON number, or the driver's spelling of a non-finite one."""
    x = float(x)
    if math.isfinite(x):
        return x
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def _flat(t: torch.Tensor) -> list:
    return [_num(v) for v in t.reshape(-1).tolist()]


def model_json(planner: Planner) -> dict:
    """The AdaptationModel fields of `planner` (its buffers, flattened row-major)."""
    out = {k: _flat(getattr(planner, k)) for k in (
        "W1", "b1", "W2", "b2", "x_mean", "x_std", "y_mean", "y_std", "target_sel",
        "target_off", "adapt", "palm_dir", "palm_fix", "palm_axis")}
    out.update(n_subtasks=len(planner.subtasks), hidden=int(planner.W1.shape[2]),
               n_out=int(planner.W2.shape[2]),
               limits=[[_num(v) for v in row] for row in planner.limits.tolist()],
               rest_q=_flat(planner.rest_q), has_rest=float(planner.has_rest) == 1.0,
               loops=planner.loops, reach_tolerance_m=planner.reach_tolerance_m,
               swivel=[planner.swivel_grid, planner.swivel_levels, planner.swivel_points],
               constants=search_constants())
    return out


def run_driver(binary: Path, payload: dict, tmp_path: Path, *args: str) -> dict:
    path = tmp_path / "input.json"
    path.write_text(json.dumps(payload))
    done = subprocess.run([str(binary), str(path), *args], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _value(v: float | str) -> float:
    return float(v)  # also the driver's "inf", "-inf", "nan"


def straight_arm_rows(target: np.ndarray, arms: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """Rows whose target the search pulls onto a shell where eFE is 0 or pi (see
    STRAIGHT_ARM_TOL_RAD): eFE's range reaches that end and |P_d| is at or past the shell."""
    r_min, r_max = reach_shell(arms[:, 0], arms[:, 1], (limits[3, 0], limits[3, 1]))
    dist = np.linalg.norm(target, axis=1)
    lo, hi = np.clip(limits[3], 0.0, math.pi)
    return (((lo == 0.0) & (dist >= r_max * (1 - 1e-9)))
            | ((hi == math.pi) & (dist <= r_min * (1 + 1e-9))))


@pytest.fixture(scope="module")
def driver(tmp_path_factory) -> Path:
    require_native_toolchain("controller/tests/adaptation_check")
    folder = tmp_path_factory.mktemp("native_adaptation")
    out = folder / "adaptation_check"
    objects = []
    for source, flags in [(s, RUNTIME_FLAGS) for s in RUNTIME] + [(DRIVER, DRIVER_FLAGS)]:
        objects.append(folder / (source.stem + ".o"))
        build = subprocess.run(["g++", *flags, "-c", str(source), "-o", str(objects[-1])],
                               capture_output=True, text=True)
        assert build.returncode == 0, build.stderr[-4000:]
        assert "warning" not in build.stderr, build.stderr[-4000:]
    link = subprocess.run(["g++", *map(str, objects), "-o", str(out)], capture_output=True,
                          text=True)
    assert link.returncode == 0, link.stderr[-4000:]
    return out


@pytest.fixture(scope="module")
def planners() -> dict[str, Planner]:
    """The swivel planner with the demonstrated rest posture, and one without (rest = the
    networks' rest goal clipped into the ranges). The networks' output weights are scaled up so
    that the goals spread over the workspace instead of sitting at the demonstrations' mean."""
    data = make_dataset({"drink": 12, "pour": 8, "shap": 10}, repetitions=1)
    nets = fake_networks(data, hidden=6, seed=1)
    for net in nets["subtasks"].values():
        net["W2"] = net["W2"] * 30.0
    common = dict(rate_hz=20.0, loops=2, mode="swivel", limits_rad=MECH,
                  reach_tolerance_m=0.010, swivel=(180, 3, 21))
    return {"rest": build_planner(data["basis"], nets, SCENE,
                                  rest_rad=rest_posture(data["dmp"]), **common),
            "no_rest": build_planner(data["basis"], nets, SCENE, **common)}


def _requests(planner: Planner, per_subtask: int, seed: int
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per subtask: half the contexts on the training table (the fan of tests/helpers, a little
    wider), half anywhere in a box around the arm (far, near and behind targets: unreachable
    ones); a second object 6-14 cm beside the first where the task has one (else the context's
    zero padding); arms of 0.22-0.42 m."""
    rng = np.random.default_rng(seed)
    idx, ctx, arms = [], [], []
    half = per_subtask // 2
    for i in range(len(planner.subtasks)):
        table = np.column_stack([rng.uniform(0.26, 0.48, half), rng.uniform(-0.26, 0.10, half),
                                 SCENE["table_z"] + rng.normal(0.0, 0.01, half)])
        wide = rng.uniform([-0.1, -0.6, -0.7], [0.8, 0.4, 0.4], (per_subtask - half, 3))
        first = np.concatenate([table, wide])
        second = first + np.column_stack([rng.uniform(-0.03, 0.03, per_subtask),
                                          rng.uniform(0.06, 0.14, per_subtask),
                                          np.zeros(per_subtask)])
        if TASKS[SUBTASKS[planner.subtasks[i]].task].context_size == 3:
            second[:] = 0.0
        ctx.append(np.concatenate([first, second], 1))
        arms.append(rng.uniform(0.22, 0.42, (per_subtask, 2)))
        idx.append(np.full(per_subtask, i))
    return (torch.as_tensor(np.concatenate(idx)), torch.as_tensor(np.concatenate(ctx)),
            torch.as_tensor(np.concatenate(arms)))


def _compare_requests(driver: Path, planner: Planner, tmp_path: Path, per_subtask: int,
                      seed: int) -> dict:
    idx, ctx, arms = _requests(planner, per_subtask, seed)
    with torch.no_grad():
        goals, weights, reachable = planner.adapted_status(idx, ctx, arms)
        target = planner.target(idx, ctx).numpy()
        learnt, _ = planner.networks(idx, ctx)
    payload = {"model": model_json(planner), "requests": [
        {"subtask": int(i), "context": c.tolist(), "arm": a.tolist()}
        for i, c, a in zip(idx.tolist(), ctx.numpy(), arms.numpy(), strict=True)]}
    rows = run_driver(driver, payload, tmp_path)["requests"]
    got_goals = np.array([[_value(v) for v in r["goals"]] for r in rows])
    got_weights = np.array([[_value(v) for v in r["weights"]] for r in rows])
    got_reachable = np.array([r["reachable"] for r in rows])
    ref_goals, ref_weights = goals.numpy(), weights.reshape(len(idx), -1).numpy()

    np.testing.assert_array_equal(got_reachable, reachable.numpy())
    np.testing.assert_allclose(got_weights, ref_weights, rtol=1e-10, atol=1e-300)
    np.testing.assert_allclose(np.array([r["target"] for r in rows]), target, rtol=0, atol=0)
    np.testing.assert_allclose(np.array([r["learnt_goals"] for r in rows]), learnt.numpy(),
                               rtol=1e-12, atol=1e-13)
    straight = straight_arm_rows(target, arms.numpy(), planner.limits.numpy())
    diff = np.abs(got_goals - ref_goals).max(1)
    assert diff[~straight].max() <= GOAL_TOL_RAD, (
        f"worst row {np.argmax(np.where(straight, 0, diff))}: {diff[~straight].max():.3g} rad")
    if straight.any():
        assert diff[straight].max() <= STRAIGHT_ARM_TOL_RAD
    return {"subtask": idx.numpy(), "reachable": reachable.numpy(), "diff": diff,
            "straight": straight, "adapt": planner.adapt[idx].numpy(),
            "palm_fix": planner.palm_fix[idx].numpy(), "palm_axis": planner.palm_axis[idx].numpy()}


def test_requests_match_the_torch_planner(driver, planners, tmp_path):
    out = _compare_requests(driver, planners["rest"], tmp_path, PER_SUBTASK, seed=0)
    # The population holds what the comparison is about: reach rows both reachable and not,
    # rest rows, each hand constraint (none, palm, thumb), and on the reachable reach rows the
    # numbers agree to rounding (the tolerance above is 1e-10).
    reach = out["adapt"] == 1
    assert out["reachable"][reach].mean() > 0.3 and (~out["reachable"][reach]).sum() > 50
    assert (~reach).sum() >= PER_SUBTASK
    fix, thumb = out["palm_fix"] == 1, out["palm_axis"] == 1
    assert (reach & ~fix).any() and (fix & ~thumb).any() and (fix & thumb).any()
    assert out["diff"][reach & out["reachable"] & ~out["straight"]].max() < 1e-11


def test_rest_without_a_rest_posture_and_other_loop_counts(driver, planners, tmp_path):
    """has_rest 0 (rest = the learnt rest goal, clipped), and 0, 1, 3 loops (wPS from the palm
    constraint only after a loop; later loops refine around the last result)."""
    import copy

    _compare_requests(driver, planners["no_rest"], tmp_path, 40, seed=1)
    for loops in (0, 1, 3):
        planner = copy.copy(planners["rest"])  # shares the buffers, own loops
        planner.loops = loops
        _compare_requests(driver, planner, tmp_path, 24, seed=2 + loops)


def _searches(rng: np.random.Generator, n: int, limits: np.ndarray) -> dict[str, np.ndarray]:
    """swivel_search inputs: a third of the targets the wrist of an in-range posture (with the
    reference that posture in a sixth of all rows: third scores near 0, ties), a third anywhere
    in a box (unreachable ones), the rest at or beyond the straight arm, at the shoulder or
    above it; arms of 0.15-0.45 m (some equal); palm, thumb and blended hand axes; about half of
    the searches sweep."""
    lo = np.where(np.isfinite(limits[:, 0]), limits[:, 0], -3.0)
    hi = np.where(np.isfinite(limits[:, 1]), limits[:, 1], 3.0)
    arms = rng.uniform(0.15, 0.45, (n, 2))
    arms[: n // 20, 1] = arms[: n // 20, 0]
    q_true = rng.uniform(lo, hi, (n, 5))
    target = wrist_position(q_true, arms[:, 0], arms[:, 1])
    third = n // 3
    target[third: 2 * third] = rng.uniform(-0.9, 0.9, (third, 3))
    rest = target[2 * third:]
    unit = rest / np.linalg.norm(rest, axis=1, keepdims=True)
    reach = arms[2 * third:].sum(1, keepdims=True)
    rest[:] = unit * reach * rng.choice([1.0, 1.0 + 1e-12, 1.02], size=(len(rest), 1))
    rest[: len(rest) // 10, :2] *= 1e-12  # above / below the shoulder
    rest[len(rest) // 10: len(rest) // 10 + 3] = 0.0
    q_ref = rng.uniform(lo - 0.3, hi + 0.3, (n, 5))
    q_ref[: n // 6] = q_true[: n // 6]
    palm = rng.normal(size=(n, 3))
    palm /= np.linalg.norm(palm, axis=1, keepdims=True)
    palm[: n // 4] = [0.0, 1.0, 0.0]
    palm[n // 4: n // 3] = [0.0, 0.0, -1.0]
    return {"q_ref": q_ref, "target": target, "arm": arms, "palm_dir": palm,
            "palm_fix": rng.choice([0.0, 1.0, 0.5], size=n, p=[0.3, 0.65, 0.05]),
            "palm_axis": rng.choice([0.0, 1.0, 0.5], size=n, p=[0.45, 0.45, 0.1]),
            "sweep": rng.uniform(size=n) < 0.5}


def _search_payload(model: dict, inputs: dict[str, np.ndarray]) -> dict:
    n = len(inputs["q_ref"])
    return {"model": model, "searches": [
        {k: (v[i].tolist() if v.ndim > 1 else (bool(v[i]) if k == "sweep" else float(v[i])))
         for k, v in inputs.items()} for i in range(n)]}


@pytest.mark.parametrize("limits", ["mechanical", "unbounded", "narrow", "wide"])
def test_pruned_search_is_the_plain_search_bit_for_bit(driver, planners, tmp_path, limits):
    """The search that skips the scores which cannot change its pick returns the plain
    transcription's joints bit for bit: every hand constraint, both loops' variants, targets
    reachable, unreachable and on the singular sets, other ranges, swivel settings and search
    constants."""
    rng = np.random.default_rng(["mechanical", "unbounded", "narrow", "wide"].index(limits))
    table = {"mechanical": MECH, "unbounded": np.array([[-np.inf, np.inf]] * 5),
             "wide": np.array([[-3.2, 3.2]] * 4 + [[-1.0, 1.0]])}
    if limits == "narrow":
        lo = rng.uniform(-1.5, 0.5, 5)
        table["narrow"] = np.stack([lo, lo + rng.uniform(0.05, 1.0, 5)], 1)
    model = model_json(planners["rest"])
    model["limits"] = [[_num(v) for v in row] for row in table[limits]]
    if limits == "wide":  # other search constants too
        model["constants"] = {"tie_rad": 1e-9, "orientation_slack_rad": 0.2, "singular_steps": 5,
                              "singular_first_rad": 1e-4, "singular_last_rad": 0.5,
                              "singular_cell_floor_rad": 1e-6}
    for swivel in ([180, 3, 21], [36, 2, 7], [7, 4, 4]):
        model["swivel"] = swivel
        rows = run_driver(driver, _search_payload(model, _searches(rng, 700, table[limits])),
                          tmp_path)["searches"]
        pruned = np.array([[_value(v) for v in r["q4"]] for r in rows])
        plain = np.array([[_value(v) for v in r["plain"]] for r in rows])
        assert np.isfinite(pruned).all()
        differ = np.flatnonzero((pruned != plain).any(1))
        assert differ.size == 0, f"swivel {swivel}: rows {differ}"


def test_search_matches_torch(driver, planners, tmp_path):
    """swivel_search on its own against adaptation.swivel_search, both loops' variants and every
    hand constraint (a blended axis too), the mechanical ranges."""
    rng = np.random.default_rng(7)
    inputs = _searches(rng, 600, MECH)
    planner = planners["rest"]
    rows = run_driver(driver, _search_payload(model_json(planner), inputs), tmp_path)["searches"]
    got = np.array([r["q4"] for r in rows])
    ref = np.zeros_like(got)
    t = lambda a: torch.as_tensor(np.asarray(a, float))  # noqa: E731
    for mode in (True, False):
        sel = np.flatnonzero(inputs["sweep"] == mode)
        ref[sel] = swivel_search(
            t(inputs["q_ref"][sel]), t(inputs["target"][sel]), t(inputs["arm"][sel]),
            planner.limits, t(inputs["palm_dir"][sel]), t(inputs["palm_fix"][sel]),
            planner.swivel_grid, planner.swivel_levels, planner.swivel_points, mode,
            palm_axis=t(inputs["palm_axis"][sel])).numpy()
    diff = np.abs(got - ref).max(1)
    straight = straight_arm_rows(inputs["target"], inputs["arm"], MECH)
    assert straight.sum() > 20
    assert diff[~straight].max() <= GOAL_TOL_RAD
    assert diff[straight].max() <= STRAIGHT_ARM_TOL_RAD


def test_candidates_are_torchs(driver, planners, tmp_path):
    """The first level's swivel angles and spacings: the uniform grid and all spacings bit for
    bit, the angles packed around the singular swivel (from an atan2) to rounding, wrapped into
    (-pi, pi] as torch.remainder does (some of them across the wrap)."""
    rng = np.random.default_rng(3)
    p = rng.normal(size=(300, 3)) * 0.4
    p[:20, :2] *= 1e-11  # targets above / below the shoulder: the forward fallback of the frame
    payload = {"model": model_json(planners["rest"]),
               "candidates": [{"p": row.tolist(), "grid": grid}
                              for grid in (180, 7) for row in p]}
    rows = run_driver(driver, payload, tmp_path)["candidates"]
    wrapped = 0
    for k, grid in enumerate([180] * len(p) + [7] * len(p)):
        gamma, spacing = _candidates(torch.as_tensor(p[k % len(p)])[None], grid)
        got_gamma, got_spacing = np.array(rows[k]["gamma"]), np.array(rows[k]["spacing"])
        assert np.array_equal(got_spacing, spacing[0].numpy())
        assert np.array_equal(got_gamma[:grid], gamma[0, :grid].numpy())
        near = gamma[0, grid:].numpy()
        np.testing.assert_allclose(got_gamma[grid:], near, rtol=0, atol=1e-15)
        wrapped += bool(np.any(np.diff(near) < 0))
    assert wrapped > 0


def test_bench_mode_prints_the_median(driver, planners, tmp_path):
    idx, ctx, arms = _requests(planners["rest"], 2, seed=9)
    payload = {"model": model_json(planners["rest"]), "requests": [
        {"subtask": int(i), "context": c.tolist(), "arm": a.tolist()}
        for i, c, a in zip(idx.tolist(), ctx.numpy(), arms.numpy(), strict=True)]}
    out = run_driver(driver, payload, tmp_path, "--bench", "50", "--request", "1")
    assert out["iterations"] == 50 and out["request"] == 1
    assert 0.0 < out["min_us"] <= out["median_us"] <= out["max_us"]
