"""Reading plans: YAML text to a validated ``Plan`` with the position of every part.

Pydantic's errors are turned into ``FILE:LINE:COL: message`` issues pointing at the key or
value at fault, in words a plan author understands.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any, TypeVar, get_args

from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

from eif_exec.errors import ConfigError, PlanError, PlanIssue, SourcePos
from eif_exec.gcpause import paused_gc
from eif_exec.plan.model import (
    Brick,
    Include,
    Plan,
    Repeat,
)
from eif_exec.plan.source import Path, SourceMap
from eif_exec.plan.yamlsrc import parse_yaml


@dataclass(frozen=True)
class LoadedPlan:
    """A plan that passed the schema, with where its parts came from."""

    plan: Plan
    source: SourceMap


_TAG_MODELS: dict[str, type[BaseModel]] = {"Brick": Brick, "Repeat": Repeat, "Include": Include}

_HINTS = {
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


def parse_plan(text: str, file: str) -> LoadedPlan:
    """Parse and schema-check one plan document (no includes are read)."""
    with paused_gc():
        data, source = parse_yaml(text, file)
        return validate_data(data, source)


def load_plan_file(path: str | FsPath) -> LoadedPlan:
    """Read and schema-check a plan file; an unreadable file is a ``PlanError`` too."""
    name = str(path)
    return parse_plan(read_text(name, name, SourcePos(name, 1, 1)), name)


def read_text(path: str, shown: str, at: SourcePos) -> str:
    """A text file's contents, or a ``PlanError`` at ``at`` saying why it cannot be read."""
    try:
        return FsPath(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        msg = f"file {shown!r} does not exist"
    except IsADirectoryError:
        msg = f"{shown!r} is a folder, not a plan file"
    except UnicodeDecodeError as exc:
        msg = f"{shown!r} is not UTF-8 text ({exc.reason} at byte {exc.start})"
    except OSError as exc:
        msg = f"cannot read {shown!r}: {exc.strerror}"
    raise PlanError.at(at.file, at.line, at.column, msg)


def validate_data(data: Any, source: SourceMap) -> LoadedPlan:
    """Schema-check already parsed data, reporting issues at the positions in ``source``."""
    if not isinstance(data, dict):
        pos = source.value(())
        raise PlanError.at(pos.file, pos.line, pos.column, "a plan is a mapping with 'version: 1'")
    try:
        plan = Plan.model_validate(data)
    except ValidationError as exc:
        raise PlanError(translate_errors(exc.errors(), data, source)) from None
    return LoadedPlan(plan, source)


def data_path(loc: tuple[int | str, ...], data: Any) -> Path:
    """The part of a pydantic ``loc`` that exists in ``data`` (union tags and keys a
    default filled in are skipped)."""
    path: list[Hashable] = []
    cur = data
    for elem in loc:
        in_map = isinstance(cur, dict) and isinstance(elem, str) and elem in cur
        if in_map or (isinstance(cur, list) and isinstance(elem, int) and 0 <= elem < len(cur)):
            cur = cur[elem]
            path.append(elem)
    return tuple(path)


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    """The pydantic models an annotation can hold (through unions, lists, Annotated...)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for arg in get_args(annotation) for m in _models_in(arg)]


def _model_at(root: type[BaseModel], loc: tuple[int | str, ...]) -> type[BaseModel] | None:
    """The model whose keys are at ``loc`` (None where a union leaves it open)."""
    model: type[BaseModel] | None = root
    for elem in loc:
        if isinstance(elem, int):
            continue
        if elem in _TAG_MODELS:
            model = _TAG_MODELS[elem]
        elif model is not None:
            field = model.model_fields.get(elem)
            found = _models_in(field.annotation) if field is not None else []
            model = found[0] if len(found) == 1 else None
    return model


def _label(path: Path) -> str:
    parts: list[str] = []
    for p in path:
        if isinstance(p, int):
            parts.append(f"[{p}]")
        else:
            parts.append(("." if parts else "") + str(p))
    return "".join(parts) or "plan"


def _field(path: Path) -> str | None:
    for p in reversed(path):
        if isinstance(p, str):
            return p
    return None


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def translate_errors(
    errors: list[ErrorDetails], data: Any, source: SourceMap, root: type[BaseModel] = Plan
) -> list[PlanIssue]:
    """Plan issues, one per faulty place, from pydantic's error list."""
    by_path: dict[Path, list[ErrorDetails]] = {}
    issues: list[PlanIssue] = []
    for err in errors:
        loc = tuple(err["loc"])
        kind = err["type"]
        if kind == "extra_forbidden":
            path = data_path(loc, data)
            model = _model_at(root, loc[:-1])
            allowed = ", ".join(model.model_fields) if model is not None else ""
            msg = f"unknown key {loc[-1]!r}" + (f"; expected one of: {allowed}" if allowed else "")
            issues.append(PlanIssue(source.key(path), msg))
        elif kind == "missing" and not isinstance(loc[-1], int):
            path = data_path(loc[:-1], data)
            issues.append(PlanIssue(source.value(path), f"missing required key {loc[-1]!r}"))
        else:
            path = data_path(loc, data)
            by_path.setdefault(path, []).append(err)
    for path, errs in by_path.items():
        issues.append(PlanIssue(source.value(path), _message(path, errs)))
    return issues


def _message(path: Path, errs: list[ErrorDetails]) -> str:
    label = _label(path)
    values = [e for e in errs if e["type"] == "value_error"]
    if values:
        return str(values[0]["msg"]).removeprefix("Value error, ")
    field = _field(path)
    got = _show(errs[0].get("input"))
    if field in _HINTS and path and not isinstance(path[-1], int):
        return f"{label}: {_HINTS[field]}, got {got}"
    if any(e["type"] in ("model_type", "model_attributes_type", "dict_type") for e in errs):
        if field in ("bricks", "existing", "items") and isinstance(path[-1], int):
            return f"{label}: expected a brick (type, at), a repeat block or an include, got {got}"
        return f"{label}: expected a mapping, got {got}"
    msgs = list(dict.fromkeys(str(e["msg"]) for e in errs))
    return f"{label}: " + " or ".join(m[0].lower() + m[1:] for m in msgs) + f", got {got}"


M = TypeVar("M", bound=BaseModel)


def load_model(text: str, file: str, model: type[M]) -> M:
    """A YAML document validated as ``model``; ``ConfigError`` with positions otherwise."""
    with paused_gc():
        data, source = parse_yaml(text, file)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(translate_errors(exc.errors(), data, source, model)) from None
