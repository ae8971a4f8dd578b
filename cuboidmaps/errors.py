"""Errors and problem records shared by every stage.

A `Problem` names the file, the field inside it and what was expected; validators collect them
instead of stopping at the first. `CuboidmapsError` carries one problem (or several) and is what
the command line turns into a clean message and a non-zero exit, never a traceback.
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Problem:
    """One thing wrong with the input: `path` (file or folder), `field` (dotted / indexed
    location inside it, "" for the file as a whole) and a human `message`."""

    path: str
    field: str
    message: str

    def __str__(self) -> str:
        where = ": ".join(x for x in (self.path, self.field) if x)
        return f"{where}: {self.message}" if where else self.message

    def to_json(self) -> dict:
        return asdict(self)


class CuboidmapsError(Exception):
    """Bad input or a refused operation; the message names file, field and expectation."""

    def __init__(self, path: str | os.PathLike | None, field: str, message: str,
                 problems: list[Problem] | None = None):
        self.path = "" if path is None else str(path)
        self.field = field
        self.message = message
        self.problems = problems or [Problem(self.path, field, message)]
        super().__init__(str(self.problems[0]) if len(self.problems) == 1
                         else "\n".join(str(p) for p in self.problems))

    @classmethod
    def from_problems(cls, problems: list[Problem]) -> "CuboidmapsError":
        first = problems[0]
        return cls(first.path, first.field, first.message, problems=list(problems))


class UsageError(CuboidmapsError):
    """Bad command-line usage (exit code 2)."""


def os_error_line(e: OSError) -> str:
    """One line for an OSError: 'PATH: reason' ('SRC -> DST: reason' for a rename), the reason
    in the system's words (e.g. 'No space left on device'); what the CLI prints, no traceback."""
    reason = e.strerror or str(e) or type(e).__name__
    if e.filename is not None and e.filename2 is not None:
        return f"{e.filename} -> {e.filename2}: {reason}"
    if e.filename is not None:
        return f"{e.filename}: {reason}"
    return f"{reason} ({type(e).__name__}; the system did not name the file)"
