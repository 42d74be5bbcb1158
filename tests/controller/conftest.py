"""Fixtures of the C++ runtime tests."""

from tests.helpers.controller import binary, build_dir, package

__all__ = ["binary", "build_dir", "package"]
