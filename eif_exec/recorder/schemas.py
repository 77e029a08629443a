"""The JSON schemas of the recorder's channels (``jsonschema`` schema encoding).

Two families:

* ``foxglove.*``: Foxglove's own JSON Schemas of the well-known message types the recorder
  writes (``CompressedImage``, ``ImageAnnotations``, ``SceneUpdate``, ``FrameTransform``,
  ``Log``, ``CameraCalibration``), shipped verbatim in ``foxglove_schemas/`` (MIT, from the
  foxglove-sdk repository; ``SOURCE.txt`` names the commit) and written into the MCAP
  as they are. Foxglove recognises a channel by the schema *name* and reads its messages
  by its own definition of that name, so a copy of ours could only drift from it (it did:
  our hand-written ``ImageAnnotations`` had ``labels`` where Foxglove has ``texts``, and
  the tests validated against that copy). Bytes are base64 strings (``contentEncoding:
  base64``), times ``{sec, nsec}`` objects, enums integers. The official schemas allow
  fields they do not name and require fewer than the recorder writes; the tests hold the
  messages to more (no field Foxglove does not name, base64 that decodes).
* ``eif.*``: the executor's own events (``eif_exec.events``) as the JSON of
  ``event.model_dump(mode="json", exclude_none=True)``, derived from the pydantic models so
  they cannot drift from them. They are flattened for Foxglove's schema parser: no
  ``$ref``, no ``anyOf``; a field that may be ``None`` is simply left out of the message
  (and is not ``required``). Channels carrying several event kinds get one object schema
  with the union of their fields, ``kind`` as the discriminator.

Everything here is plain data read or built at import; :func:`schema_bytes` gives what goes
into the MCAP schema record.
"""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

from pydantic import BaseModel

from eif_exec.events import (
    CalibrationUpdated,
    DefectFound,
    DeviceFaulted,
    JobStateChanged,
    LogLine,
    ServoIteration,
    StepFinished,
    StepStarted,
)

Schema = dict[str, Any]

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

# --- foxglove messages: Foxglove's own schemas --------------------------------------------

FOXGLOVE_SCHEMA_DIR = resources.files("eif_exec.recorder") / "foxglove_schemas"
"""Foxglove's JSON Schemas, one ``<Type>.json`` per ``foxglove.<Type>``, with LICENSE and
SOURCE.txt (package data)."""

FOXGLOVE_TYPES = (
    "CompressedImage",
    "ImageAnnotations",
    "SceneUpdate",
    "FrameTransform",
    "Log",
    "CameraCalibration",
)
"""The ``foxglove.*`` types the recorder writes (each has its file in ``foxglove_schemas``)."""


def _official(name: str) -> Schema:
    schema: Schema = json.loads((FOXGLOVE_SCHEMA_DIR / f"{name}.json").read_text("utf-8"))
    if schema.get("title") != f"foxglove.{name}":
        raise ValueError(f"foxglove_schemas/{name}.json is not foxglove.{name}")
    return schema


def _enum(node: Schema) -> dict[str, int]:
    """A Foxglove enum (``oneOf`` of ``{title, const}``) as name -> value."""
    return {option["title"]: option["const"] for option in node["oneOf"]}


COMPRESSED_IMAGE: Schema = _official("CompressedImage")
IMAGE_ANNOTATIONS: Schema = _official("ImageAnnotations")
SCENE_UPDATE: Schema = _official("SceneUpdate")
FRAME_TRANSFORM: Schema = _official("FrameTransform")
LOG: Schema = _official("Log")
CAMERA_CALIBRATION: Schema = _official("CameraCalibration")

_ENTITY: Schema = SCENE_UPDATE["properties"]["entities"]["items"]

POINTS_TYPE = _enum(IMAGE_ANNOTATIONS["properties"]["points"]["items"]["properties"]["type"])
"""``foxglove.PointsAnnotationType``: POINTS 1, LINE_LOOP 2, LINE_STRIP 3, LINE_LIST 4."""
DELETION_TYPE = _enum(SCENE_UPDATE["properties"]["deletions"]["items"]["properties"]["type"])
LOG_LEVEL = _enum(LOG["properties"]["level"])
SCENE_ENTITY_PRIMITIVES = tuple(
    name
    for name, prop in _ENTITY["properties"].items()
    if prop.get("type") == "array" and prop["items"].get("title", "").endswith("Primitive")
)
"""The primitive arrays of a ``foxglove.SceneEntity`` (arrows, cubes, ..., models), every
one of which an entity carries (Foxglove requires them all)."""

# --- eif events --------------------------------------------------------------------------


def _resolve(node: Any, defs: dict[str, Any]) -> Any:
    """``node`` with ``$ref`` inlined, ``anyOf [X, null]`` reduced to ``X`` and pydantic's
    ``title``/``default`` annotations dropped."""
    if isinstance(node, list):
        return [_resolve(n, defs) for n in node]
    if not isinstance(node, dict):
        return node
    if "$ref" in node:
        return _resolve(defs[node["$ref"].rsplit("/", 1)[-1]], defs)
    if "anyOf" in node:
        options = [o for o in node["anyOf"] if o != {"type": "null"}]
        if len(options) != 1:
            raise ValueError(f"cannot flatten a union of {len(options)} types: {node}")
        merged = {k: v for k, v in node.items() if k not in ("anyOf", "default", "title")}
        merged.update(_resolve(options[0], defs))
        return merged
    out: dict[str, Any] = {}
    for key, value in node.items():
        if key in ("$defs", "default") or (key == "title" and isinstance(value, str)):
            continue
        if key == "properties":
            out[key] = {name: _resolve(p, defs) for name, p in value.items()}
        else:
            out[key] = _resolve(value, defs)
    return out


def event_schema(title: str, *models: type[BaseModel]) -> Schema:
    """One flat object schema for the JSON of ``models`` (``model_dump(mode="json",
    exclude_none=True)``): the union of their fields (which must agree where they share a
    name), required where every model requires it; ``kind`` lists the models' kinds.
    ``ValueError`` when two models give one field different types."""
    properties: dict[str, Schema] = {}
    required: set[str] | None = None
    kinds: list[str] = []
    descriptions: list[str] = []
    for model in models:
        raw = model.model_json_schema(mode="serialization")
        flat = _resolve(raw, raw.get("$defs", {}))
        kinds.append(flat["properties"]["kind"]["const"])
        doc = (model.__doc__ or "").strip().split("\n\n")[0]
        descriptions.append(f"{model.__name__}: {' '.join(doc.split())}" if doc else model.__name__)
        for name, prop in flat["properties"].items():
            if name == "kind":
                continue
            if name in properties and properties[name] != prop:
                raise ValueError(f"{title}: field {name!r} differs between event types")
            properties[name] = prop
        req = set(flat.get("required", ())) | {"kind"}
        required = req if required is None else required & req
    properties["kind"] = {"type": "string", "enum": kinds}
    return {
        "title": title,
        "description": "; ".join(descriptions),
        "type": "object",
        "properties": properties,
        "required": sorted(required or ()),
        "additionalProperties": False,
    }


STEP: Schema = event_schema("eif.StepEvent", StepStarted, StepFinished)
DEFECT: Schema = event_schema("eif.DefectFound", DefectFound)
SERVO: Schema = event_schema("eif.ServoIteration", ServoIteration)
CALIBRATION: Schema = event_schema("eif.CalibrationUpdated", CalibrationUpdated)
EVENT: Schema = event_schema(
    "eif.Event",
    JobStateChanged,
    StepStarted,
    StepFinished,
    ServoIteration,
    DefectFound,
    CalibrationUpdated,
    DeviceFaulted,
    LogLine,
)

SCHEMAS: dict[str, Schema] = {
    s["title"]: s
    for s in (
        COMPRESSED_IMAGE,
        IMAGE_ANNOTATIONS,
        SCENE_UPDATE,
        FRAME_TRANSFORM,
        LOG,
        CAMERA_CALIBRATION,
        STEP,
        DEFECT,
        SERVO,
        CALIBRATION,
        EVENT,
    )
}
"""Every schema the recorder writes, by MCAP schema name (its ``title``)."""


@cache
def schema_bytes(name: str) -> bytes:
    """The schema record data for ``name`` (compact JSON); ``KeyError`` when unknown."""
    return json.dumps(SCHEMAS[name], separators=(",", ":")).encode()
