"""The docs' Rerun pictures show the committed run, not an older one (issue 30).

`make docs-pictures` (tools/look.py --docs) takes them from the recordings of the committed run
and writes docs/rerun/PROVENANCE.json beside them: the hash of that run's reports/summary.json.
A later run that changes any headline figure changes the hash, and this test fails until the
pictures are taken again. (A picture of the DMP failing where the scoreboard says it succeeds,
as docs/rerun/evaluate.png showed once, is what it guards against.)
"""

from __future__ import annotations

import hashlib
import json

from tests.helpers.repo import ROOT

DOCS = ROOT / "docs" / "rerun"


def _provenance() -> dict:
    return json.loads((DOCS / "PROVENANCE.json").read_text())


def test_the_pictures_come_from_the_committed_run() -> None:
    record = _provenance()
    current = hashlib.sha256((ROOT / "reports" / "summary.json").read_bytes()).hexdigest()
    assert record["summary_json_sha256"] == current, (
        "docs/rerun/*.png show another run than reports/summary.json: run `make docs-pictures`")


def test_every_picture_the_docs_show_has_provenance() -> None:
    recorded = set(_provenance()["pictures"])
    shown = {p.name for p in DOCS.glob("*.png")}
    assert shown and shown <= recorded, sorted(shown - recorded)
    text = (ROOT / "docs" / "rerun.md").read_text()
    for name in shown:
        assert f"rerun/{name}" in text, f"docs/rerun.md does not show {name}"
