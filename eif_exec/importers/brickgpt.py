"""Import BrickGPT's text format: one brick per line, ``HxW (x,y,z)``.

``H`` is the brick's extent in studs along board x and ``W`` along board y, ``(x, y)`` the
stud of its minimum corner and ``z`` its layer counting from 0 (so the plan layer is
``z + 1``). BrickGPT builds in a 20x20x20 grid; this importer does not enforce that bound.
A ``2x1`` is a 1x2 brick lying along x, i.e. ``1x2`` at rot 90.

Blank lines, surrounding whitespace and lines starting with ``#`` are skipped; spaces are
allowed around the size and inside the parentheses. Every other line must be a brick: all
bad lines are reported together in one ``PlanError``.
"""

from __future__ import annotations

import re
from pathlib import PurePath

from eif_exec.core.bricks import by_size, known_types
from eif_exec.core.errors import PlanError, SourceIssue, SourcePos
from eif_exec.importers.common import ImportedBrick, loaded_plan
from eif_exec.plan.loader import LoadedPlan

EXPECTED = "HxW (x,y,z)"
MAX_DIGITS = 6
"""Longer numbers are refused before conversion: no brick grid is that large."""
SHOWN_CHARS = 40
"""How much of a bad line an error message quotes."""

_BRICK = re.compile(
    r"([0-9]+)x([0-9]+)\s*\(\s*([0-9]+)\s*,\s*([0-9]+)\s*,\s*([0-9]+)\s*\)",
    re.ASCII,
)


def load_brickgpt(text: str, file: str) -> LoadedPlan:
    """The plan of a BrickGPT brick list, named after the file's stem."""
    bricks: list[ImportedBrick] = []
    issues: list[SourceIssue] = []
    for number, line in enumerate(text.split("\n"), start=1):
        parsed = _parse_line(line.rstrip("\r"), file, number)
        if isinstance(parsed, SourceIssue):
            issues.append(parsed)
        elif parsed is not None:
            bricks.append(parsed)
    if issues:
        raise PlanError(issues)
    return loaded_plan(file, bricks, name=PurePath(file).stem)


def _parse_line(line: str, file: str, number: int) -> ImportedBrick | SourceIssue | None:
    """The brick on one line, the issue with it, or None for a blank or comment line."""
    content = line.strip()
    if not content or content.startswith("#"):
        return None
    at = SourcePos(file, number, line.index(content[0]) + 1)
    match = _BRICK.fullmatch(content)
    if match is None:
        shown = content if len(content) <= SHOWN_CHARS else content[:SHOWN_CHARS] + "..."
        return SourceIssue(at, f"expected {EXPECTED!r}, got {shown!r}")
    if any(len(group) > MAX_DIGITS for group in match.groups()):
        return SourceIssue(at, f"number too large (at most {MAX_DIGITS} digits)")
    along_x, along_y, x, y, z = (int(group) for group in match.groups())
    fit = by_size(along_x, along_y)
    if fit is None:
        return SourceIssue(
            at, f"no library brick covers {along_x}x{along_y} studs; known types: {known_types()}"
        )
    brick_type, rot = fit
    return ImportedBrick(brick_type.name, x, y, z + 1, rot, SourcePos(file, number, 1))
