"""The one error type of every motion-file reader (BVH, ASF/AMC, DIP, AMASS, TotalCapture, converters).

A malformed or truncated file raises :class:`MotionFileError` (a ``ValueError``) that names the file and the place:
``str(err)`` is one line, ``"FILE:LINE: problem"`` when a line number is known, ``"FILE:FIELD: problem"`` for
structured files (a pickle key, an npz array name), ``"FILE: problem"`` otherwise. Converters print it to stderr
and exit with status 2.
"""
from __future__ import annotations

import os

__all__ = ["MotionFileError"]


class MotionFileError(ValueError):
    """Malformed motion file.

    ``path``: the file (str); ``line``: 1-based line number or None; ``field``: name of the offending field or None
    (used when there is no line, e.g. ``"poses"`` of an AMASS npz); ``problem``: one-line description.
    """

    def __init__(self, path: str | os.PathLike | None, line: int | None = None, problem: str = "", *,
                 field: str | None = None) -> None:
        self.path = os.fspath(path) if path is not None else "<input>"
        self.line = int(line) if line is not None else None
        self.field = field
        self.problem = " ".join(str(problem).split())  # one line, whatever the caller passed
        super().__init__(self.path, self.line, self.problem)  # args re-create it (pickling, subclasses too)

    @property
    def location(self) -> str:
        """``"FILE:LINE"``, ``"FILE:FIELD"`` or ``"FILE"``."""
        if self.line is not None:
            return f"{self.path}:{self.line}"
        if self.field:
            return f"{self.path}:{self.field}"
        return self.path

    def __str__(self) -> str:
        return f"{self.location}: {self.problem}"
