"""Foxglove's own JSON Schemas as the tests' oracle for every ``foxglove.*`` message.

The schemas are the files the recorder ships (``eif_exec/recorder/foxglove_schemas``),
read here by path rather than through ``eif_exec.recorder.schemas``, so a check does not
depend on the code it checks; ``test_schemas`` holds those files to Foxglove's published
ones (the sha256 in their ``SOURCE.txt``, and byte for byte to
``../shared/datasets/foxglove-schemas`` where that folder is present). CI, without the
shared folder, still checks every message against them.

Foxglove's schemas allow fields they do not name (a misspelt field is silently ignored by
the panels) and leave base64 unchecked (``contentEncoding`` is an annotation); ``check``
refuses both, and checks what a schema cannot say: colours in 0..1, unit quaternions, a
calibrated camera matrix.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
from collections import Counter
from collections.abc import Iterator
from functools import cache
from pathlib import Path
from typing import Any

import jsonschema
from jsonschema import ValidationError

from eif_exec.recorder import Recording

SCHEMA_DIR = Path(__file__).resolve().parents[3] / "eif_exec" / "recorder" / "foxglove_schemas"


def official(name: str) -> dict[str, Any]:
    """Foxglove's schema of ``foxglove.<Type>`` (``name`` with or without the prefix)."""
    short = name.removeprefix("foxglove.")
    schema: dict[str, Any] = json.loads((SCHEMA_DIR / f"{short}.json").read_text("utf-8"))
    return schema


def _closed(node: Any) -> Any:
    """``node`` with ``additionalProperties: false`` on every object that lists properties."""
    if isinstance(node, list):
        return [_closed(n) for n in node]
    if not isinstance(node, dict):
        return node
    out = {k: _closed(v) for k, v in node.items()}
    if node.get("type") == "object" and "properties" in node:
        out.setdefault("additionalProperties", False)
    return out


def _content_encoding(
    validator: Any, encoding: str, instance: Any, schema: dict[str, Any]
) -> Iterator[ValidationError]:
    if encoding == "base64" and isinstance(instance, str):
        try:
            base64.b64decode(instance, validate=True)
        except (binascii.Error, ValueError) as exc:
            yield ValidationError(f"not base64: {exc}")


_Validator = jsonschema.validators.extend(  # type: ignore[no-untyped-call]
    jsonschema.Draft202012Validator, {"contentEncoding": _content_encoding}
)


@cache
def _validator(name: str) -> Any:
    schema = _closed(official(name))
    jsonschema.Draft202012Validator.check_schema(schema)
    return _Validator(schema)


def _semantic(node: Any, where: str) -> Iterator[str]:
    if isinstance(node, list):
        for i, n in enumerate(node):
            yield from _semantic(n, f"{where}[{i}]")
        return
    if not isinstance(node, dict):
        return
    if set(node) == {"r", "g", "b", "a"} and not all(0.0 <= node[c] <= 1.0 for c in "rgba"):
        yield f"{where}: colour outside 0..1: {node}"
    for key in ("rotation", "orientation"):
        q = node.get(key)
        if isinstance(q, dict) and set(q) == {"x", "y", "z", "w"}:
            norm = math.sqrt(sum(q[c] ** 2 for c in "xyzw"))
            if abs(norm - 1.0) > 1e-9:
                yield f"{where}.{key}: not a unit quaternion (norm {norm})"
    for key, value in node.items():
        yield from _semantic(value, f"{where}.{key}")


def problems(name: str, message: dict[str, Any]) -> list[str]:
    """Why ``message`` is not a ``name`` message Foxglove renders as written (empty: it is)."""
    found = [
        f"/{'/'.join(map(str, e.absolute_path))}: {e.message}"
        for e in _validator(name).iter_errors(message)
    ]
    found += list(_semantic(message, ""))
    if name == "foxglove.CameraCalibration" and not message["K"][0] > 0:
        found.append("K[0] = 0: Foxglove treats the camera as uncalibrated")
    return found


def check(name: str, message: dict[str, Any]) -> None:
    """``AssertionError`` listing every problem of ``message`` as a ``name`` message."""
    found = problems(name, message)
    assert not found, f"{name}: " + "; ".join(found)


def check_recording(recording: Recording) -> Counter[str]:
    """Check every ``foxglove.*`` message of ``recording``, message by message, and that the
    schema record of each such channel is Foxglove's schema; the count checked per topic."""
    checked: Counter[str] = Counter()
    for name, (encoding, data) in recording.schemas.items():
        if name.startswith("foxglove."):
            assert encoding == "jsonschema"
            assert json.loads(data) == official(name), f"{name}: not Foxglove's schema"
    bad: list[str] = []
    for m in recording.messages:
        if m.schema.startswith("foxglove."):
            bad += [f"{m.topic} @{m.log_time_ns}: {p}" for p in problems(m.schema, m.json())]
            checked[m.topic] += 1
    assert not bad, f"{len(bad)} problem(s), first: " + "; ".join(bad[:5])
    return checked
