"""Reading plans: YAML text to a validated ``Plan`` with the position of every part.

The plan language's words for pydantic's errors (what an ``at`` or a ``rot`` looks like)
are here; the translation itself is the kernel's (``eif_exec.core.loading``), shared with
every config.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

from eif_exec.core.errors import PlanError, SourcePos
from eif_exec.core.gcpause import paused_gc
from eif_exec.core.loading import read_text, validate_model
from eif_exec.core.source import SourceMap
from eif_exec.core.yamlsrc import parse_yaml
from eif_exec.plan.model import Plan


@dataclass(frozen=True)
class LoadedPlan:
    """A plan that passed the schema, with where its parts came from."""

    plan: Plan
    source: SourceMap


HINTS = {
    "at": "expected [x, y, layer]: three integers",
    "offset": "expected [dx, dy, dlayer]: three integers",
    "studs": "expected [x, y]: two sizes in studs",
    "rot": "expected 0 or 90",
    "color": "expected a colour name, an LDraw colour code or [r, g, b]",
    "grasp": "expected start, end or a knob pair index",
    "inspect": "expected full, position or none",
    "version": "expected 1 (the plan language version)",
    "mode": "expected assemble or disassemble",
    "order": "expected plan or auto",
    "repeat": "expected a number of copies, 1 to 10000",
    "include": "expected the path of a plan file",
}
"""What a value of each plan field looks like, in place of pydantic's wording."""

_BRICK = "a brick (type, at), a repeat block or an include"
ITEMS = {"bricks": _BRICK, "existing": _BRICK, "items": _BRICK}


def parse_plan(text: str, file: str) -> LoadedPlan:
    """Parse and schema-check one plan document (no includes are read)."""
    with paused_gc():
        data, source = parse_yaml(text, file)
        return validate_data(data, source)


def load_plan_file(path: str | FsPath) -> LoadedPlan:
    """Read and schema-check a plan file; an unreadable file is a ``PlanError`` too."""
    name = str(path)
    return parse_plan(read_plan_text(name), name)


def read_plan_text(path: str, shown: str | None = None, at: SourcePos | None = None) -> str:
    """A plan file's text, or a ``PlanError`` at ``at`` saying why it cannot be read."""
    return read_text(path, shown, at, error=PlanError, kind="plan file")


def validate_data(data: Any, source: SourceMap) -> LoadedPlan:
    """Schema-check already parsed data, reporting issues at the positions in ``source``."""
    if not isinstance(data, dict):
        pos = source.value(())
        raise PlanError.at(pos.file, pos.line, pos.column, "a plan is a mapping with 'version: 1'")
    plan = validate_model(data, source, Plan, error=PlanError, hints=HINTS, items=ITEMS)
    return LoadedPlan(plan, source)
