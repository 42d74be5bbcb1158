"""Parity of the frozen artifact on chained requests (`freeze.chained_parity`): the compiled AOTI
package on every request and the `.pt2` on a sample, in fresh processes without this project."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from pipeline.core.tasks import SUBTASK_IDS, TASKS
from pipeline.export import freeze
from pipeline.planner import artifact, envelope
from tests.helpers.artifact import (
    REST,
    StandInPlanner,
    build_small_artifact,
    safe_planner,
    training_contexts,
)
from tests.helpers.controller import BUILD

pytestmark = pytest.mark.xdist_group("export")
ARMS = np.array([[0.31, 0.30], [0.33, 0.32], [0.37, 0.36]])


@pytest.fixture(scope="module")
def artifact_dir() -> Path:
    # The controller tests' artifact (AOTI package included; built once, cached).
    return build_small_artifact(BUILD / "test-artifact")


@pytest.fixture(scope="module")
def safe() -> envelope.SafePlanner:
    return safe_planner()


def _batches(chunk: int) -> tuple[list[freeze.ChainedBatch], int]:
    """Every task: its subtasks' training contexts x ARMS, chained from REST; every third
    position moved out of the workspace, so refused and accepted rows share each batch."""
    batches, n_rows = [], 0
    ctxs = training_contexts()
    for task in TASKS.values():
        ids = [SUBTASK_IDS.index(s.id) for s in task.subtasks]
        ctx = np.pad(ctxs[ids[0]][:7], ((0, 0), (0, 6 - ctxs[ids[0]].shape[1])))
        ctx[::3, 0] += 0.5
        batches += freeze.chained_batches(ids, ctx, ARMS, np.tile(REST, (len(ARMS), 1)), chunk)
        n_rows += len(ctx) * len(ARMS) * len(ids)
    return batches, n_rows


def test_chained_reference_builds_the_requests_of_chained_requests(safe) -> None:
    ctxs = training_contexts()
    task = TASKS["drink"]
    ids = [SUBTASK_IDS.index(s.id) for s in task.subtasks]
    ctx = np.pad(ctxs[ids[0]][:9], ((0, 0), (0, 6 - ctxs[ids[0]].shape[1])))
    ctx[0, 0] += 1.0  # one position far outside the workspace: refused, its chain goes on
    rest = np.tile(REST, (len(ARMS), 1))
    expected = freeze.chained_requests(safe.planner, ids, ctx, ARMS, rest, chunk=10)
    got: list[list[torch.Tensor]] = [[], [], [], [], []]
    refused = 0
    with torch.no_grad():
        for batch in freeze.chained_batches(ids, ctx, ARMS, rest, chunk=10):
            for request, ref in freeze.chained_reference(safe, batch):
                for k in range(5):
                    got[k].append(request[k])
                refused += int((ref[3] != 0).sum())
                assert torch.equal(ref[0][ref[3] == 0], safe(*request)[0][ref[3] == 0])
    assert refused >= len(ids) * len(ARMS)  # the far position, every arm, every subtask
    for k in range(5):  # index, context, arm_lengths, q_start, qd_start (0: chained at rest)
        torch.testing.assert_close(torch.cat(got[k]), expected[k], rtol=0, atol=1e-12)


def test_aoti_on_every_request_pt2_on_a_sample(artifact_dir: Path, safe) -> None:
    batches, n_rows = _batches(chunk=8)
    checked = freeze.chained_parity(
        safe, batches, artifact_dir / artifact.PT2_FILE, artifact_dir / artifact.AOTI_FILE,
        jobs=2, pt2_sample_every=3)
    r, pt2 = checked.result, checked.pt2
    assert checked.artifact == artifact.AOTI_FILE and pt2 is not None
    assert r.n_rows == n_rows
    assert 0 < pt2.n_rows < n_rows
    # The refused rows are the moved positions' (every arm, every subtask), in the compiled
    # package as in the reference: a status read from a buffer the next call reused would not be.
    assert r.refusals == {"object_outside_workspace": r.n_refused} and r.n_refused >= n_rows // 4
    for res in (r, pt2):
        assert res.n_valid_mismatch == 0
        assert res.max_abs_q_rad <= 1e-6 and res.max_abs_qd_rad_s <= 1e-6
        assert res.project_importable_in_child is False


def test_pt2_alone_answers_every_request(artifact_dir: Path, safe) -> None:
    batches, n_rows = _batches(chunk=16)
    checked = freeze.chained_parity(safe, batches, artifact_dir / artifact.PT2_FILE, jobs=1)
    assert checked.artifact == artifact.PT2_FILE and checked.pt2 is None
    assert checked.result.n_rows == n_rows and checked.result.max_abs_q_rad == 0.0


def test_chained_parity_detects_a_different_planner(artifact_dir: Path) -> None:
    other = safe_planner(StandInPlanner(seed=7))
    batches, _ = _batches(chunk=8)
    checked = freeze.chained_parity(
        other, batches[:2], artifact_dir / artifact.PT2_FILE, artifact_dir / artifact.AOTI_FILE,
        jobs=1, pt2_sample_every=1)
    assert checked.result.max_abs_q_rad > 1e-6
    assert checked.pt2 is not None and checked.pt2.max_abs_q_rad > 1e-6


def test_maps_parity_in_the_parity_pass_is_maps_parity_on_the_chained_requests(
    artifact_dir: Path, safe
) -> None:
    """The export stage folds `maps_parity` (the artifact's planner against the float64 one) into
    the parity pass: the same figures as `maps_parity` on all the chained requests at once."""
    other = safe_planner(StandInPlanner(seed=7))  # differs: the figures are not all zero
    batches, n_rows = _batches(chunk=8)
    checked = freeze.chained_parity(
        safe, batches, artifact_dir / artifact.PT2_FILE, jobs=2, float64=other)
    assert checked.maps is not None
    parts = []
    ctxs = training_contexts()
    for task in TASKS.values():
        ids = [SUBTASK_IDS.index(s.id) for s in task.subtasks]
        ctx = np.pad(ctxs[ids[0]][:7], ((0, 0), (0, 6 - ctxs[ids[0]].shape[1])))
        ctx[::3, 0] += 0.5
        parts.append(freeze.chained_requests(safe.planner, ids, ctx, ARMS,
                                             np.tile(REST, (len(ARMS), 1)), chunk=8))
    requests = tuple(torch.cat([p[k] for p in parts]) for k in range(5))
    assert len(requests[0]) == n_rows
    expected = freeze.maps_parity(safe, other, requests, chunk=8)
    got = checked.maps.as_dict()
    assert got["n_compared"] == expected["n_compared"]
    assert got["n_status_differ"] == expected["n_status_differ"]
    assert got["max_abs_q_rad"] == pytest.approx(expected["max_abs_q_rad"], rel=0, abs=1e-12)
    assert got["max_abs_qd_rad_s"] == pytest.approx(expected["max_abs_qd_rad_s"], rel=0,
                                                    abs=1e-12)
    same = freeze.chained_parity(safe, batches[:2], artifact_dir / artifact.PT2_FILE,
                                 float64=safe)
    assert same.maps is not None and same.maps.max_abs_q_rad == 0.0 and same.maps.n_compared > 0
