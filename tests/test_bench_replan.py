"""The replan benchmark's accounting (`benchmarks/bench_replan.py`) on the stand-in planner: the
replans start at accepted plans' states, every refusal is counted once per reason, and the swap
step is the velocity gap at the swap tick."""

from __future__ import annotations

import numpy as np
import torch

from benchmarks import bench_replan
from pipeline.planner.envelope import decode_status
from tests.helpers.artifact import good_inputs, safe_planner


def test_replans_start_at_accepted_states_and_are_scored_by_the_envelope():
    safe = safe_planner()
    requests = good_inputs(22)
    with torch.no_grad():
        ref = safe(*requests)
    q, qd, status = ref.q, ref.qd, ref.status
    assert bool((status == 0).all())
    replans, old = bench_replan._replan_states(safe, requests, np.random.default_rng(0))
    rows = torch.arange(len(old["k"]))
    assert len(rows) == len(requests[0])  # fewer accepted plans than N_REPLANS: all of them
    assert torch.all(old["k"] >= 1)
    # Each replan starts at (q[k], qd[k]) of one accepted plan, with its context and arm.
    for b in range(len(rows)):
        match = [r for r in range(len(q)) if torch.equal(requests[1][r], replans[1][b])
                 and torch.equal(q[r, old["k"][b]], replans[3][b])]
        assert match and torch.equal(qd[match[0], old["k"][b]], replans[4][b])

    # A start velocity far over the limits is refused: counted once per reason it names.
    bad = list(replans)
    bad[4] = replans[4].clone()
    bad[4][::2] = 50.0
    scored, ok, steps = bench_replan._score(safe, tuple(bad), old)
    with torch.no_grad():
        status = safe(*bad).status
    assert scored["refused"] == int((status != 0).sum()) == len(rows[::2])
    expected: dict[str, int] = {}
    for code in status[status != 0].tolist():
        for reason in decode_status(code).reasons:
            expected[reason] = expected.get(reason, 0) + 1
    assert scored["refused_by_reason"] == expected and "velocity_over_limit" in expected
    assert torch.equal(ok, status == 0)
    with torch.no_grad():
        qd_new = safe(*bad).qd
    m = bench_replan.SWAP_TICKS[0]
    gap = (qd_new[:, m] - old["qd"][rows, old["k"] + m]).abs().amax(-1)
    torch.testing.assert_close(steps[:, 0], gap, rtol=0, atol=0, equal_nan=True)
