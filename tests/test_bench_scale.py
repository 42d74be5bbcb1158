"""The scale benchmark's accounting: targets against the mean of the 1x runs, completeness."""

from __future__ import annotations

from benchmarks import bench_scale as bs


def _row(factor: int, stage: str, wall: float, peak: float, label: str | None = None) -> dict:
    return {"factor": factor, "label": label or f"{factor}x", "stage": stage,
            "trials": bs.BASE_TRIALS * factor, "wall_s": wall, "peak_rss_mib": peak,
            "load_avg_1min_before": 0.5}


def test_targets_are_judged_against_the_mean_of_the_two_1x_runs(tmp_path):
    rows = [_row(1, "fit", 10.0, 1000.0), _row(1, "fit", 20.0, 1200.0, "1x-again"),
            _row(16, "fit", 15 * 16 * 1.2, 2199.0), _row(4, "fit", 4 * 15 * 1.21, 2201.0)]
    summary = bs.summarise(rows)
    fit = summary["stages"]["fit"]
    assert fit["1x"]["wall_s"] == 15.0 and fit["1x"]["peak_rss_mib"] == 1100.0
    assert fit["16x"]["time_pass"] and fit["16x"]["memory_pass"]  # on the limits: pass
    assert not fit["4x"]["time_pass"] and not fit["4x"]["memory_pass"]  # just over: fail
    assert fit["16x"]["time_ratio_to_linear"] == 1.2
    assert not summary["complete"] and "16x train" in summary["not_run"]
    bs.plot(summary, tmp_path / "scale.png")
    assert (tmp_path / "scale.png").stat().st_size > 0


def test_complete_only_when_every_size_and_stage_ran():
    rows = [_row(k, st, 1.0 * k, 100.0) for k in bs.SIZES for st in bs.STAGES]
    summary = bs.summarise(rows)
    assert summary["complete"] and summary["not_run"] == []
    assert "load before each stage 0.5-0.5" in summary["machine_note"]
