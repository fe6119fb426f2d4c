"""Errors that the CLI reports as one line (no traceback), with the exit code of their class.

Exit codes: 0 success; 1 a computed negative result (returned by the command, not raised);
2 bad input (every :class:`RpbError` unless its class says otherwise); 3 an interrupted or
failed run that can be resumed (:class:`ResumableError`).
"""

from __future__ import annotations

from pathlib import Path


class RpbError(Exception):
    """Base class of every user-facing error of rpb-opt.

    ``result`` is what the command computed before it failed (e.g. a verification report):
    with ``--json`` it is printed with the error, in the one JSON object of the command.
    """

    exit_code = 2
    result: dict | None = None


class ConfigError(RpbError):
    """A configuration value is missing, of the wrong type or not physical."""

    def __init__(self, field: str, value: object, allowed: str) -> None:
        self.field, self.value, self.allowed = field, value, allowed
        super().__init__(f"config error: {field} = {value!r}: {allowed}")


class InputFileError(ConfigError):
    """An input file cannot be read: missing, unreadable, too large, not UTF-8, not valid
    YAML/JSON, a duplicate key, nested too deeply. Names the file and, if known, the line."""

    def __init__(self, what: str, path: str | Path, problem: str, line: int | None = None):
        self.path, self.line = str(path), line
        where = f"line {line}: " if line is not None else ""
        super().__init__(what, str(path), where + problem)


class DesignError(RpbError):
    """A controller cannot be designed for the given model (rank, singularity, poles)."""


class AnalysisError(RpbError):
    """An analysis cannot be carried out (e.g. a speed range that does not bracket)."""


class NumericError(AnalysisError):
    """The numerics failed for a parameter set (singular matrix, no convergence, overflow,
    memory): reported with the parameter set instead of a traceback."""


class ResumableError(RpbError):
    """A run stopped (interrupted or failed) with its results stored: ``study resume``
    continues it."""

    exit_code = 3
