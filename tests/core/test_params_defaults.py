"""Every constant once: a params model's default is params.yaml's value, or the model has none.

A pydantic default that differs from params.yaml is a second home for the same knob: the
pipeline runs on the YAML, while a library caller or a test that builds the model by hand gets
the other number (``rerun.arm_fps`` was 25 in the model and 12 in the file). This walks every
section the CLI validates, field by field, nested sections included.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from pipeline.cli import all_sections

ROOT = Path(__file__).resolve().parents[2]


def _plain(value: Any) -> Any:
    """A default as YAML would hold it: models as dicts, tuples as lists."""
    if isinstance(value, BaseModel):
        return _plain(value.model_dump())
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def _same(default: Any, configured: Any) -> bool:
    if isinstance(default, bool) or isinstance(configured, bool):
        return default is configured
    if isinstance(default, int | float) and isinstance(configured, int | float):
        return float(default) == float(configured)
    if isinstance(default, list) and isinstance(configured, list):
        return len(default) == len(configured) and all(
            _same(a, b) for a, b in zip(default, configured, strict=True))
    if isinstance(default, dict) and isinstance(configured, dict):
        return default.keys() == configured.keys() and all(
            _same(default[k], v) for k, v in configured.items())
    return default == configured


def _defaults(model: type[BaseModel], configured: Any, path: str
              ) -> Iterator[tuple[str, Any, Any]]:
    """(key path, model default, params.yaml value or PydanticUndefined) per defaulted field."""
    for name, field in model.model_fields.items():
        key = field.alias or name
        value = configured.get(key, PydanticUndefined) if isinstance(configured, dict) \
            else PydanticUndefined
        sub = field.annotation
        if isinstance(sub, type) and issubclass(sub, BaseModel) and isinstance(value, dict):
            yield from _defaults(sub, value, f"{path}.{key}")  # its own fields, one by one
        elif field.default is not PydanticUndefined or field.default_factory is not None:
            yield f"{path}.{key}", _plain(field.get_default(call_default_factory=True)), value


def _all_defaults(raw: dict) -> list[tuple[str, Any, Any]]:
    return [d for name, model in all_sections().items()
            for d in _defaults(model, raw.get(name, {}), name)]


def test_every_model_default_equals_params_yaml() -> None:
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    found = _all_defaults(raw)
    assert len(found) > 100  # the walk reaches the nested sections
    missing = [p for p, _, v in found if v is PydanticUndefined]
    assert not missing, f"defaulted in a model but absent from params.yaml: {missing}"
    drifted = [(p, d, v) for p, d, v in found if not _same(d, v)]
    assert not drifted, "model default != params.yaml (path, default, yaml): " + repr(drifted)


@pytest.mark.parametrize("edit", [("rerun", "arm_fps", 99.0), ("fit", "n_kernels", 7)])
def test_a_drifted_default_is_found(edit) -> None:
    """The check itself: change one value in a copy of params.yaml and it is reported."""
    section, key, value = edit
    raw = yaml.safe_load((ROOT / "params.yaml").read_text())
    raw[section][key] = value
    drifted = [p for p, d, v in _all_defaults(raw)
               if v is not PydanticUndefined and not _same(d, v)]
    assert drifted == [f"{section}.{key}"]
