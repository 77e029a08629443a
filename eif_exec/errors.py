"""The error family of eif-exec: one root, one subclass per kind of failure."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import NamedTuple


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
class PlanIssue:
    """One thing wrong with a plan, at one place."""

    pos: SourcePos
    message: str

    def __str__(self) -> str:
        return f"{self.pos}: {self.message}"


class PlanError(EifError):
    """A plan (or an imported model) that cannot run.

    Carries every issue found, each with file, line and column; ``file``, ``line`` and
    ``column`` are those of the first. ``str()`` gives one ``FILE:LINE:COL: message`` line
    per issue, the format editors and CI logs understand.
    """

    def __init__(self, issues: Iterable[PlanIssue]) -> None:
        self.issues: list[PlanIssue] = sorted(issues, key=lambda i: (i.pos, i.message))
        if not self.issues:
            raise ValueError("PlanError needs at least one issue")
        super().__init__("\n".join(str(i) for i in self.issues))

    @classmethod
    def at(cls, file: str, line: int, column: int, message: str) -> PlanError:
        return cls([PlanIssue(SourcePos(file, line, column), message)])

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


class ConfigError(PlanError):
    """A configuration file (camera, cell) that fails validation, with positions."""


class PerceptionError(EifError):
    """Perception input that cannot be used: an unreadable frame, no knob pair in view, a
    model or label file that is missing or malformed."""
