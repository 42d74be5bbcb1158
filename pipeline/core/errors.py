"""The project's exception hierarchy: one base, three kinds, and the shared model's errors.

Every error the project raises on purpose derives from `ExoLbdError`, so ``python -m pipeline``
can turn any of them into one line naming the file, key or row, and a non-zero exit, while a bug
(any other exception) still shows its traceback. Each package defines its own errors in its
``errors.py`` under one of the three kinds:

* `ParamsError` — `params.yaml` is malformed (caught before any work starts);
* `InputError` — something read from disk or passed in (a recording, a table, a manifest, a
  request) is not what the contract says; the message names the file/topic/row/time;
* `ComputationError` — valid inputs, but a step cannot produce a trustworthy result (a failed
  parity check, too many quarantined trials, a motion the model cannot make).

The kinds also derive from the builtin they refine (`ValueError`, `RuntimeError`) so callers
that catch builtins keep working.
"""

from __future__ import annotations

__all__ = [
    "ComputationError",
    "DMPError",
    "ExoLbdError",
    "InputError",
    "JointLimitError",
    "KinematicsError",
    "ParamsError",
    "SchemaError",
    "UnreachableError",
]


class ExoLbdError(Exception):
    """Base of every error the project raises on purpose."""


class ParamsError(ExoLbdError, ValueError):
    """`params.yaml` is malformed; the message names the file and every offending key."""


class InputError(ExoLbdError, ValueError):
    """Data read or received does not meet its contract; the message says where."""


class ComputationError(ExoLbdError, RuntimeError):
    """A step cannot produce a trustworthy result from valid inputs."""


class ComputeBackendError(ComputationError):
    """The configured compute backend (`params.yaml: compute`) cannot be reached or started."""


class DMPError(InputError):
    """A DMP request that cannot be answered (bad shapes, too few samples, bad basis)."""


class KinematicsError(InputError):
    """A kinematic request that has no valid answer."""


class UnreachableError(KinematicsError):
    """The target is outside the arm's reach for the given arm lengths."""


class JointLimitError(KinematicsError):
    """A configuration leaves the given joint ranges."""


class SchemaError(InputError):
    """A table does not have the columns or dtypes its contract fixes."""
