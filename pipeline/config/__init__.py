"""Load and validate `params.yaml` before any work starts.

Every section is a strict pydantic model (`extra="forbid"`): an unknown key, a wrong type or an
out-of-range value raises `ParamsError` naming the key path, e.g. ``train.hidden: Input should be
greater than 0``. Stage-specific sections live in their own modules of this package.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from pipeline.config.base import Section
from pipeline.config.common import Limits, Subject


class ParamsError(ValueError):
    """`params.yaml` is malformed; the message names the file and every offending key."""


def _section_models() -> dict[str, type[Section]]:
    # Imported lazily so a section module can grow without import cycles.
    from pipeline.config import stages

    return {
        "subject": Subject,
        "limits": Limits,
        **stages.SECTIONS,
    }


class Params:
    """Validated parameters: attribute access per section (``params.train.hidden``)."""

    def __init__(self, raw: dict[str, Any], sections: dict[str, Section], path: Path) -> None:
        self.raw = raw
        self.path = path
        self.seed: int = raw["seed"]
        for name, value in sections.items():
            setattr(self, name, value)

    def section_dict(self, name: str) -> dict[str, Any]:
        return self.raw[name]


def validate_params(raw: Any, path: Path | str = "params.yaml") -> Params:
    """Validate a parsed params mapping; raise `ParamsError` listing every bad key."""
    path = Path(path)
    if not isinstance(raw, dict):
        raise ParamsError(f"{path}: top level must be a mapping, got {type(raw).__name__}")
    models = _section_models()
    errors: list[str] = []
    known = {"seed", *models}
    for key in raw:
        if key not in known:
            errors.append(f"{key}: unknown section (known: {', '.join(sorted(known))})")
    seed = raw.get("seed")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        errors.append(f"seed: must be a non-negative integer, got {seed!r}")
    sections: dict[str, Section] = {}
    for name, model in models.items():
        if name not in raw:
            errors.append(f"{name}: missing section")
            continue
        try:
            sections[name] = model.model_validate(raw[name])
        except ValidationError as exc:
            for err in exc.errors():
                loc = ".".join(str(p) for p in (name, *err["loc"]))
                errors.append(f"{loc}: {err['msg']} (got {err.get('input')!r})")
    if errors:
        raise ParamsError(f"{path}: invalid parameters:\n  " + "\n  ".join(errors))
    return Params(raw, sections, path)


def load_params(path: Path | str = "params.yaml") -> Params:
    """Read and validate `params.yaml`."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError as exc:
        raise ParamsError(f"{path}: not found") from exc
    except yaml.YAMLError as exc:
        raise ParamsError(f"{path}: not valid YAML: {exc}") from exc
    return validate_params(raw, path)
