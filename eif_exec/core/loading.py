"""Loading what a person writes: YAML text to a validated pydantic model, every problem
reported at ``FILE:LINE:COL`` in words the author understands.

Every config and the plan language go through here: ``StrictModel`` is their one base
(unknown keys are errors, values frozen), ``load_model``/``load_model_file`` read and
validate a document, and ``translate_errors`` turns pydantic's error list into
``SourceIssue``s pointing at the key or value at fault. An unknown key names the keys its
section takes, found by walking the model along the error's path, through unions
(a member named by its class, as pydantic's smart unions do) and discriminated unions (a
member named by its tag value, e.g. ``tool: {type: modbus}``).
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping
from pathlib import Path as FsPath
from typing import Any, Literal, TypeVar, get_args, get_origin

from pydantic import BaseModel, ConfigDict, ValidationError
from pydantic_core import ErrorDetails

from eif_exec.core.errors import ConfigError, SourceError, SourceIssue, SourcePos
from eif_exec.core.gcpause import paused_gc
from eif_exec.core.source import Path, SourceMap
from eif_exec.core.yamlsrc import parse_yaml

M = TypeVar("M", bound=BaseModel)


class StrictModel(BaseModel):
    """The base of everything a person writes: an unknown key is an error, values are
    frozen once read."""

    model_config = ConfigDict(extra="forbid", frozen=True)


def read_text(
    path: str | FsPath,
    shown: str | None = None,
    at: SourcePos | None = None,
    error: type[SourceError] = ConfigError,
    kind: str = "file",
) -> str:
    """A text file's contents, or ``error`` at ``at`` (default: the file's first line)
    saying why it cannot be read; ``shown`` is the name the message uses, ``kind`` what
    the file should have been ("plan file")."""
    name = str(path)
    shown = name if shown is None else shown
    at = at or SourcePos(name, 1, 1)
    try:
        return FsPath(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        msg = f"file {shown!r} does not exist"
    except IsADirectoryError:
        msg = f"{shown!r} is a folder, not a {kind}"
    except UnicodeDecodeError as exc:
        msg = f"{shown!r} is not UTF-8 text ({exc.reason} at byte {exc.start})"
    except OSError as exc:
        msg = f"cannot read {shown!r}: {exc.strerror}"
    raise error.at(at.file, at.line, at.column, msg)


def load_model(text: str, file: str, model: type[M]) -> M:
    """A YAML document validated as ``model``; ``ConfigError`` with positions otherwise."""
    with paused_gc():
        data, source = parse_yaml(text, file)
    return validate_model(data, source, model)


def load_model_file(path: str | FsPath, model: type[M]) -> M:
    """``load_model`` of a file; an unreadable file is a ``ConfigError`` too."""
    return load_model(read_text(path), str(path), model)


def validate_model(
    data: Any,
    source: SourceMap,
    model: type[M],
    error: type[SourceError] = ConfigError,
    hints: Mapping[str, str] | None = None,
    items: Mapping[str, str] | None = None,
) -> M:
    """Already parsed ``data`` validated as ``model``, issues at the positions in
    ``source`` (``hints``, ``items``: see ``translate_errors``)."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        document = "plan" if error is not ConfigError and items else "document"
        issues = translate_errors(exc.errors(), data, source, model, hints, items, document)
        raise error(issues) from None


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


def _tags(model: type[BaseModel]) -> set[object]:
    """What names ``model`` as a union member in an error's ``loc``: its class name, and
    the values of its ``Literal`` fields (a discriminated union's tag)."""
    tags: set[object] = {model.__name__}
    for field in model.model_fields.values():
        if get_origin(field.annotation) is Literal:
            tags.update(get_args(field.annotation))
    return tags


def model_at(root: type[BaseModel], loc: tuple[int | str, ...]) -> type[BaseModel] | None:
    """The model whose keys are at ``loc`` (None where a union leaves it open)."""
    models: list[type[BaseModel]] = [root]
    for elem in loc:
        if isinstance(elem, int):
            continue
        fields = [m.model_fields[elem] for m in models if elem in m.model_fields]
        if fields:
            models = list(dict.fromkeys(m for f in fields for m in _models_in(f.annotation)))
            continue
        tagged = [m for m in models if elem in _tags(m)]
        if tagged:
            models = tagged[:1]
        # anything else (a dict key, a validator's name) leaves the candidates as they are
    return models[0] if len(models) == 1 else None


def label(path: Path, root: str = "plan") -> str:
    """``path`` as an author reads it: ``bricks[2].at`` (``root`` for the document)."""
    parts: list[str] = []
    for p in path:
        if isinstance(p, int):
            parts.append(f"[{p}]")
        else:
            parts.append(("." if parts else "") + str(p))
    return "".join(parts) or root


def _field(path: Path) -> str | None:
    for p in reversed(path):
        if isinstance(p, str):
            return p
    return None


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def translate_errors(
    errors: list[ErrorDetails],
    data: Any,
    source: SourceMap,
    root: type[BaseModel],
    hints: Mapping[str, str] | None = None,
    items: Mapping[str, str] | None = None,
    document: str = "document",
) -> list[SourceIssue]:
    """Issues, one per faulty place, from pydantic's error list.

    ``hints``: field name -> what a value of it looks like ("expected 0 or 90"), used in
    place of pydantic's wording; ``items``: list field name -> what each of its entries is,
    for an entry that is not a mapping; ``document``: what the whole document is called
    in a message about it.
    """
    by_path: dict[Path, list[ErrorDetails]] = {}
    issues: list[SourceIssue] = []
    for err in errors:
        loc = tuple(err["loc"])
        kind = err["type"]
        if kind == "extra_forbidden":
            path = data_path(loc, data)
            model = model_at(root, loc[:-1])
            allowed = ", ".join(model.model_fields) if model is not None else ""
            msg = f"unknown key {loc[-1]!r}" + (f"; expected one of: {allowed}" if allowed else "")
            issues.append(SourceIssue(source.key(path), msg))
        elif kind == "missing" and not isinstance(loc[-1], int):
            path = data_path(loc[:-1], data)
            issues.append(SourceIssue(source.value(path), f"missing required key {loc[-1]!r}"))
        else:
            path = data_path(loc, data)
            by_path.setdefault(path, []).append(err)
    for path, errs in by_path.items():
        message = _message(path, errs, hints or {}, items or {}, document)
        issues.append(SourceIssue(source.value(path), message))
    return issues


def _message(
    path: Path,
    errs: list[ErrorDetails],
    hints: Mapping[str, str],
    items: Mapping[str, str],
    root_label: str,
) -> str:
    where = label(path, root_label)
    values = [e for e in errs if e["type"] == "value_error"]
    if values:
        return str(values[0]["msg"]).removeprefix("Value error, ")
    field = _field(path)
    got = _show(errs[0].get("input"))
    if field is not None and field in hints and path and not isinstance(path[-1], int):
        return f"{where}: {hints[field]}, got {got}"
    if any(e["type"] in ("model_type", "model_attributes_type", "dict_type") for e in errs):
        if field is not None and field in items and isinstance(path[-1], int):
            return f"{where}: expected {items[field]}, got {got}"
        return f"{where}: expected a mapping, got {got}"
    msgs = list(dict.fromkeys(str(e["msg"]) for e in errs))
    return f"{where}: " + " or ".join(m[0].lower() + m[1:] for m in msgs) + f", got {got}"
