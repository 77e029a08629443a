"""The error family of eif-exec: one root, one subclass per kind of failure.

Everything read from a file a person writes (a plan, a cell, camera, simulator or service
config, an imported model) fails the same way: a ``SourceError`` carrying every issue at
``FILE:LINE:COL``, the format editors and CI logs understand.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import NamedTuple, Self


class EifError(Exception):
    """Root of every error eif-exec raises on purpose."""


class SourcePos(NamedTuple):
    """A place in a source file: 1-based line and column (ordered file, line, column)."""

    file: str
    line: int
    column: int

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.column}"


@dataclass(frozen=True)
class SourceIssue:
    """One thing wrong with a source file, at one place."""

    pos: SourcePos
    message: str

    def __str__(self) -> str:
        return f"{self.pos}: {self.message}"


class SourceError(EifError):
    """A file (or text) that cannot be used as written, with every issue found.

    Each issue has a file, line and column; ``file``, ``line`` and ``column`` are those of
    the first. ``str()`` gives one ``FILE:LINE:COL: message`` line per issue, sorted.
    """

    def __init__(self, issues: Iterable[SourceIssue]) -> None:
        self.issues: list[SourceIssue] = sorted(issues, key=lambda i: (i.pos, i.message))
        if not self.issues:
            raise ValueError(f"{type(self).__name__} needs at least one issue")
        super().__init__("\n".join(str(i) for i in self.issues))

    @classmethod
    def at(cls, file: str, line: int, column: int, message: str) -> Self:
        return cls([SourceIssue(SourcePos(file, line, column), message)])

    @property
    def file(self) -> str:
        return self.issues[0].pos.file

    @property
    def line(self) -> int:
        return self.issues[0].pos.line

    @property
    def column(self) -> int:
        return self.issues[0].pos.column

    def as_dicts(self) -> list[dict[str, str | int]]:
        """The issues as JSON-ready objects (``file``, ``line``, ``column``, ``message``)."""
        return [
            {"file": i.pos.file, "line": i.pos.line, "column": i.pos.column, "message": i.message}
            for i in self.issues
        ]


class PlanError(SourceError):
    """A plan (or an imported model) that cannot run."""


class ConfigError(SourceError):
    """A configuration file (cell, camera, simulator, service settings) that fails
    validation."""


class PerceptionError(EifError):
    """Perception input that cannot be used: an unreadable frame, no knob pair in view, a
    model or label file that is missing or malformed."""
