"""Synthetic interim datasets for the segment/fit tests (until the real pipeline output exists).

Minimum-jerk joint motions (with a C2 bump so joints are not all the same shape), pauses between
subtasks, 1.2 s still at both ends, encoder-level noise and quantisation on the NESM joints and
a smoother, noisier wPS, on the ingest grid (100 Hz). The truth boundaries are the motions'
t_start / t_end, the convention of `pipeline.simulate`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.core.kinematics import JOINTS
from pipeline.core.tasks import TASKS

QUANTUM = 2 * np.pi / 2**14


def min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def bump(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return 64 * s**3 * (1 - s) ** 3


def synth_trial(rng: np.random.Generator, task: str, position: np.ndarray, rate_hz: float = 100.0
                ) -> tuple[np.ndarray, np.ndarray, list[tuple[str, float, float]], np.ndarray]:
    """One trial: t (T,), noisy q (T, 5), truth [(subtask, t_start, t_end)], clean q (T, 5)."""
    subs = [s.id for s in TASKS[task].subtasks]
    rest = np.array([-0.1, -0.1, 0.0, 0.3, -1.2])
    via = [rest + rng.normal(0, 0.01, 5)]
    for k in range(len(subs) - 1):
        via.append(rest + position * (1 + 0.3 * k) * np.array([1, 1.5, -0.5, 1.2, 0.8])
                   + rng.normal(0, 0.02, 5))
    via.append(rest + rng.normal(0, 0.01, 5))
    t0 = 1.2
    moves = []
    for k, sub in enumerate(subs):
        d = float(rng.uniform(0.9, 1.4))
        curve = rng.normal(0, 0.05, 5)
        moves.append((sub, t0, d, via[k], via[k + 1], curve))
        t0 += d + 0.3 * rng.lognormal(0, 0.15)
    t = np.arange(0.0, t0 + 1.2, 1.0 / rate_hz)
    q = np.tile(via[0], (len(t), 1))
    for _, a, d, qa, qb, curve in moves:
        m = t >= a
        s = (t[m] - a) / d
        q[m] = qa + (qb - qa) * min_jerk(s)[:, None] + curve * bump(s)[:, None]
    noisy = q + rng.normal(0, 1e-4, q.shape)
    noisy[:, :4] = np.round(noisy[:, :4] / QUANTUM) * QUANTUM
    noisy[:, 4] += rng.normal(0, 5e-4, len(t))
    return t, noisy, [(sub, a, a + d) for sub, a, d, *_ in moves], q


def write_interim(root: Path, seed: int = 0, positions: int = 2, repetitions: int = 2,
                  tasks: tuple[str, ...] = ("drink", "pour", "shap"), events: bool = True
                  ) -> tuple[Path, Path]:
    """Write `root/interim` and `root/raw/truth/boundaries.parquet`; return both paths."""
    rng = np.random.default_rng(seed)
    interim, raw = root / "interim", root / "raw"
    (interim / "meta").mkdir(parents=True)
    (interim / "data").mkdir()
    (raw / "truth").mkdir(parents=True)
    eps, evs, truth = [], [], []
    for task in tasks:
        for pos in range(positions):
            scale = np.array([0.5, 1, 0.5, 1, 1])
            position = rng.uniform(-0.4, 0.4, 5) * scale - [0.1, 0.3, 0, -0.3, 0]
            for rep in range(1, repetitions + 1):
                tid = f"{task}-p{pos:02d}-r{rep}"
                t, q, bounds, _ = synth_trial(rng, task, position)
                df = pd.DataFrame({"t": t, **{j: q[:, i] for i, j in enumerate(JOINTS)}})
                for i, j in enumerate(JOINTS):
                    df[f"{j}_vel"] = np.gradient(q[:, i], t)
                df["wPS_raw"] = df["wPS"]
                df["wPS_filt"] = df["wPS"]
                df["gap"] = False
                df.to_parquet(interim / "data" / f"{tid}.parquet", index=False)
                eps.append({"trial_id": tid, "task": task, "position_index": pos,
                            "repetition": rep, "n_samples": len(t), "duration_s": t[-1]})
                for sub, a, b in bounds:
                    truth.append({"trial_id": tid, "subtask": sub, "t_start": a, "t_end": b})
                    if events:
                        evs.append({"trial_id": tid, "t": a - rng.uniform(0.02, 0.15),
                                    "event": f"start:{sub}"})
                        evs.append({"trial_id": tid, "t": b + rng.uniform(0.02, 0.15),
                                    "event": f"end:{sub}"})
    pd.DataFrame(eps).to_parquet(interim / "meta" / "episodes.parquet", index=False)
    pd.DataFrame(evs, columns=["trial_id", "t", "event"]).to_parquet(
        interim / "meta" / "events.parquet", index=False)
    pd.DataFrame(truth).to_parquet(raw / "truth" / "boundaries.parquet", index=False)
    return interim, raw


