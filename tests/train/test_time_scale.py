"""`time_scale.interior_positions`: the calibration positions between the training ones."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.spatial import Delaunay

from pipeline.core.tasks import OBJECT_COLUMNS, TASKS
from pipeline.train.time_scale import interior_positions


def _training(rng: np.random.Generator, n: int = 12) -> pd.DataFrame:
    rows = []
    for task_id, task in TASKS.items():
        for k in range(n):
            row = {"task": task_id, "position_index": k, **dict.fromkeys(OBJECT_COLUMNS, np.nan)}
            row.update(dict(zip(task.context_columns(), rng.uniform(-0.4, 0.4,
                                                                     task.context_size),
                                strict=True)))
            rows.append(row)
    return pd.DataFrame(rows)


def test_interior_positions_lie_in_each_task_hull_and_keep_its_objects() -> None:
    train = _training(np.random.default_rng(1))
    inner = interior_positions(train, OBJECT_COLUMNS, 50, seed=7)
    assert list(inner.columns) == ["task", "position_index", *OBJECT_COLUMNS]
    for task_id, task in TASKS.items():
        mine = inner[inner["task"] == task_id]
        own = train[train["task"] == task_id]
        assert len(mine) == 50
        assert mine["position_index"].min() > own["position_index"].max()  # no index reused
        cols = task.context_columns()
        others = [c for c in OBJECT_COLUMNS if c not in cols]
        assert mine[others].isna().all().all() and mine[cols].notna().all().all()
        # Inside the hull of the task's training contexts (a Delaunay simplex holds each).
        hull = Delaunay(own[cols].to_numpy(float))
        assert (hull.find_simplex(mine[cols].to_numpy(float), tol=1e-12) >= 0).all()
    again = interior_positions(train, OBJECT_COLUMNS, 50, seed=7)
    pd.testing.assert_frame_equal(inner, again)  # the same seed, the same positions
    assert interior_positions(train, OBJECT_COLUMNS, 0, seed=7).empty
