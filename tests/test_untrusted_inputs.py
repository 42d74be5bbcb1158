"""Anything read from disk is untrusted: every ``torch.load`` of the project passes
``weights_only=True`` (tensors and plain containers, never pickled code), code in strings (the
parity child's script) included."""

from __future__ import annotations

import re
from pathlib import Path

from tests.helpers.repo import ROOT

FOLDERS = ("pipeline", "benchmarks", "tests", "controller")


def _calls(text: str) -> list[str]:
    """The full text of every ``torch.load(...)`` call in `text` (parentheses balanced)."""
    out = []
    for match in re.finditer(r"torch\.load\(", text):
        depth, i = 1, match.end()
        while depth and i < len(text):
            depth += {"(": 1, ")": -1}.get(text[i], 0)
            i += 1
        out.append(text[match.start():i])
    return out


def test_every_torch_load_is_weights_only() -> None:
    found, bad = 0, []
    for folder in FOLDERS:
        for path in (ROOT / folder).rglob("*.py"):
            if path.resolve() == Path(__file__).resolve() or ".venv" in path.parts:
                continue
            for call in _calls(path.read_text()):
                found += 1
                if not re.search(r"weights_only\s*=\s*True", call):
                    bad.append(f"{path.relative_to(ROOT)}: {' '.join(call.split())}")
    assert found >= 4  # evaluate, export, the parity child and its parent at least
    assert bad == []


def test_the_check_sees_an_unsafe_call() -> None:
    assert _calls("x = torch.load(p, map_location=f(1))\n") == [
        "torch.load(p, map_location=f(1))"]
