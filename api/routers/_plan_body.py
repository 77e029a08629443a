"""The documented request body of ``POST /jobs`` and ``POST /plans/validate``."""

from __future__ import annotations

from typing import Annotated, Any

from api._fastapi import Query
from eif_exec.sources import FORMATS, Format

EXAMPLE = """version: 1
name: two
board: {studs: [16, 16]}
bricks:
  - {type: 2x4, at: [6, 5, 1]}
  - {type: 2x4, at: [5, 6, 2], rot: 90}
"""

PLAN_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "description": "A plan: YAML, JSON (the YAML plan's data, or a lab task: detected), "
        "or an uploaded file of any importable format (BrickGPT and LDraw text come this "
        "way). Any other content type, text/plain included, is a 415.",
        "content": {
            "application/yaml": {"schema": {"type": "string"}, "example": EXAMPLE},
            "application/json": {"schema": {"type": "object"}},
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["file"],
                    "properties": {
                        "file": {"type": "string", "format": "binary"},
                        "format": {"type": "string", "enum": list(FORMATS)},
                    },
                }
            },
        },
    }
}

FormatQuery = Annotated[
    Format | None,
    Query(alias="format", description="source format (default: detected from the body)"),
]
