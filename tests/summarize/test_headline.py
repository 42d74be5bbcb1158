"""Headline figures: values read by dotted key, compared with absolute or relative targets."""

from __future__ import annotations

import pytest

from pipeline.summarize.errors import SummaryInputError
from pipeline.summarize.headline import flat, headline, lookup
from pipeline.summarize.params import Figure, SummaryParams

METRICS = {"train.json": {"summary": {"err_p95": 1.40, "floor_p95": 1.07, "ok": True}},
           "evaluation.json": {"ca": {"dmp": 100.0}, "bad": float("nan")}}


def fig(**kw) -> Figure:
    return Figure(**{"name": "x", "file": "train.json", "key": "summary.err_p95", "op": "<=",
                     "target": 2.0, **kw})


def test_lookup_follows_the_dotted_path() -> None:
    assert lookup(METRICS, "evaluation.json", "ca.dmp") == 100.0
    assert lookup(METRICS, "train.json", "summary.ok") == 1.0


@pytest.mark.parametrize(("file", "key", "message"), [
    ("nope.json", "a", "nope.json: missing"),
    ("train.json", "summary.absent", "no key 'summary.absent'"),
    ("evaluation.json", "bad", "not a finite number"),
    ("evaluation.json", "ca", "not a finite number"),
])
def test_lookup_names_what_is_missing(file: str, key: str, message: str) -> None:
    with pytest.raises(SummaryInputError, match=message):
        lookup(METRICS, file, key)


def test_relative_target_scales_with_the_runs_own_floor() -> None:
    s = headline(METRICS, [fig(name="rel", target=1.25, relative_to="summary.floor_p95"),
                           fig(name="abs", target=1.5)])
    assert s["figures"]["rel"]["target"] == pytest.approx(1.3375)
    assert not s["figures"]["rel"]["passed"] and s["figures"]["abs"]["passed"]
    assert s["failed"] == ["rel"] and s["n_passed"] == 1
    assert flat(s) == {"rel": 1.40, "abs": 1.40}


def test_params_refuse_duplicate_and_malformed_names() -> None:
    with pytest.raises(ValueError, match="duplicate"):
        SummaryParams(figures=[fig(), fig()])
    with pytest.raises(ValueError, match="must match"):
        fig(name="Bad Name")


def test_truth_scored_figures_are_not_measured_without_ground_truth() -> None:
    figures = [fig(name="truth", key="summary.absent", needs_truth=True), fig(name="abs")]
    s = headline(METRICS, figures, ground_truth=False)
    assert s["not_measured"] == ["truth"] and s["figures"]["truth"]["passed"] is None
    assert s["n_figures"] == 1 and s["n_passed"] == 1 and s["failed"] == []
    assert flat(s) == {"abs": 1.40}
    with pytest.raises(SummaryInputError, match=r"no key 'summary\.absent'"):
        headline(METRICS, figures, ground_truth=True)  # with truth a missing key is an error


def test_reference_figures_are_reported_but_never_counted() -> None:
    """Another method's figure stands beside ours with its pass/fail; it cannot raise our
    count (a passing reference) or hide in our failures (a failing one)."""
    figures = [fig(name="ours", target=1.0), fig(name="ref_pass", target=2.0, reference=True),
               fig(name="ref_fail", target=1.0, reference=True)]
    s = headline(METRICS, figures)
    assert s["n_figures"] == 1 and s["n_passed"] == 0 and s["failed"] == ["ours"]
    assert s["references"] == ["ref_pass", "ref_fail"]
    assert s["figures"]["ref_pass"]["passed"] and not s["figures"]["ref_fail"]["passed"]
    assert s["figures"]["ref_pass"]["reference"] and not s["figures"]["ours"]["reference"]
    assert set(flat(s)) == {"ours", "ref_pass", "ref_fail"}


def test_uncounted_figures_are_reported_beside_the_headline_but_never_judged() -> None:
    """Issue 29: the goal error against its floor stays in summary.json with its target and
    pass/fail, while the headline judges the networks against the same-run reference."""
    figures = [fig(name="ours", target=2.0), fig(name="vs_floor", target=1.0, counted=False),
               fig(name="vs_floor_ok", target=2.0, counted=False)]
    s = headline(METRICS, figures)
    assert s["n_figures"] == 1 and s["n_passed"] == 1 and s["failed"] == []
    assert s["reported"] == ["vs_floor", "vs_floor_ok"] and s["references"] == []
    assert s["figures"]["vs_floor"]["passed"] is False
    assert s["figures"]["vs_floor"]["counted"] is False
    assert "counted" not in s["figures"]["ours"]
    assert set(flat(s)) == {"ours", "vs_floor", "vs_floor_ok"}


def test_the_committed_headline_judges_the_networks_against_the_reference_learner() -> None:
    """params.yaml: the goal-error headline is relative to the GP reference's error on the same
    test part (ratio <= 1); the floor ratio is reported, not counted."""
    import yaml

    from tests.helpers.repo import ROOT

    figures = {f["name"]: f for f in yaml.safe_load((ROOT / "params.yaml").read_text())
               ["summary"]["figures"]}
    for q in ("median", "p95"):
        head = figures[f"train_goal_error_deg_{q}"]
        assert head["relative_to"] == f"summary.goal_gp_error_vs_position_mean_deg_{q}"
        assert head["target"] == 1.0 and head.get("counted", True)
        floor = figures[f"train_goal_error_vs_floor_{q}"]
        assert floor["relative_to"] == f"summary.goal_vs_position_mean_floor_deg_{q}"
        assert floor["counted"] is False
