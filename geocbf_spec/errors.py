"""Exception types of geocbf: one place, one style.

Every message names the cause and the fix (``where: expected ..., got ...; how to fix``).
The CLI maps :class:`GeocbfError` subclasses to exit codes and prints one line, no traceback.
"""

from __future__ import annotations


class GeocbfError(Exception):
    """Base class of every error geocbf raises on purpose."""

    exit_code: int = 2


class SpecError(GeocbfError, ValueError):
    """A spec (file, YAML or values) is invalid.

    Parameters
    ----------
    message
        The full, human-readable message (file, key path, line, expected, given, fix).
    path
        The key path of the offending field, e.g. ``"constraints[1].half_angle"`` ("" for the
        whole document).
    file
        The spec file, when the spec came from a file.
    line
        1-based line of the offending key in the file, when known.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str = "",
        file: str | None = None,
        line: int | None = None,
        errors: list[dict] | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.path = path
        self.file = file
        self.line = line
        self.errors = errors or []


class StateError(GeocbfError, ValueError):
    """A state passed to the controller or simulator is not finite or not on the manifold."""


class SolverError(GeocbfError, RuntimeError):
    """A QP backend failed in a way the fallback cannot absorb."""

    exit_code = 4


class UsageError(GeocbfError, ValueError):
    """Invalid command-line options, Python API arguments or output locations (exit code 2)."""


class OutputError(UsageError):
    """An output file could not be written (no such folder, no space, permissions): exit code 2.

    Outputs are written atomically, so the previous file (if any) is left untouched.
    """
