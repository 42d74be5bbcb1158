"""``python -m pipeline worlds``: run the simulated worlds of `worlds.yaml` as DVC experiments.

Each world is a set of params overrides. They are queued as named experiments
(``dvc exp run --queue -n world-<name> -S key=value …``), run by DVC's queue with the workers the
machine allows (``dvc queue start -j N``), and compared from ``dvc exp show --json``: every
headline figure of ``reports/summary.json`` (stage `summarize`) side by side per world, with its
target and pass/fail, in ``reports/worlds.json`` and ``reports/worlds.md``. The top floor, like
`pipeline.cli`: it drives DVC and imports no stage.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from pipeline.core.errors import ComputationError, InputError, ParamsError
from pipeline.core.params import matching_name, unique_names

SAFE_NAME = re.compile(r"^[a-z0-9][a-z0-9-]{0,47}$")
PREFIX = "world-"
SUMMARY = "reports/summary.json"
EVALUATION = "reports/evaluation.json"
Scalar = float | int | str | bool


class World(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    description: str = ""
    set: dict[str, Scalar] = Field(default_factory=dict)

    @field_validator("name")
    @classmethod
    def _safe(cls, v: str) -> str:
        return matching_name(v, SAFE_NAME, "world name")


class WorldsFile(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    worlds: list[World] = Field(min_length=1)

    @field_validator("worlds")
    @classmethod
    def _unique(cls, v: list[World]) -> list[World]:
        return unique_names(v, "world")


def load_worlds(path: Path | str) -> list[World]:
    """The worlds of `path`; `ParamsError` naming the file and key if malformed."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
        return WorldsFile.model_validate(raw).worlds
    except FileNotFoundError as exc:
        raise ParamsError(f"{path}: not found") from exc
    except (yaml.YAMLError, ValidationError) as exc:
        raise ParamsError(f"{path}: {exc}") from exc


def check_overrides(worlds: Sequence[World], params: Mapping[str, Any]) -> None:
    """Every overridden key exists in params.yaml (a typo must not silently run the default)."""
    bad = []
    for w in worlds:
        for key in w.set:
            node: Any = params
            for part in key.split("."):
                if not isinstance(node, Mapping) or part not in node:
                    bad.append(f"{w.name}: {key}")
                    break
                node = node[part]
    if bad:
        raise ParamsError("worlds.yaml: overrides of keys params.yaml does not have: "
                          + ", ".join(bad))


def queue_command(world: World, extra: Mapping[str, Scalar], targets: Sequence[str] = ()
                  ) -> list[str]:
    """``dvc exp run --queue`` for one world (its overrides, then `extra`, e.g. a profile)."""
    cmd = ["dvc", "exp", "run", "--queue", "-n", PREFIX + world.name]
    for key, value in {**extra, **world.set}.items():
        cmd += ["-S", f"{key}={json.dumps(value) if isinstance(value, str) else value}"]
    return [*cmd, *targets]


def _experiments(node: Any) -> Iterator[dict[str, Any]]:
    """Every revision entry with a name in `dvc exp show --json` output (any nesting)."""
    if isinstance(node, list):
        for item in node:
            yield from _experiments(item)
    elif isinstance(node, dict):
        if isinstance(node.get("name"), str) and isinstance(node.get("data"), dict):
            yield node
        for value in node.values():
            if isinstance(value, list | dict):
                yield from _experiments(value)


def _finished(entry: Mapping[str, Any]) -> bool:
    """An experiment that ran to its end: a failed one (`error`) and a running one (its data
    read from the live workspace) show the baseline's or partial metrics, never their own."""
    return entry.get("error") is None and (entry.get("data") or {}).get("rev") != "workspace"


def failed_from_exp_show(show: Any) -> dict[str, str]:
    """World name → the error of its failed experiment."""
    return {e["name"][len(PREFIX):]: str((e.get("error") or {}).get("msg") or "failed")
            for e in _experiments(show)
            if e["name"].startswith(PREFIX) and e.get("error") is not None}


def world_metrics(show: Any, path: str) -> dict[str, dict[str, Any]]:
    """World name → the metrics file `path` of its finished experiment, from
    ``dvc exp show --json``."""
    out: dict[str, dict[str, Any]] = {}
    for entry in _experiments(show):
        name = entry["name"]
        if not name.startswith(PREFIX) or not _finished(entry):
            continue
        metrics = (entry["data"].get("metrics") or {}).get(path) or {}
        if "data" in metrics:
            out[name[len(PREFIX):]] = metrics["data"]
    return out


def summaries_from_exp_show(show: Any) -> dict[str, dict[str, Any]]:
    """World name → its `reports/summary.json` contents (finished experiments only)."""
    return world_metrics(show, SUMMARY)


def feasible_success(evaluation: Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """Per method and protocol (CA, GCA-sim), success by the printed indices pooled over the
    tasks on the cases where the feasibility sweep finds a posture inside the ranges that meets
    the threshold, from `evaluation.json: feasibility.success_where_feasible`."""
    table = (evaluation.get("feasibility") or {}).get("success_where_feasible") or {}
    out: dict[str, dict[str, float]] = {}
    for method, tasks in table.items():
        n = sum(t["n_feasible"] for t in tasks.values())
        n_all = n + sum(t["n_infeasible"] for t in tasks.values())
        ok = sum(t["n_feasible"] * (t["success_rate_where_feasible"] or 0.0)
                 for t in tasks.values())
        out[method] = {"n_feasible": n, "n_cases": n_all,
                       "success_where_feasible_pct": ok / n if n else float("nan")}
    return out


def feasibility_from_exp_show(show: Any) -> dict[str, dict[str, dict[str, float]]]:
    """World name → `feasible_success` of its `reports/evaluation.json`."""
    return {w: feasible_success(ev) for w, ev in world_metrics(show, EVALUATION).items()}


def aggregate(summaries: Mapping[str, Mapping[str, Any]], worlds: Sequence[World],
              feasibility: Mapping[str, Mapping[str, Any]] | None = None,
              failed_runs: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Figures × worlds with value, target and pass/fail; worlds without results are 'missing'."""
    names = [w.name for w in worlds]
    figures: dict[str, dict[str, Any]] = {}
    for world in names:
        for fig, t in (summaries.get(world, {}).get("targets") or {}).items():
            row = figures.setdefault(fig, {"op": t["op"], "unit": t.get("unit", ""),
                                           "reference": bool(t.get("reference")),
                                           "worlds": {}})
            row["worlds"][world] = {"value": t["value"], "target": t["target"],
                                    "passed": t["passed"]}
    per_world = {w: {"ran": w in summaries,
                     "run_error": None if w in summaries else (failed_runs or {}).get(w),
                     "n_passed": summaries.get(w, {}).get("n_passed"),
                     "n_figures": summaries.get(w, {}).get("n_figures"),
                     "failed": summaries.get(w, {}).get("failed")} for w in names}
    return {"worlds": {w.name: {"description": w.description, "set": w.set, **per_world[w.name]}
                       for w in worlds},
            "figures": figures,
            "success_where_feasible": {w: dict((feasibility or {}).get(w, {})) for w in names
                                       if w in (feasibility or {})},
            "all_passed": all(p["ran"] and not p["failed"] for p in per_world.values())}


def markdown(agg: Mapping[str, Any]) -> str:
    worlds = list(agg["worlds"])
    lines = ["# Headline figures per simulated world", "",
             "Each cell: the world's value, then pass (✓) or fail (✗) against the target "
             "(relative targets are the world's own floor × factor). Built by "
             "`python -m pipeline worlds` from `dvc exp show --json`.", "",
             "| figure | target | " + " | ".join(worlds) + " |",
             "|---|---|" + "---|" * len(worlds)]
    for fig, row in agg["figures"].items():
        cells = []
        targets = {f"{row['op']} {v['target']:.4g}" for v in row["worlds"].values()}
        for w in worlds:
            v = row["worlds"].get(w)
            cells.append("missing" if v is None else
                         f"{v['value']:.4g} {'✓' if v['passed'] else '✗'}")
        target = targets.pop() if len(targets) == 1 else f"{row['op']} (per world)"
        label = f"{fig} (reference, not counted)" if row.get("reference") else fig
        lines.append(f"| {label} | {target} {row['unit']} | " + " | ".join(cells) + " |")
    feasible = agg.get("success_where_feasible") or {}
    if feasible:
        lines += ["", "Success by the printed indices where the feasibility sweep finds a posture "
                  "inside the mechanical ranges that meets the threshold (cases feasible / all):",
                  "", "| method | " + " | ".join(worlds) + " |", "|---|" + "---|" * len(worlds)]
        methods = sorted({m for table in feasible.values() for m in table})
        for m in methods:
            cells = []
            for w in worlds:
                v = feasible.get(w, {}).get(m)
                cells.append("missing" if v is None else
                             f"{v['success_where_feasible_pct']:.4g} % "
                             f"({v['n_feasible']}/{v['n_cases']})")
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines += ["", "| world | passed | description |", "|---|---|---|"]
    for w, info in agg["worlds"].items():
        passed = (f"{info['n_passed']}/{info['n_figures']}" if info["ran"]
                  else f"run failed ({info['run_error']})" if info.get("run_error")
                  else "did not run")
        lines.append(f"| {w} | {passed} | {info['description']} |")
    return "\n".join(lines) + "\n"


def _dvc(args: list[str], cwd: Path) -> str:
    proc = subprocess.run(["dvc", *args], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise ComputationError(f"dvc {' '.join(args)} failed ({proc.returncode}): "
                               f"{proc.stderr.strip()[-2000:]}")
    return proc.stdout


def wait_for_queue(cwd: Path, poll_s: float = 10.0, timeout_s: float = 6 * 3600) -> None:
    """Until `dvc queue status` lists nothing queued or running."""
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        status = _dvc(["queue", "status"], cwd)
        if not re.search(r"\b(Queued|Running)\b", status):
            return
        time.sleep(poll_s)
    raise ComputationError(f"dvc queue still busy after {timeout_s:.0f} s")


def run_worlds(worlds: Sequence[World], cwd: Path, jobs: int, extra: Mapping[str, Scalar],
               targets: Sequence[str] = ()) -> dict[str, Any]:
    params = yaml.safe_load((cwd / "params.yaml").read_text())
    check_overrides(worlds, params)
    check_overrides([World(name="extra", set=dict(extra))], params)
    # The experiments derive from the commit checked out now; a commit made while they run
    # moves HEAD, and `dvc exp show` of the new HEAD would list none of them.
    baseline = git_head(cwd)
    for w in worlds:
        _dvc(queue_command(w, extra, targets)[1:], cwd)
    _dvc(["queue", "start", "-j", str(jobs)], cwd)
    wait_for_queue(cwd)
    return write_aggregate(worlds, cwd, baseline)


def git_head(cwd: Path) -> str:
    proc = subprocess.run(["git", "rev-parse", "HEAD"], cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise ComputationError(f"{cwd}: not a git checkout ({proc.stderr.strip()})")
    return proc.stdout.strip()


def write_aggregate(worlds: Sequence[World], cwd: Path, baseline: str | Sequence[str]
                    ) -> dict[str, Any]:
    """`reports/worlds.json` and `reports/worlds.md` from the experiments derived from
    `baseline` (``dvc exp show --json --rev baseline``; with several commits, a world found
    under more than one takes the last one's)."""
    summaries: dict[str, dict[str, Any]] = {}
    feasibility: dict[str, dict[str, dict[str, float]]] = {}
    failed: dict[str, str] = {}
    for rev in [baseline] if isinstance(baseline, str) else baseline:
        show = json.loads(_dvc(["exp", "show", "--json", "--rev", rev], cwd))
        summaries.update(summaries_from_exp_show(show))
        feasibility.update(feasibility_from_exp_show(show))
        failed.update(failed_from_exp_show(show))
    agg = aggregate(summaries, worlds, feasibility, failed)
    reports = cwd / "reports"
    reports.mkdir(exist_ok=True)
    (reports / "worlds.json").write_text(json.dumps(agg, indent=2) + "\n")
    (reports / "worlds.md").write_text(markdown(agg))
    return agg


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m pipeline worlds", description=__doc__)
    parser.add_argument("--worlds", default="worlds.yaml")
    parser.add_argument("--only", nargs="*", help="run only these worlds")
    parser.add_argument("--jobs", type=int, default=1, help="DVC queue workers")
    parser.add_argument("--profile", help="a YAML of params overrides applied to every world")
    parser.add_argument("--aggregate-only", metavar="COMMIT", nargs="+",
                        help="run nothing: aggregate the world experiments derived from these "
                             "commits (a world found under several: the last commit's)")
    args = parser.parse_args(argv)
    worlds = load_worlds(args.worlds)
    if args.only:
        unknown = sorted(set(args.only) - {w.name for w in worlds})
        if unknown:
            raise InputError(f"{args.worlds}: no worlds {unknown}")
        worlds = [w for w in worlds if w.name in args.only]
    extra: dict[str, Scalar] = {}
    if args.profile:
        extra = dict(_flatten(yaml.safe_load(Path(args.profile).read_text()) or {}))
    if args.aggregate_only:
        agg = write_aggregate(worlds, Path.cwd(), args.aggregate_only)
    else:
        agg = run_worlds(worlds, Path.cwd(), args.jobs, extra)
    print(markdown(agg), file=sys.stdout)
    return 0 if agg["all_passed"] else 1


def _flatten(d: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Scalar]]:
    for key, value in d.items():
        if isinstance(value, Mapping):
            yield from _flatten(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value
