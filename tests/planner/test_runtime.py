"""The runtime planner: parity with a direct computation, adaptation, export-ability."""

from __future__ import annotations

import json
import os

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.core import dmp
from pipeline.core.kinematics import JOINTS, geometric_jacobian, wrist_position
from pipeline.core.tasks import SUBTASKS, TASKS
from pipeline.planner.runtime import (
    PlannerError,
    build_planner,
    planner_input_slots,
    scene_points,
    target_map,
    wrist_position_jacobian,
)
from pipeline.train import networks as nn
from tests.helpers.train_data import SCENE, write_dataset

F64 = torch.float64


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A small synthetic dataset trained by the `train` stage, then loaded back."""
    from pipeline.train import stage as train

    root = write_dataset(tmp_path_factory.mktemp("planner"))
    cwd = os.getcwd()
    threads = torch.get_num_threads()
    os.chdir(root)
    try:
        assert train.main([]) == 0
    finally:
        os.chdir(cwd)
        torch.set_num_threads(threads)
    return {
        "root": root,
        "networks": torch.load(root / "data/models/networks.pt", weights_only=True),
        "basis": pd.read_parquet(root / "data/fit/basis.parquet"),
        "scene": json.loads((root / "data/sim/scene/scene.json").read_text()),
        "eval": pd.read_parquet(root / "data/sim/scene/eval_positions.parquet"),
    }


_PLANNERS: dict[int, object] = {}


def _planner(trained, loops: int = 2, mode: str = "output"):
    """One planner per trained fixture (building the maps is the slow part); a fresh copy of
    its settings per call."""
    import copy

    key = id(trained)
    if key not in _PLANNERS:
        _PLANNERS[key] = build_planner(trained["basis"], trained["networks"], trained["scene"],
                                       rate_hz=200.0)
    planner = copy.copy(_PLANNERS[key])  # shares the buffers, own loops/mode
    planner.loops, planner.mode = loops, mode
    return planner


def _requests(planner, trained, subtask: str, arm=(0.33, 0.30)):
    task = TASKS[SUBTASKS[subtask].task]
    pos = trained["eval"][trained["eval"]["task"] == task.id]
    ctx = np.zeros((len(pos), 6))
    ctx[:, : task.context_size] = pos[task.context_columns()].to_numpy(float)
    n = len(pos)
    idx = torch.full((n,), planner.subtasks.index(subtask), dtype=torch.long)
    arms = torch.tensor([arm] * n, dtype=F64)
    q0 = torch.tensor(np.tile([-0.2, -0.3, -0.1, 0.8, -0.5], (n, 1)), dtype=F64)
    return idx, torch.as_tensor(ctx), arms, q0


def test_wrist_jacobian_matches_the_numpy_geometric_jacobian():
    rng = np.random.default_rng(0)
    q = rng.uniform(-1.2, 1.2, size=(20, 5))
    arms = rng.uniform(0.28, 0.40, size=(20, 2))
    ref = geometric_jacobian(q, arms[:, 0], arms[:, 1])[:, :3, :4]
    got = wrist_position_jacobian(torch.as_tensor(q), torch.as_tensor(arms[:, 0]),
                                  torch.as_tensor(arms[:, 1])).numpy()
    np.testing.assert_allclose(got, ref, atol=1e-14)


def test_target_map_selects_the_object_plus_its_offset():
    pts = scene_points(SCENE)
    ctx = np.array([0.4, -0.1, -0.32, 0.41, 0.0, -0.32])
    sel, off = target_map("2-2", pts)  # pour point: above the glass (second object of pour)
    np.testing.assert_allclose(sel @ ctx + off, ctx[3:] + np.array(SCENE["pour_offset"]))
    sel, off = target_map("3-1", pts)
    np.testing.assert_allclose(sel @ ctx + off, ctx[:3] + np.array(SCENE["grasp_offset"]["sphere"]))
    sel, off = target_map("1-2", pts)
    np.testing.assert_allclose(sel @ ctx + off, SCENE["mouth"])


@pytest.mark.parametrize("subtask", ["1-1", "1-2", "2-2", "3-3"])
def test_planner_equals_networks_plus_dmp_rollout(trained, subtask):
    planner = _planner(trained, loops=0)
    idx, ctx, arms, q0 = _requests(planner, trained, subtask)
    with torch.no_grad():
        q, qd, n_valid = planner(idx, ctx, arms, q0)
    net = trained["networks"]["subtasks"][subtask]
    slots = planner_input_slots(subtask, net["context_columns"])
    x = (ctx[:, slots] - net["x_mean"]) / net["x_std"]
    nets = nn.Nets(net["W1"], net["b1"], net["W2"], net["b2"])
    y = nn.forward(nets, x.expand(5, -1, -1)) * net["y_std"][:, None] + net["y_mean"][:, None]
    goals, weights = y[..., 0].T.numpy(), y[..., 1:].permute(1, 0, 2).numpy()  # (B,5), (B,5,N)
    basis = trained["basis"].set_index(["subtask", "joint"])
    tau = float(basis.loc[(subtask, JOINTS[0]), "tau"])
    n = round(tau * 200.0) + 1
    assert torch.all(n_valid == n)
    s = np.linspace(0.0, 1.0, n)
    for j, joint in enumerate(JOINTS):
        row = basis.loc[(subtask, joint)]
        b = dmp.Basis(np.asarray(row["centres"])[None], np.asarray(row["widths"])[None],
                      dmp.DMPConstants(row["alpha_q"], row["beta_q"], row["alpha_x"]))
        maps = dmp.linear_rollout_maps(b, s, substeps=4)
        k = goals[:, j] - q0[:, j].numpy() if row["mode"] == "goal" else np.full(len(goals),
                                                                                  row["amplitude"])
        kw = (k[:, None] * weights[:, j, : len(row["centres"])])[:, None, :]
        q_ref, qd_ref = dmp.apply_rollout(maps, q0[:, j: j + 1].numpy(), goals[:, j: j + 1], kw,
                                          tau)
        np.testing.assert_allclose(q[:, :n, j].numpy(), q_ref[..., 0], atol=1e-8)
        np.testing.assert_allclose(qd[:, :n, j].numpy(), qd_ref[..., 0], atol=1e-6)
    # Padding past the subtask's own duration holds the last position, at rest (the same
    # columns, summed at another SIMD lane: equal to rounding).
    torch.testing.assert_close(q[:, n:], q[:, n - 1: n].expand_as(q[:, n:]), rtol=0, atol=1e-14)
    assert torch.equal(qd[:, n:], torch.zeros_like(qd[:, n:]))


@pytest.mark.parametrize("arm", [(0.30, 0.30), (0.38, 0.38), (0.30, 0.38), (0.38, 0.30)])
def test_output_adaptation_reaches_the_target_for_other_arms(trained, arm):
    planner = _planner(trained)
    for subtask in ("1-1", "1-2", "2-1", "2-2", "3-2"):
        idx, ctx, arms, _ = _requests(planner, trained, subtask, arm)
        target = planner.target(idx, ctx)
        errors = []
        for loops in range(3):
            planner.loops = loops
            with torch.no_grad():
                goals, _ = planner.adapted(idx, ctx, arms)
            errors.append(planner.reach_error(goals, target, arms).norm(dim=1))
        raw, _ = planner.networks(idx, ctx)
        assert torch.all(errors[1] < errors[0]) and torch.all(errors[2] <= errors[1] + 1e-12)
        assert float(errors[2].max()) < 0.010, (subtask, arm, errors[2].max())
        if subtask in ("1-2", "2-2"):  # no fixed orientation: the learnt wPS (mouth, tilt)
            np.testing.assert_allclose(goals[:, 4], raw[:, 4].detach(), atol=0)
        else:  # the others take eqs 24-25 on the adapted arm (see the palm-constraint test)
            assert not torch.equal(goals[:, 4], raw[:, 4].detach())
        # The patient's wrist actually is at P_d: check with the numpy kinematics.
        p = wrist_position(goals.numpy(), arm[0], arm[1])
        assert np.max(np.linalg.norm(p - target.numpy(), axis=1)) < 0.010


def test_input_adaptation_shifts_only_object_targets(trained):
    planner_in = _planner(trained, mode="input")
    planner_out = _planner(trained, mode="output")
    idx, ctx, arms, _ = _requests(planner_in, trained, "1-2", (0.38, 0.36))  # mouth: fixed
    g_in, _ = planner_in.adapted(idx, ctx, arms)
    g_out, _ = planner_out.adapted(idx, ctx, arms)
    # the NESM goals agree; the output mode also re-applies the palm constraint to wPS
    torch.testing.assert_close(g_in[:, :4], g_out[:, :4])
    idx, ctx, arms, _ = _requests(planner_in, trained, "1-1", (0.38, 0.36))
    g_in, _ = planner_in.adapted(idx, ctx, arms)
    g_out, _ = planner_out.adapted(idx, ctx, arms)
    assert not torch.allclose(g_in, g_out)


def test_planner_exports_with_torch_export(trained):
    planner = _planner(trained)
    args = _requests(planner, trained, "2-1", (0.34, 0.32))
    with torch.no_grad():
        eager = planner(*args)
    exported = torch.export.export(planner, args)
    out = exported.module()(*args)
    for a, b in zip(eager, out, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)


def test_plan_convenience_and_its_errors(trained):
    planner = _planner(trained)
    objects = {"sphere": [0.38, -0.1, -0.32], "target": [0.37, -0.02, -0.32]}
    out = planner.plan("shap", "3-2", objects, (0.33, 0.30), [-0.2, -0.3, -0.1, 0.8, -1.2])
    n = len(out["t"])
    assert out["q"].shape == (n, 5) and out["qd"].shape == (n, 5)
    np.testing.assert_allclose(out["q"][0], [-0.2, -0.3, -0.1, 0.8, -1.2], atol=1e-12)
    assert out["t"][-1] == pytest.approx((n - 1) / 200.0)
    with pytest.raises(PlannerError, match="missing object 'target'"):
        planner.plan("shap", "3-2", {"sphere": [0.4, 0, -0.3]}, (0.33, 0.3), [0] * 5)
    with pytest.raises(PlannerError, match="not in this planner"):
        planner.plan("drink", "3-2", objects, (0.33, 0.3), [0] * 5)


def test_build_planner_rejects_bad_inputs(trained):
    with pytest.raises(PlannerError, match="format"):
        build_planner(trained["basis"], {"format": "other"}, trained["scene"])
    scene = {k: v for k, v in trained["scene"].items() if k != "mouth"}
    with pytest.raises(PlannerError, match="'mouth'"):
        build_planner(trained["basis"], trained["networks"], scene)
    basis = trained["basis"][trained["basis"]["joint"] != "eFE"]
    with pytest.raises(PlannerError, match="eFE"):
        build_planner(basis, trained["networks"], trained["scene"])
    with pytest.raises(PlannerError, match="mode"):
        build_planner(trained["basis"], trained["networks"], trained["scene"], mode="sideways")


def test_limit_respecting_correction_keeps_goals_in_range_and_still_reduces_error(trained):
    from pipeline.cli import load_all_params
    from pipeline.core.kinematics import within_limits

    limits = load_all_params().limits.mechanical_deg.as_array_rad()
    before = limits.copy()
    planner = build_planner(trained["basis"], trained["networks"], trained["scene"],
                            rate_hz=50.0, limits_rad=limits)
    free = _planner(trained)
    checked = 0
    for subtask in ("1-1", "1-2", "2-1", "3-1"):
        for arm in ((0.38, 0.38), (0.30, 0.38), (0.30, 0.30)):
            idx, ctx, arms, _ = _requests(planner, trained, subtask, arm)
            target = planner.target(idx, ctx)
            raw, _ = planner.networks(idx, ctx)
            goals, _ = planner.adapted(idx, ctx, arms)
            assert within_limits(goals.numpy(), limits).all()
            e0 = planner.reach_error(raw, target, arms).norm(dim=1)
            e2 = planner.reach_error(goals, target, arms).norm(dim=1)
            raw_inside = torch.as_tensor(within_limits(raw.detach().numpy(), limits))
            assert torch.all(e2[raw_inside] <= e0[raw_inside] + 1e-12)
            # Where the unbounded correction ends inside the ranges, the bounded one reaches the
            # target too (its path may differ where an intermediate loop hit a limit).
            g_free, _ = free.adapted(idx, ctx, arms)
            inside = torch.as_tensor(within_limits(g_free.numpy(), limits))
            assert bool(torch.all(e2[inside] < 0.010)), (subtask, arm)
            checked += int(inside.sum())
    assert checked > 0
    np.testing.assert_array_equal(limits, before)  # the caller's array is not aliased


def test_closed_form_spd_solve_matches_torch_linalg():
    import torch

    from pipeline.planner.runtime import _solve_spd3

    gen = torch.Generator().manual_seed(0)
    a = torch.randn(64, 3, 3, dtype=torch.float64, generator=gen)
    a = a @ a.transpose(1, 2) + 1e-3 * torch.eye(3, dtype=torch.float64)
    b = torch.randn(64, 3, dtype=torch.float64, generator=gen)
    expected = torch.linalg.solve(a, b[..., None])[..., 0]
    assert torch.allclose(_solve_spd3(a, b), expected, rtol=1e-9, atol=1e-9)


def test_rest_subtasks_keep_the_learnt_rest_posture(trained):
    """Rest is a joint posture: the rest subtasks' goals are the networks' own, for any arm."""
    planner = _planner(trained)
    rest_subtasks = [s for s in ("1-4", "2-4", "3-3") if s in planner.subtasks]
    assert rest_subtasks
    for subtask in rest_subtasks:
        for arm in ((0.38, 0.38), (0.30, 0.30)):
            idx, ctx, arms, _ = _requests(planner, trained, subtask, arm)
            raw, _ = planner.networks(idx, ctx)
            goals, _ = planner.adapted(idx, ctx, arms)
            assert torch.equal(goals, raw)


def test_adapted_goals_meet_the_fixed_orientation_target(trained):
    """After the output correction, a subtask whose task definition fixes the hand orientation
    (`core.targets.fixed_orientation`: palm normal +y for 1-1/2-1, thumb side +y for 3-1/3-2)
    gets the wPS that turns that axis closest to +y on its adapted NESM joints (inside the wPS
    range); the pour and the mouth keep the learnt wPS."""
    from pipeline.core.kinematics import wps_for_axis
    from pipeline.core.targets import fixed_orientation

    planner = _planner(trained)
    checked = 0
    for subtask in ("1-1", "1-2", "2-1", "2-2", "3-1", "3-2"):
        if subtask not in planner.subtasks:
            continue
        idx, ctx, arms, _ = _requests(planner, trained, subtask, (0.36, 0.32))
        goals, _ = planner.adapted(idx, ctx, arms)
        g = goals.detach().numpy()
        fixed = fixed_orientation(subtask)
        if fixed is None:
            raw, _ = planner.networks(idx, ctx)
            np.testing.assert_allclose(g[:, 4], raw[:, 4].detach().numpy(), atol=0)
        else:
            expected = np.clip(wps_for_axis(g, *fixed), *planner.limits[4].numpy())
            np.testing.assert_allclose(g[:, 4], expected, atol=1e-12)
            checked += 1
    assert checked >= 3


def test_planner_targets_are_the_task_definition(trained):
    """The planner's own wrist targets (the map the exported graph uses) and fixed orientations
    are those `core.targets.build_targets` gives every planner and the scoring."""
    from pipeline.core import targets as tg

    planner = _planner(trained)
    geo = tg.Geometry.from_scene(trained["scene"])
    rng = np.random.default_rng(1)
    for task_id, task in TASKS.items():
        objects = {o: rng.uniform([0.3, -0.2, -0.35], [0.5, 0.2, -0.3], (4, 3))
                   for o in task.objects}
        targets = tg.build_targets(task_id, objects, geo, np.zeros(5), 0.3, 0.3, [0, 1, 0],
                                   0.7, np.zeros(3))
        ctx = np.zeros((4, 6))
        for j, o in enumerate(task.objects):
            ctx[:, 3 * j: 3 * j + 3] = objects[o]
        for sub in task.subtasks:
            if sub.id not in planner.subtasks:
                continue
            i = planner.subtasks.index(sub.id)
            if sub.target != "rest":
                own = planner.target(torch.full((4,), i), torch.as_tensor(ctx)).numpy()
                np.testing.assert_allclose(own, targets[sub.id].wrist, atol=1e-12)
            fixed = tg.fixed_orientation(sub.id)
            assert bool(planner.palm_fix[i]) == (fixed is not None), sub.id
            if fixed is not None:
                assert targets[sub.id].axis == fixed[0]
                assert bool(planner.palm_axis[i]) == (fixed[0] == "thumb")
                np.testing.assert_allclose(planner.palm_dir[i].numpy(),
                                           targets[sub.id].direction[0])


def test_a_given_target_replaces_the_planners_own(trained):
    planner = _planner(trained)
    idx, ctx, arms, q0 = _requests(planner, trained, "1-1", (0.34, 0.32))
    i = int(idx[0])
    moved = planner.target(idx, ctx) + torch.tensor([0.01, -0.02, 0.0], dtype=torch.float64)
    q = planner.plan_subtask(i, ctx, arms, q0, target=moved)
    end = wrist_position(q[:, int(planner.n_valid[i]) - 1].detach().numpy(), 0.34, 0.32)
    assert np.max(np.linalg.norm(end - moved.numpy(), axis=1)) < 1e-3


@pytest.mark.parametrize("subtask", ["3-1", "2-1", "3-3"])
def test_context_entries_a_subtask_does_not_use_change_nothing(trained, subtask):
    """A network sees only its `Subtask.inputs`; the rest of the task context is ignored."""
    planner = _planner(trained, loops=0)
    idx, ctx, _, _ = _requests(planner, trained, subtask)
    task = TASKS[SUBTASKS[subtask].task]
    unused = [k for k, c in enumerate(task.context_columns())
              if c not in SUBTASKS[subtask].input_columns()]
    assert unused  # the case is a real one: the task has an object this subtask ignores
    moved = ctx.clone()
    moved[:, unused] += 0.05
    with torch.no_grad():
        g0, w0 = planner.networks(idx, ctx)
        g1, w1 = planner.networks(idx, moved)
        used = [k for k in range(6) if k not in unused][:1]
        shifted = ctx.clone()
        shifted[:, used] += 0.05
        g2, _ = planner.networks(idx, shifted)
    assert torch.equal(g0, g1) and torch.equal(w0, w1)
    assert (g2 - g0).abs().max() > 1e-6  # while its own inputs do move it


@pytest.mark.parametrize("mode", ["output", "input"])
def test_shared_subtask_path_equals_the_per_row_gather(trained, mode):
    planner = _planner(trained, mode=mode)
    for subtask in ("1-1", "2-2", "3-3"):
        idx, ctx, arms, _ = _requests(planner, trained, subtask, (0.36, 0.32))
        i = planner.subtasks.index(subtask)
        with torch.no_grad():
            gathered = planner.adapted(idx, ctx, arms)
            shared = planner.adapted(idx, ctx, arms, subtask=i)
            other = planner.networks(idx, ctx, subtask=(i + 1) % len(planner.subtasks))
        for a, b in zip(gathered, shared, strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
        # the argument selects the weights: another subtask's networks give other goals
        assert not torch.allclose(other[0], planner.networks(idx, ctx)[0])


def test_start_velocity_and_float32_maps(trained):
    """qd_start enters as the DMP's initial velocity (q[0] = q_start, qd[0] = qd_start exactly);
    float32 maps stay within 1e-6 rad and 1e-5 rad/s of the float64 planner."""
    planner = _planner(trained)
    idx, ctx, arms, q0 = _requests(planner, trained, "1-2")
    qd0 = torch.tensor([[0.4, -0.2, 0.1, -0.6, 0.3]], dtype=F64).expand_as(q0).contiguous()
    with torch.no_grad():
        q, qd, n_valid = planner(idx, ctx, arms, q0, qd0)
        q_rest, _, _ = planner(idx, ctx, arms, q0)
    assert torch.equal(q[:, 0], q0) and torch.allclose(qd[:, 0], qd0, atol=1e-12)
    assert (q - q_rest)[:, 1:20].abs().max() > 1e-3
    planner32 = build_planner(trained["basis"], trained["networks"], trained["scene"],
                              rate_hz=200.0, maps_dtype=torch.float32)
    assert planner32.maps.dtype == torch.float32
    assert planner32.maps.numel() < planner.n_samples * 2 * len(planner.subtasks) * 5 * (
        planner.maps.shape[1])  # no padding stored past any subtask's end
    with torch.no_grad():
        q32, qd32, _ = planner32(idx, ctx, arms, q0, qd0)
    n = int(n_valid[0])
    assert (q32 - q)[:, :n].abs().max() <= 1e-6
    assert (qd32 - qd)[:, :n].abs().max() <= 1e-5


def test_the_settle_tail_brings_every_plan_to_rest_and_keeps_the_phase(trained):
    """With `settle_fraction` the plan goes on for that share of τ with the forcing off: it
    ends at rest (|q̇| ≤ 0.01 rad/s, the executability threshold) where the plan cut at t = τ
    may still move, and its first round(τ·rate) + 1 samples are the untailed plan's."""
    short = _planner(trained)
    tailed = build_planner(trained["basis"], trained["networks"], trained["scene"],
                           rate_hz=200.0, settle_fraction=0.3)
    assert torch.all(tailed.n_valid > short.n_valid)
    for subtask in short.subtasks:
        idx, ctx, arms, q0 = _requests(short, trained, subtask)
        with torch.no_grad():
            q_s, _, n_s = short(idx, ctx, arms, q0)
            q_t, qd_t, n_t = tailed(idx, ctx, arms, q0)
        n0, n1 = int(n_s[0]), int(n_t[0])
        torch.testing.assert_close(q_t[:, :n0], q_s[:, :n0], rtol=0, atol=1e-12)
        assert float(qd_t[:, n1 - 1].abs().max()) <= 0.01, subtask
        assert torch.all(qd_t[:, n1:] == 0)
