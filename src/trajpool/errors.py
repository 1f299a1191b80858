"""Errors a user can act on. The CLI prints them in one line, without a traceback."""

from __future__ import annotations


class TrajpoolError(Exception):
    """Base class of errors caused by input, configuration or environment, not by a bug."""


class InputError(TrajpoolError, ValueError):
    """Bad input file: names the file, and the line and column where known (1-based)."""

    def __init__(self, path: object, message: str, line: int | None = None, column: int | None = None):
        self.path = str(path)
        self.line = line
        self.column = column
        self.reason = message
        where = self.path
        if line is not None:
            where += f", line {line}"
        if column is not None:
            where += f", column {column}"
        super().__init__(f"{where}: {message}")


class CheckpointError(TrajpoolError):
    """A checkpoint that cannot be used: wrong format, version, representation or missing weights."""
