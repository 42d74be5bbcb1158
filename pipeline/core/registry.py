"""Looking a name up in one of the project's tables (recording formats, evaluation methods).

Each table is the one place its entries are defined; an unknown name is an error that names it
and every known one, never a silent fallback to some default entry.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeVar

T = TypeVar("T")


def lookup(table: Mapping[str, T], name: str, what: str,
           error: type[Exception] = ValueError) -> T:
    """``table[name]``, or `error` "unknown <what> 'name' (known: a, b, …)"."""
    try:
        return table[name]
    except KeyError:
        raise error(f"unknown {what} {name!r} (known: {', '.join(table)})") from None
