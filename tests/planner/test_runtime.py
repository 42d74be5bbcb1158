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
from pipeline.planner.adaptation import wrist_position_jacobian
from pipeline.planner.build import TIME_SCALE_KEY, build_planner, planner_input_slots, scaled_taus
from pipeline.planner.errors import PlannerError
from pipeline.planner.executability import finite_differences
from pipeline.planner.scene import scene_points, target_map
from pipeline.train import networks as nn
from pipeline.train.time_scale import calibrate_time_scale
from tests.helpers.train_data import SCENE, write_dataset

# The module's fixtures are costly: one worker builds them once (not one per worker).
pytestmark = pytest.mark.xdist_group("planner-runtime")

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


@pytest.mark.parametrize("mode", ["output", "swivel"])
@pytest.mark.parametrize("arm", [(0.30, 0.30), (0.38, 0.38), (0.30, 0.38), (0.38, 0.30)])
def test_output_adaptation_reaches_the_target_for_other_arms(trained, arm, mode):
    planner = _planner(trained, mode=mode)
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

    from pipeline.planner.adaptation import _solve_spd3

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


@pytest.mark.parametrize("mode", ["output", "input", "swivel"])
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


@pytest.mark.parametrize("subtask", ["1-1", "2-3", "3-3"])
def test_one_subtask_batches_plan_as_mixed_batches(trained, subtask):
    """A batch of one subtask reads its maps once and multiplies them by BLAS (`_one_subtask`);
    a batch with one row of another subtask gathers per row and sums row by row. The shared
    rows must be the same plans: the same n_valid, positions and velocities to the rounding of
    the two summation orders (1e-12), held samples bit for bit their own last one."""
    planner = _planner(trained)
    idx, ctx, arms, q0 = _requests(planner, trained, subtask)
    qd0 = torch.linspace(-0.2, 0.2, 5, dtype=F64).expand_as(q0).clone()
    other = (planner.subtasks.index(subtask) + 1) % len(planner.subtasks)
    mixed_idx = torch.cat([idx, torch.tensor([other])])
    ctx1, arms1, q01, qd01 = (torch.cat([t, t[:1]]) for t in (ctx, arms, q0, qd0))
    with torch.no_grad():
        one = planner(idx, ctx, arms, q0, qd0)
        mixed = planner(mixed_idx, ctx1, arms1, q01, qd01)
    n = len(idx)
    assert torch.equal(one[2], mixed[2][:n])
    for a, b in zip(one[:2], mixed[:2], strict=True):
        torch.testing.assert_close(a, b[:n], rtol=0, atol=1e-12)
    k = int(one[2][0])
    assert torch.equal(one[0][:, k:], one[0][:, k - 1: k].expand_as(one[0][:, k:]))
    assert not torch.allclose(mixed[0][n, : int(mixed[2][n])], one[0][0, : int(mixed[2][n])])


def _limited_planner(trained, **kw):
    from pipeline.cli import load_all_params

    limits = load_all_params().limits.mechanical_deg.as_array_rad()
    rest = np.deg2rad([-35.0, -9.5, -17.5, 85.0, -53.5])
    return build_planner(trained["basis"], trained["networks"], trained["scene"], rate_hz=50.0,
                         limits_rad=limits, rest_rad=rest, **kw), limits, rest


def test_rest_subtasks_end_at_the_given_rest_posture_for_every_arm(trained):
    planner, limits, rest = _limited_planner(trained)
    for subtask in [s for s in ("1-4", "2-4", "3-3") if s in planner.subtasks]:
        for arm in ((0.38, 0.38), (0.30, 0.30), (0.30, 0.38)):
            idx, ctx, arms, q0 = _requests(planner, trained, subtask, arm)
            with torch.no_grad():
                goals, _, ok = planner.adapted_status(idx, ctx, arms)
                q, _, n = planner(idx, ctx, arms, q0)
            np.testing.assert_array_equal(goals.numpy(), np.tile(rest, (len(goals), 1)))
            assert bool(ok.all())  # a joint target: reachable whatever the wrist point
            end = q[torch.arange(len(q)), n - 1].numpy()
            assert np.abs(end - rest).max() < np.deg2rad(1.0)  # the DMP has converged by τ
    with pytest.raises(PlannerError, match="outside"):
        build_planner(trained["basis"], trained["networks"], trained["scene"], rate_hz=50.0,
                      limits_rad=limits, rest_rad=rest + np.array([0.0, 1.0, 0, 0, 0]))


def test_plan_with_status_flags_unreachable_rows_and_forward_agrees(trained):
    planner, limits, _ = _limited_planner(trained)
    idx, ctx, arms, q0 = _requests(planner, trained, "1-1", (0.33, 0.30))
    far = ctx.clone()
    far[:3, 0] += 0.6  # the glass 60 cm farther: beyond d3 + d5 for these rows
    with torch.no_grad():
        q, qd, n, ok = planner.plan_with_status(idx, far, arms, q0)
        q2, qd2, n2 = planner(idx, far, arms, q0)
        goals, _, ok2 = planner.adapted_status(idx, far, arms)
    assert torch.equal(q, q2) and torch.equal(qd, qd2) and torch.equal(n, n2)
    assert torch.equal(ok, ok2)
    assert not bool(ok[:3].any()) and bool(ok[3:].all())
    # refused rows are still inside the ranges (the envelope refuses them by the flag)
    from pipeline.core.kinematics import within_limits

    assert within_limits(goals.numpy(), limits).all()
    reach = planner.reach_error(goals, planner.target(idx, far), arms).norm(dim=1)
    assert bool((reach[:3] > planner.reach_tolerance_m).all())
    assert bool((reach[3:] < 1e-6).all())


@pytest.mark.parametrize("subtask", ["1-1", "1-3", "2-2", "3-2"])
def test_range_guard_keeps_every_sample_inside_and_changes_nothing_that_was(trained, subtask):
    from pipeline.core.kinematics import within_limits

    guarded, limits, rest = _limited_planner(trained)
    free, _, _ = _limited_planner(trained, range_guard=False)
    rng = np.random.default_rng(0)
    left = 0
    for arm in ((0.38, 0.38), (0.30, 0.30), (0.36, 0.31)):
        idx, ctx, arms, _ = _requests(guarded, trained, subtask, arm)
        # starts scattered around the rest posture, inside the ranges
        q0 = np.clip(rest + rng.normal(0.0, 0.3, (len(idx), 5)), limits[:, 0], limits[:, 1])
        q0 = torch.as_tensor(q0)
        with torch.no_grad():
            qg, qdg, _ = guarded(idx, ctx, arms, q0)
            qf, qdf, _ = free(idx, ctx, arms, q0)
            fast = guarded.plan_subtask(guarded.subtasks.index(subtask), ctx, arms, q0)
        assert within_limits(qg.numpy(), limits, tol=1e-12).all()
        torch.testing.assert_close(fast, qg, rtol=0, atol=1e-12)
        inside = torch.as_tensor(within_limits(qf.numpy(), limits, tol=0.0).all(-1))
        torch.testing.assert_close(qg[inside], qf[inside], rtol=0, atol=1e-12)
        torch.testing.assert_close(qdg[inside], qdf[inside], rtol=0, atol=1e-12)
        # the start is kept: only the learnt shape (the forcing term) is shrunk
        torch.testing.assert_close(qg[:, 0], qf[:, 0], rtol=0, atol=1e-12)
        left += int((~inside).sum())
    assert left > 0  # the unguarded plans do leave the ranges: the guard had work to do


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
                              rate_hz=200.0, mode=planner.mode, maps_dtype=torch.float32)
    assert planner32.maps.dtype == torch.float32
    assert planner32.maps.numel() < planner.n_samples * 2 * len(planner.subtasks) * 5 * (
        planner.maps.shape[1])  # no padding stored past any subtask's end
    with torch.no_grad():
        q32, qd32, _ = planner32(idx, ctx, arms, q0, qd0)
    n = int(n_valid[0])
    assert (q32 - q)[:, :n].abs().max() <= 1e-6
    assert (qd32 - qd)[:, :n].abs().max() <= 1e-5


@pytest.mark.parametrize("subtask", ["1-1", "2-2", "3-2"])
def test_range_guard_in_float64_on_float32_maps_and_from_a_moving_start(trained, subtask):
    """The guard works on the joint-major maps in float64 whatever their storage: with float32
    maps and a start velocity every sample stays inside the ranges, q[0] = q_start and
    qd[0] = qd_start still hold, and the plans are within the float32 parity of the float64
    planner's (1e-6 rad, 1e-5 rad/s)."""
    from pipeline.core.kinematics import within_limits

    p64, limits, rest = _limited_planner(trained)
    p32, _, _ = _limited_planner(trained, maps_dtype=torch.float32)
    assert p32.maps.dtype == torch.float32
    rng = np.random.default_rng(1)
    for arm in ((0.38, 0.38), (0.30, 0.30)):
        idx, ctx, arms, _ = _requests(p64, trained, subtask, arm)
        q0 = np.clip(rest + rng.normal(0.0, 0.3, (len(idx), 5)), limits[:, 0] + 0.05,
                     limits[:, 1] - 0.05)
        q0 = torch.as_tensor(q0)
        qd0 = torch.as_tensor(rng.normal(0.0, 0.05, (len(idx), 5)))
        with torch.no_grad():
            q, qd, n = p64(idx, ctx, arms, q0, qd0)
            q32, qd32, _ = p32(idx, ctx, arms, q0, qd0)
            fast = p64.plan_subtask(p64.subtasks.index(subtask), ctx, arms, q0, qd0)
        torch.testing.assert_close(fast, q, rtol=0, atol=1e-12)
        assert torch.equal(q[:, 0], q0) and torch.allclose(qd[:, 0], qd0, atol=1e-12)
        nv = int(n[0])
        assert (q32 - q)[:, :nv].abs().max() <= 1e-6
        assert (qd32 - qd)[:, :nv].abs().max() <= 1e-5
        assert within_limits(q32.numpy(), limits, tol=1e-6).all()
        ok = torch.as_tensor(within_limits(q.numpy(), limits, tol=1e-12).all(-1))
        # a row the guard cannot keep inside has its base (the start velocity's response)
        # already outside; none of these gentle starts does
        assert bool(ok.all())


def test_the_settle_tail_brings_every_plan_to_rest_and_keeps_the_phase(trained):
    """With `settle_fraction` the plan goes on for that share of τ with the forcing off: it
    ends at rest (|q̇| ≤ 0.01 rad/s, the executability threshold) where the plan cut at t = τ
    may still move, and its first round(τ·rate) + 1 samples are the untailed plan's."""
    short = _planner(trained)
    tailed = build_planner(trained["basis"], trained["networks"], trained["scene"],
                           rate_hz=200.0, mode=short.mode, settle_fraction=0.3)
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
        assert torch.equal(q_t[:, n1:], q_t[:, n1 - 1: n1].expand_as(q_t[:, n1:]))  # held exactly


_START_PLANNERS: dict[int, tuple] = {}


def _eq1_and_zero_start(trained):
    """The planners with eq. 1 as printed and with `zero_start_acceleration` (200 Hz, swivel,
    settle tail), built once per trained fixture (building the maps is the slow part)."""
    key = id(trained)
    if key not in _START_PLANNERS:
        kw = dict(rate_hz=200.0, mode="swivel", settle_fraction=0.3)
        _START_PLANNERS[key] = tuple(
            build_planner(trained["basis"], trained["networks"], trained["scene"], **kw,
                          zero_start_acceleration=zero) for zero in (False, True))
    return _START_PLANNERS[key]


def test_zero_start_acceleration_plans_start_without_a_jerk_from_any_start(trained):
    """With `zero_start_acceleration` every subtask's plan from rest starts with zero
    acceleration, from a start that is no demonstrated one (a fixed posture for every
    subtask) and for another arm; eq. 1 as printed jerks there. The first velocity step,
    q̇(dt) − q̇(0) = q̈(0) dt + O(dt²), measures it."""
    free, zero = _eq1_and_zero_start(trained)
    worst_free = worst_zero = 0.0
    for subtask in zero.subtasks:
        idx, ctx, _, q0 = _requests(zero, trained, subtask)
        arms = torch.tensor([(0.30, 0.36)] * len(q0), dtype=F64)
        with torch.no_grad():
            _, qd_f, n_f = free(idx, ctx, arms, q0)
            q_z, qd_z, n_z = zero(idx, ctx, arms, q0)
        assert torch.equal(n_f, n_z)
        torch.testing.assert_close(q_z[:, 0], q0, rtol=0, atol=1e-12)
        assert float(qd_z[:, 0].abs().max()) <= 1e-12
        # Per row and joint: eq. 1's first step is its start acceleration r0; the zero-start
        # plan's is the ramp r0 (1 − e^{−α_q s/2}) one step in, ~ r0 · α_q/2 · Δs/2 (4 % here),
        # plus what both share (the kernels' change over a step).
        acc_z = (qd_z[:, 1] - qd_z[:, 0]).abs() * zero.rate_hz
        acc_f = (qd_f[:, 1] - qd_f[:, 0]).abs() * free.rate_hz
        peak_z = (qd_z[:, 1:] - qd_z[:, :-1]).abs().amax(1) * zero.rate_hz
        assert torch.all(acc_z <= 0.1 * acc_f + 0.05 * peak_z), subtask
        acc_z, acc_f = acc_z.amax(), acc_f.amax()
        # Still a plan to the same goal, at rest.
        last = int(n_z[0]) - 1
        assert float(qd_z[:, last].abs().max()) <= 0.01, subtask
        worst_free, worst_zero = max(worst_free, float(acc_f)), max(worst_zero, float(acc_z))
    assert worst_free > 5 * worst_zero  # the free form does jerk at these starts


def test_a_replan_from_a_moving_state_starts_without_braking(trained):
    """A replan from the state (q[k], qd[k]) of a running plan, k random: with
    `zero_start_acceleration` it starts at that state with zero acceleration, where eq. 1 as
    printed brakes at once (q̈(0) = (α_q β_q (g − q0) − α_q τ q̇0 + f(1)) / τ²). So the step in
    acceleration at the replan is at most the running plan's own acceleration there (plus the
    first step's ramp), which the envelope already accepted, instead of the damping's
    α_q q̇0 / τ on top."""
    free, zero = _eq1_and_zero_start(trained)
    rng = np.random.default_rng(3)
    steps = {"free": [], "zero": []}
    for subtask in zero.subtasks:
        idx, ctx, arms, q0 = _requests(zero, trained, subtask)
        with torch.no_grad():
            q, qd, n = zero(idx, ctx, arms, q0)
        rate = zero.rate_hz
        k = torch.as_tensor(rng.integers(1, int(n[0]) // 2, len(idx)))
        rows = torch.arange(len(idx))
        state_q, state_qd = q[rows, k].clone(), qd[rows, k].clone()
        assert float(state_qd.abs().max()) > 0.05, subtask  # a moving state
        old_acc = (qd[rows, k + 1] - qd[rows, k - 1]) * rate / 2  # the running plan's q̈(k)
        for name, planner in (("free", free), ("zero", zero)):
            with torch.no_grad():
                q2, qd2, _ = planner(idx, ctx, arms, state_q, state_qd)
            torch.testing.assert_close(q2[:, 0], state_q, rtol=0, atol=1e-12)
            torch.testing.assert_close(qd2[:, 0], state_qd, rtol=0, atol=1e-12)
            new_acc = (qd2[:, 1] - qd2[:, 0]) * rate  # its first step's mean q̈
            steps[name].append((new_acc - old_acc).abs())
            if name == "zero":
                jerk = ((qd2[:, 2:] - 2 * qd2[:, 1:-1] + qd2[:, :-2]) * rate**2).abs().amax(1)
                bound = old_acc.abs() + jerk / rate  # q̈(0) = 0, then one step's ramp
                assert torch.all(steps[name][-1] <= bound + 1e-9), subtask
    # Eq. 1's step is unbounded by the running plan (148 vs 34 rad/s² here); its typical step
    # is smaller (median 0.84 vs 1.48 rad/s²: its spring-damper roughly continues the running
    # plan's own), which the zero start gives up for the bound.
    assert float(torch.cat(steps["free"]).max()) > 2 * float(torch.cat(steps["zero"]).max())


# --- time scaling (pipeline.train.time_scale): the same path over c·τ, speeds / c ---------

TS_REST = np.array([-0.2, -0.3, -0.1, 0.8, -0.5])
TS_ARMS = np.array([[0.30, 0.30], [0.36, 0.34]])


def _build_scaled(trained, time_scale=None):
    return build_planner(trained["basis"], trained["networks"], trained["scene"], rate_hz=200.0,
                         mode="swivel", settle_fraction=0.3, zero_start_acceleration=True,
                         time_scale=time_scale)


def _peak_speed(planner, trained, subtask):
    _, ctx, arms, q0 = _requests(planner, trained, subtask)
    i = planner.subtasks.index(subtask)
    with torch.no_grad():
        q = planner.plan_subtask(i, ctx, arms, q0)
    n = int(planner.n_valid[i])
    qd, _ = finite_differences(q[:, :n].numpy(), np.full(len(q), n), 1.0 / planner.rate_hz)
    return q[:, :n], np.abs(qd).max(axis=(0, 1))


def test_the_trained_networks_carry_a_scale_of_at_least_one_per_subtask(trained):
    scale = trained["networks"][TIME_SCALE_KEY]
    assert set(scale) == set(_build_scaled(trained).subtasks)
    assert all(1.0 <= c <= 2.0 for c in scale.values())


def test_a_slower_subtask_is_the_same_path_with_its_speeds_divided(trained):
    """Over 1.5 τ: n_valid grows by 1.5, the plan ends at the same goal, and every joint's
    peak speed is the unscaled one / 1.5 (1 % for the resampled grid); other subtasks unchanged."""
    base = _build_scaled(trained)
    slow = _build_scaled(trained, {"1-2": 1.5})
    i = base.subtasks.index("1-2")
    assert abs(int(slow.n_valid[i]) - 1 - 1.5 * (int(base.n_valid[i]) - 1)) <= 1
    q_b, v_b = _peak_speed(base, trained, "1-2")
    q_s, v_s = _peak_speed(slow, trained, "1-2")
    torch.testing.assert_close(q_s[:, -1], q_b[:, -1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(v_s, v_b / 1.5, rtol=0.01)
    _, v_other = _peak_speed(slow, trained, "1-1")
    np.testing.assert_array_equal(v_other, _peak_speed(base, trained, "1-1")[1])


def test_calibrated_plans_use_at_most_the_margin_of_the_limits(trained):
    """With a speed limit below what the fastest subtasks reach, exactly those over the margin
    are slowed, and their calibration plans then peak at ≤ margin × limit; the others keep
    their demonstrated duration (never sped up); with limits far above, nothing changes."""
    base = _build_scaled(trained)
    positions = trained["eval"]
    _, figures = calibrate_time_scale(base, positions, TS_ARMS, TS_REST, np.full(5, 1e6), None)
    assert all(f["scale"] == 1.0 for f in figures.values())
    speeds = {sub: f["speed_ratio"] * 1e6 for sub, f in figures.items()}  # peak [rad/s]
    limit = float(np.median(list(speeds.values())))
    scale, _ = calibrate_time_scale(base, positions, TS_ARMS, TS_REST, np.full(5, limit), None,
                                    margin=0.9, max_scale=10.0)
    over = {sub for sub, v in speeds.items() if v > 0.9 * limit}
    assert over and over != set(speeds)
    assert {sub for sub, c in scale.items() if c > 1.0} == over
    slow = _build_scaled(trained, scale)
    _, after = calibrate_time_scale(slow, positions, TS_ARMS, TS_REST, np.full(5, limit), None,
                                    margin=0.9)
    for sub, f in after.items():
        assert f["speed_ratio"] <= 0.9 * 1.01, sub
        if sub not in over:
            assert f["speed_ratio"] == pytest.approx(figures[sub]["speed_ratio"] * 1e6 / limit,
                                                     rel=1e-3), sub  # its start moved ~1e-6


def test_bad_scales_and_margins_fail_clearly():
    with pytest.raises(PlannerError, match="time_scale"):
        scaled_taus([1.0], ["1-1"], {"1-1": 0.5})
    with pytest.raises(PlannerError, match="time_scale"):
        scaled_taus([1.0], ["1-1"], {"1-1": float("nan")})
    assert scaled_taus([1.0, 2.0], ["1-1", "1-2"], {"1-2": 1.25}) == [1.0, 2.5]
    with pytest.raises(PlannerError, match="margin"):
        calibrate_time_scale(None, None, TS_ARMS, TS_REST, np.ones(5), None, margin=0.0)


def test_samples_past_the_end_hold_the_last_planned_sample_exactly(trained):
    """Past n_valid a plan holds its last sample bit for bit (q) at zero velocity, one row at a
    time as the exported graph plans, for every subtask, moving starts and the range guard on."""
    planner, limits, rest = _limited_planner(trained)
    rng = np.random.default_rng(8)
    for subtask in planner.subtasks:
        idx, ctx, arms, _ = _requests(planner, trained, subtask, (0.36, 0.30))
        q0 = np.clip(rest + rng.normal(0.0, 0.3, (len(idx), 5)), limits[:, 0] + 0.05,
                     limits[:, 1] - 0.05)
        qd0 = rng.normal(0.0, 0.3, (len(idx), 5))
        for b in range(len(idx)):
            with torch.no_grad():
                q, qd, n = planner(idx[b:b + 1], ctx[b:b + 1], arms[b:b + 1],
                                   torch.as_tensor(q0[b:b + 1]), torch.as_tensor(qd0[b:b + 1]))
            k = int(n[0])
            assert torch.equal(q[0, k:], q[0, k - 1: k].expand_as(q[0, k:])), (subtask, b)
            assert torch.all(qd[0, k:] == 0), (subtask, b)


def test_replans_from_moving_states_are_guarded_for_range_and_speed(trained):
    """A replan starts with the current velocity; where the zero-start term would carry it past a
    range, the start guard brakes it towards eq. 1 (μ < 1), and a moving start's learnt shape is
    kept under the velocity limits (λ). With the guards, every replan whose eq.-1 base stays
    inside stays inside, in position and speed; plans from rest are unchanged bit for bit."""
    vmax = np.deg2rad([180.0, 180.0, 180.0, 240.0, 300.0])
    guarded, limits, rest = _limited_planner(trained, zero_start_acceleration=True,
                                             velocity_rad_s=vmax)
    free, _, _ = _limited_planner(trained, zero_start_acceleration=True, range_guard=False)
    rng = np.random.default_rng(4)
    subtask = "1-1" if "1-1" in guarded.subtasks else guarded.subtasks[0]
    idx, ctx, arms, _ = _requests(guarded, trained, subtask)
    n = len(idx)
    # Starts near the upper end of sIE and eFE moving fast towards it: coasting overshoots.
    q0 = np.tile(rest, (n, 1))
    q0[:, 2] = limits[2, 1] - rng.uniform(0.02, 0.1, n)
    qd0 = np.zeros((n, 5))
    qd0[:, 2] = rng.uniform(0.5, 2.0, n)
    q0, qd0 = torch.as_tensor(q0), torch.as_tensor(qd0)
    with torch.no_grad():
        qg, qdg, nv = guarded(idx, ctx, arms, q0, qd0)
        qf, _, _ = free(idx, ctx, arms, q0, qd0)
        from_rest = (guarded(idx, ctx, arms, q0), free(idx, ctx, arms, q0))
        fast = guarded.plan_subtask(guarded.subtasks.index(subtask), ctx, arms, q0, qd0)
    k = int(nv[0])
    hi = torch.as_tensor(limits[:, 1])
    assert bool((qf[:, :k, 2] > hi[2] + 1e-9).any()), "the unguarded replans must overshoot"
    inside = (qg[:, :k] <= hi + 1e-9).all(-1).all(-1)
    assert int(inside.sum()) >= n // 2  # the eq.-1 brake is enough for most
    assert bool((qdg[inside, :k].abs() <= torch.as_tensor(vmax) + 1e-9).all())
    assert torch.equal(qg[:, 0], q0) and torch.allclose(qdg[:, 0], qd0, atol=1e-12)
    torch.testing.assert_close(fast, qg, rtol=0, atol=1e-12)
    # From rest nothing overshoots, so the guards leave every plan exactly as it was.
    (q_rest, _, _), (q_free, _, _) = from_rest
    inside_rest = ((q_free <= hi + 1e-12) & (q_free >= torch.as_tensor(limits[:, 0]) - 1e-12))
    rows = inside_rest.all(-1).all(-1)
    assert torch.equal(q_rest[rows], q_free[rows])
