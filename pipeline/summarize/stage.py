"""Stage `summarize`: ``reports/summary.json``, the headline figures of the run and their targets.

``python -m pipeline summarize [--params params.yaml]``. Reads the metrics files the figures of
``params.yaml: summary`` name (under ``paths.reports``). The file leads with flat figures (one
column each in `dvc exp show`), then ``targets`` with every figure's target and pass/fail.
"""

from __future__ import annotations

import json
import logging
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from pipeline.core.params import stage_sections
from pipeline.core.schema import read_json_object
from pipeline.core.stage_cli import start_stage
from pipeline.core.viz import close_recording, open_recording
from pipeline.summarize.errors import SummaryInputError
from pipeline.summarize.headline import flat, headline
from pipeline.summarize.params import SECTIONS

STAGE = "summarize"
# The params keys this stage reads; dvc.yaml lists the same (a test checks).
PARAMS = ("seed", "summary", "rerun", "paths")

log = logging.getLogger(f"pipeline.{STAGE}")


def main(argv: list[str] | None = None) -> int:
    params, _ = start_stage(STAGE, argv, stage_sections(PARAMS, SECTIONS), __doc__)
    reports = params.paths["reports"]
    figures = params.summary.figures
    # First and last lines bound the stage's time (benchmarks/bench_pipeline.py).
    log.info("summarising %d headline figures from %s", len(figures), reports)
    metrics = {name: read_json_object(reports / name, SummaryInputError)
               for name in dict.fromkeys(f.file for f in figures)}
    if "ingest.json" not in metrics:
        metrics["ingest.json"] = read_json_object(reports / "ingest.json", SummaryInputError)
    ground_truth = metrics["ingest.json"].get("ground_truth")
    if not isinstance(ground_truth, bool):
        raise SummaryInputError(f"{reports / 'ingest.json'}: no boolean 'ground_truth' (re-run "
                                "ingest)")
    summary = headline(metrics, figures, ground_truth)
    out = {**flat(summary), "n_passed": summary["n_passed"], "n_figures": summary["n_figures"],
           "targets": summary["figures"], "failed": summary["failed"],
           "not_measured": summary["not_measured"], "references": summary["references"],
           "reported": summary["reported"]}
    (reports / "summary.json").write_text(json.dumps(out, indent=2) + "\n")
    log.info("%d of %d headline figures meet their targets%s", summary["n_passed"],
             summary["n_figures"],
             f"; failed: {', '.join(summary['failed'])}" if summary["failed"] else "")
    if summary["not_measured"]:
        log.info("not measured (no ground truth): %s", ", ".join(summary["not_measured"]))
    if params.rerun.enabled:
        record(summary, params.seed, reports / "rerun", params.rerun.application_id)
    log.info("%s written", reports / "summary.json")
    return 0


def table_markdown(summary: dict[str, Any]) -> str:
    """The headline figures as a Markdown table: value, target, pass/fail, source."""
    lines = [f"# Headline figures: {summary['n_passed']} of {summary['n_figures']} meet their "
             "targets", "", "| figure | value | target | | source |", "|---|---|---|---|---|"]
    for name, f in summary["figures"].items():
        if f["value"] is None:
            lines.append(f"| {name} | – | {f['op']} {f['target']:.4g} | not measured | "
                         f"{f['source']} |")
            continue
        mark = "pass" if f["passed"] else "**FAIL**"
        if f.get("reference"):
            mark = f"reference: {'meets' if f['passed'] else 'misses'} it"
        elif f.get("counted") is False:
            mark = f"reported: {'meets' if f['passed'] else 'misses'} it"
        lines.append(f"| {name} | {f['value']:.4g} {f['unit']} | {f['op']} {f['target']:.4g} | "
                     f"{mark} | {f['source']} |")
    return "\n".join(lines) + "\n"


def record(summary: dict[str, Any], seed: int, rrd_dir, application_id: str) -> None:
    """Rerun: the table, opened on its own (the recording has no timeline data)."""
    blueprint = rrb.Blueprint(rrb.TextDocumentView(origin="summary", name="headline figures"),
                              collapse_panels=True)
    rec = open_recording(STAGE, seed, blueprint, rrd_dir, application_id)
    try:
        rec.log("summary", rr.TextDocument(table_markdown(summary),
                                           media_type=rr.MediaType.MARKDOWN), static=True)
    finally:
        close_recording(rec)
