"""JSON read with the limits YAML plans have: nesting at most ``yamlsrc.MAX_DEPTH`` deep and
numbers of at most ``MAX_NUMBER_CHARS`` characters, each breach a ``PlanError`` at its line
and column (never a ``RecursionError`` from a body nested a million deep, or Python's
4300-digit ``ValueError``).

The nesting is measured before ``json.loads`` by one pass over the brackets (strings
skipped, in C by the regular expression); numbers are checked by ``json``'s own hooks.
"""

from __future__ import annotations

import json
import re
from typing import Any

from eif_exec.core.errors import PlanError
from eif_exec.core.yamlsrc import MAX_DEPTH

MAX_NUMBER_CHARS = 40
"""A plan's numbers are studs, millimetres and degrees: 40 characters is generous."""

_TOKENS = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}]', re.S)


def _where(text: str, offset: int) -> tuple[int, int]:
    line = text.count("\n", 0, offset) + 1
    return line, offset - (text.rfind("\n", 0, offset) + 1) + 1


def loads(text: str, name: str) -> Any:
    """``json.loads(text)`` within the limits (``PlanError`` at the place otherwise, and for
    invalid JSON)."""
    depth = 0
    for m in _TOKENS.finditer(text):
        ch = m.group()[0]
        if ch in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                line, col = _where(text, m.start())
                raise PlanError.at(name, line, col, f"JSON nests deeper than {MAX_DEPTH} levels")
        elif ch in "]}":
            depth -= 1

    def number(kind: str) -> Any:
        def parse(s: str) -> Any:
            if len(s) > MAX_NUMBER_CHARS:
                at = text.find(s)
                line, col = _where(text, max(at, 0))
                raise PlanError.at(
                    name, line, col,
                    f"a number of {len(s)} characters (at most {MAX_NUMBER_CHARS})",
                )  # fmt: skip
            return int(s) if kind == "int" else float(s)

        return parse

    try:
        return json.loads(text, parse_int=number("int"), parse_float=number("float"))
    except json.JSONDecodeError as exc:
        raise PlanError.at(name, exc.lineno, exc.colno, f"invalid JSON: {exc.msg}") from None
    except RecursionError:  # pragma: no cover - the scan above bounds the depth
        raise PlanError.at(name, 1, 1, f"JSON nests deeper than {MAX_DEPTH} levels") from None
