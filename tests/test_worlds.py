"""The worlds sweep: the declared worlds, their DVC commands, and the comparison they produce."""

from __future__ import annotations

import json

import pytest
import yaml

from pipeline.cli import validate_all_params
from pipeline.core.errors import ParamsError
from pipeline.worlds import (
    World,
    aggregate,
    check_overrides,
    failed_from_exp_show,
    feasible_success,
    load_worlds,
    markdown,
    queue_command,
    summaries_from_exp_show,
)
from tests.helpers.repo import ROOT


def test_the_declared_worlds_span_the_issue_ranges() -> None:
    worlds = load_worlds(ROOT / "worlds.yaml")
    assert len(worlds) >= 6
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    check_overrides(worlds, params)

    def values(key: str, default: float) -> list[float]:
        return [float(w.set.get(key, default)) for w in worlds]

    upper = values("subject.upper_arm_m", params["subject"]["upper_arm_m"])
    fore = values("subject.forearm_m", params["subject"]["forearm_m"])
    rate = values("sim.nesm.rate_hz", params["sim"]["nesm"]["rate_hz"])
    drift = values("sim.imu.clock_drift_ppm", params["sim"]["imu"]["clock_drift_ppm"])
    noise = values("sim.imu.orientation_noise_deg", params["sim"]["imu"]["orientation_noise_deg"])
    drops = values("sim.timing.drop_rate", params["sim"]["timing"]["drop_rate"])
    pause = values("sim.motor.grasp_pause_s", params["sim"]["motor"]["grasp_pause_s"])
    assert min(upper) <= 0.28 and max(upper) >= 0.36
    assert min(fore) <= 0.25 and max(fore) >= 0.33
    assert min(rate) <= 100 and max(rate) >= 1000
    d0, n0 = params["sim"]["imu"]["clock_drift_ppm"], params["sim"]["imu"]["orientation_noise_deg"]
    assert min(drift) <= 0.5 * d0 and max(drift) >= 3 * d0
    assert min(noise) <= 0.5 * n0 and max(noise) >= 3 * n0
    assert max(drops) >= 0.03
    p0 = params["sim"]["motor"]["grasp_pause_s"]
    assert min(pause) < p0 < max(pause)
    assert len({w.set.get("seed", params["seed"]) for w in worlds}) == len(worlds)


@pytest.mark.parametrize("world", load_worlds(ROOT / "worlds.yaml"), ids=lambda w: w.name)
def test_every_world_is_a_valid_params_file(world: World) -> None:
    """Each world's overrides applied to params.yaml pass the validation every stage runs first
    (a value out of range would refuse the world's first stage, not the sweep)."""
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    for key, value in world.set.items():
        node = params
        *parents, leaf = key.split(".")
        for part in parents:
            node = node[part]
        node[leaf] = value
    validate_all_params(params)


def test_the_issue_31_worlds_are_declared() -> None:
    """A rig with a distant IMU clock on the default ingest settings; the 0.29/0.27 m volunteer
    on the default workspace."""
    worlds = {w.name: w for w in load_worlds(ROOT / "worlds.yaml")}
    clock = worlds["distant-imu-clock"].set
    assert clock["sim.imu.clock_offset_s"] >= 60 and clock["sim.imu.clock_drift_ppm"] >= 300
    assert not any(k.startswith("ingest.") for k in clock)
    small = worlds["small-volunteer-default-workspace"].set
    assert (small["subject.upper_arm_m"], small["subject.forearm_m"]) == (0.29, 0.27)
    assert not any(k.startswith("protocol.") for k in small)


def test_an_override_of_a_missing_key_is_refused() -> None:
    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    with pytest.raises(ParamsError, match=r"typo: sim\.nesm\.rate"):
        check_overrides([World(name="typo", set={"sim.nesm.rate": 5})], params)


def test_unsafe_or_duplicate_world_names_are_refused(tmp_path) -> None:
    bad = tmp_path / "w.yaml"
    bad.write_text(yaml.safe_dump({"worlds": [{"name": "../x"}]}))
    with pytest.raises(ParamsError, match="must match"):
        load_worlds(bad)
    bad.write_text(yaml.safe_dump({"worlds": [{"name": "a"}, {"name": "a"}]}))
    with pytest.raises(ParamsError, match="duplicate"):
        load_worlds(bad)


def test_queue_command_names_the_experiment_and_sets_every_override() -> None:
    w = World(name="tall", set={"subject.upper_arm_m": 0.36, "subject.subject_id": "v2"})
    cmd = queue_command(w, {"protocol.repetitions": 2}, ["evaluate"])
    assert cmd[:6] == ["dvc", "exp", "run", "--queue", "-n", "world-tall"]
    assert cmd[-1] == "evaluate"
    assert "subject.upper_arm_m=0.36" in cmd and 'subject.subject_id="v2"' in cmd
    assert "protocol.repetitions=2" in cmd


def _summary(value: float, passed: bool) -> dict:
    return {"x": value, "n_passed": int(passed), "n_figures": 1, "failed": [] if passed else ["x"],
            "targets": {"x": {"value": value, "op": "<=", "target": 1.0, "unit": "mm",
                              "passed": passed}}}


def test_aggregate_puts_worlds_side_by_side_and_flags_missing_ones() -> None:
    # The shape of `dvc exp show --json` (dvc 3.x): baseline revs with nested experiments.
    show = [{"rev": "workspace", "name": None, "data": {}},
            {"rev": "abc", "name": "main", "data": {"metrics": {}}, "experiments": [
                {"revs": [{"rev": "e1", "name": "world-a",
                           "data": {"metrics": {"reports/summary.json":
                                                {"data": _summary(0.5, True)}}}}]},
                {"revs": [{"rev": "e2", "name": "world-b",
                           "data": {"metrics": {"reports/summary.json":
                                                {"data": _summary(3.0, False)}}}}]}]}]
    summaries = summaries_from_exp_show(show)
    assert set(summaries) == {"a", "b"}
    worlds = [World(name="a"), World(name="b"), World(name="c")]
    agg = aggregate(summaries, worlds)
    assert agg["figures"]["x"]["worlds"]["b"] == {"value": 3.0, "target": 1.0, "passed": False}
    assert agg["worlds"]["c"]["ran"] is False and not agg["all_passed"]
    md = markdown(agg)
    assert "| x | <= 1 mm | 0.5 ✓ | 3 ✗ | missing |" in md
    assert "did not run" in md
    json.dumps(agg)  # plain JSON


def test_reference_figures_are_labelled_in_the_worlds_table() -> None:
    summary = _summary(0.5, True)
    summary["targets"]["gp"] = {"value": 2.0, "op": "<=", "target": 1.0, "unit": "deg",
                                "passed": False, "reference": True}
    md = markdown(aggregate({"a": summary}, [World(name="a")]))
    assert "| gp (reference, not counted) | <= 1 deg | 2 ✗ |" in md
    assert "| x | <= 1 mm | 0.5 ✓ |" in md


def test_feasible_success_pools_the_tasks_by_their_feasible_cases() -> None:
    evaluation = {"feasibility": {"success_where_feasible": {"dmp": {
        "drink": {"n_feasible": 3, "n_infeasible": 1, "success_rate_where_feasible": 100.0},
        "shap": {"n_feasible": 1, "n_infeasible": 0, "success_rate_where_feasible": 0.0},
        "pour": {"n_feasible": 0, "n_infeasible": 2, "success_rate_where_feasible": None}}}}}
    got = feasible_success(evaluation)["dmp"]
    assert got == {"n_feasible": 4, "n_cases": 7, "success_where_feasible_pct": 75.0}
    agg = aggregate({"a": _summary(0.5, True)}, [World(name="a")], {"a": {"dmp": got}})
    assert "| dmp | 75 % (4/7) |" in markdown(agg)


def test_failed_and_running_experiments_are_not_read_as_results() -> None:
    """A failed experiment and a running one show the baseline's (or partial) metrics in
    `dvc exp show --json`; neither may count as its world's figures."""
    baseline_summary = {"metrics": {"reports/summary.json": {"data": _summary(0.5, True)}}}
    show = [{"rev": "abc", "name": "main", "data": {}, "experiments": [
        {"revs": [{"rev": "e1", "name": "world-failed", "error": {"msg": "Experiment run failed"},
                   "data": {"rev": "e1", **baseline_summary}}]},
        {"revs": [{"rev": "e2", "name": "world-running", "error": None,
                   "data": {"rev": "workspace", **baseline_summary}}]},
        {"revs": [{"rev": "e3", "name": "world-done", "error": None,
                   "data": {"rev": "e3", **baseline_summary}}]}]}]
    assert set(summaries_from_exp_show(show)) == {"done"}
    assert failed_from_exp_show(show) == {"failed": "Experiment run failed"}
    worlds = [World(name="failed"), World(name="running"), World(name="done")]
    md = markdown(aggregate(summaries_from_exp_show(show), worlds, None,
                            failed_from_exp_show(show)))
    assert "| failed | run failed (Experiment run failed) |" in md
    assert "| running | did not run |" in md
