"""The recorder's schemas: valid JSON Schemas, Foxglove's own files for ``foxglove.*``
(checked against their published digests and the shared reference copy), events derived
from the pydantic models."""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Literal

import jsonschema
import pytest
from pydantic import BaseModel

from eif_exec.events import DefectFound, LogLine, StepFinished, StepStarted
from eif_exec.recorder.schemas import (
    EVENT,
    FOXGLOVE_TYPES,
    POINTS_TYPE,
    SCENE_ENTITY_PRIMITIVES,
    SCHEMAS,
    STEP,
    event_schema,
    schema_bytes,
)
from tests.eif_exec.recorder.foxglove_check import SCHEMA_DIR, official


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_schemas_are_valid_json_schemas_named_by_title(name: str) -> None:
    schema = json.loads(schema_bytes(name))
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["title"] == name
    assert "$ref" not in schema_bytes(name).decode()
    assert "anyOf" not in schema_bytes(name).decode()


def test_foxglove_schemas_are_foxglove_own() -> None:
    for short in FOXGLOVE_TYPES:
        name = f"foxglove.{short}"
        assert SCHEMAS[name] == official(name)
        assert json.loads(schema_bytes(name)) == official(name)
    assert list(SCHEMAS["foxglove.ImageAnnotations"]["properties"]) == [
        "timestamp",
        "circles",
        "points",
        "texts",
        "metadata",
    ]
    data = SCHEMAS["foxglove.CompressedImage"]["properties"]["data"]
    assert data["contentEncoding"] == "base64"
    assert POINTS_TYPE == {
        "UNKNOWN": 0,
        "POINTS": 1,
        "LINE_LOOP": 2,
        "LINE_STRIP": 3,
        "LINE_LIST": 4,
    }
    assert SCENE_ENTITY_PRIMITIVES[1] == "cubes"
    assert len(SCENE_ENTITY_PRIMITIVES) == 8


def test_the_shipped_foxglove_schemas_are_the_published_files() -> None:
    """Each file's sha256 is the one ``SOURCE.txt`` gives for Foxglove's published file."""
    source = (SCHEMA_DIR / "SOURCE.txt").read_text(encoding="utf-8")
    listed: dict[str, str] = {}
    for line in source.splitlines():
        if line.endswith(".json"):
            digest, name = line.split()
            listed[name] = digest
    assert set(listed) == {f"{t}.json" for t in FOXGLOVE_TYPES}
    for name, digest in listed.items():
        assert hashlib.sha256((SCHEMA_DIR / name).read_bytes()).hexdigest() == digest, name
    assert "MIT License" in (SCHEMA_DIR / "LICENSE").read_text(encoding="utf-8")


def test_the_shipped_foxglove_schemas_match_the_shared_reference(datasets: Path) -> None:
    shared = datasets / "foxglove-schemas"
    for short in FOXGLOVE_TYPES:
        assert (SCHEMA_DIR / f"{short}.json").read_bytes() == (
            shared / f"{short}.json"
        ).read_bytes(), short
    (commit,) = re.findall(r"\b[0-9a-f]{40}\b", (shared / "SOURCE.txt").read_text("utf-8"))
    assert commit in (SCHEMA_DIR / "SOURCE.txt").read_text(encoding="utf-8")


def test_event_schemas_accept_the_events_json_without_nulls() -> None:
    started = StepStarted(job_id="j", step_id="b1/peek", index=0, step_kind="peek", brick="b1")
    finished = StepFinished(
        job_id="j",
        step_id="b1/peek",
        index=0,
        step_kind="peek",
        brick="b1",
        ok=False,
        error="no pair",
        cursor=1,
    )
    step = jsonschema.Draft202012Validator(STEP)
    for event in (started, finished):
        step.validate(event.model_dump(mode="json", exclude_none=True))
    with pytest.raises(jsonschema.ValidationError):
        step.validate(finished.model_dump(mode="json"))  # "offset": null is not in the schema
    with pytest.raises(jsonschema.ValidationError):
        step.validate(LogLine(job_id="j", message="x").model_dump(mode="json"))
    jsonschema.validate(LogLine(job_id="j", message="x").model_dump(mode="json"), EVENT)
    defect = DefectFound(
        job_id="j",
        defect_id="d",
        defect_kind="loose",
        brick="b1",
        step_id="b1/inspect",
        action="pause",
        frame_jpeg=b"jpeg",
    )
    jsonschema.validate(
        defect.model_dump(mode="json", exclude_none=True), SCHEMAS["eif.DefectFound"]
    )


def test_event_schema_refuses_conflicting_fields() -> None:
    class A(BaseModel):
        kind: Literal["a"] = "a"
        x: int

    class B(BaseModel):
        kind: Literal["b"] = "b"
        x: str

    assert event_schema("t", A)["required"] == ["kind", "x"]
    with pytest.raises(ValueError, match="field 'x' differs"):
        event_schema("t", A, B)
