"""What every importer shares: an imported brick and the plan built from a list of them."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from pydantic import JsonValue

from eif_exec.core.bricks import brick_type
from eif_exec.core.errors import PlanError, SourcePos
from eif_exec.core.source import SourceMap
from eif_exec.plan.loader import LoadedPlan, validate_data
from eif_exec.plan.model import Color

STANDARD_PLATES = ((32, 32), (48, 48))


@dataclass(frozen=True)
class ImportedBrick:
    """A brick read from a foreign format, with the source line it came from.

    ``x``, ``y`` are the stud of its minimum corner on the board, ``layer`` counts from 1
    (on the plate), ``type`` is a library name and ``rot`` 0 or 90 as in the plan language.
    """

    type: str
    x: int
    y: int
    layer: int
    rot: int
    pos: SourcePos
    color: Color | None = None
    id: str | None = None
    stock: str | None = None
    grasp: int | None = None
    meta: dict[str, JsonValue] | None = None

    def as_item(self) -> dict[str, Any]:
        item: dict[str, Any] = {"type": self.type, "at": [self.x, self.y, self.layer]}
        if self.rot:
            item["rot"] = self.rot
        for key in ("id", "color", "stock", "grasp", "meta"):
            value = getattr(self, key)
            if value is not None:
                item[key] = value
        return item


def fitting_board(bricks: Iterable[ImportedBrick]) -> tuple[int, int]:
    """The smallest standard plate that holds every brick, else the bricks' own extent."""
    max_x = max_y = 1
    for b in bricks:
        sx, sy = brick_type(b.type).size(b.rot)
        max_x, max_y = max(max_x, b.x + sx), max(max_y, b.y + sy)
    for w, h in STANDARD_PLATES:
        if max_x <= w and max_y <= h:
            return (w, h)
    return (max_x, max_y)


def loaded_plan(
    file: str,
    bricks: Sequence[ImportedBrick],
    *,
    name: str | None = None,
    existing: Sequence[ImportedBrick] = (),
    header: dict[str, Any] | None = None,
) -> LoadedPlan:
    """A schema-checked plan of ``bricks`` whose positions point into the source file.

    ``header`` holds further top-level plan keys (``board``, ``stock``, ``description``...);
    without a board the smallest standard plate that holds the model is used.
    """
    if not bricks and not existing:
        raise PlanError.at(file, 1, 1, "no bricks found")
    data: dict[str, Any] = {"version": 1}
    if name:
        data["name"] = name
    data.update(header or {})
    data.setdefault("board", {"studs": list(fitting_board([*existing, *bricks]))})
    source = SourceMap(file)
    source.record((), SourcePos(file, 1, 1))
    for key, group in (("existing", existing), ("bricks", bricks)):
        if group:
            data[key] = [b.as_item() for b in group]
            source.record((key,), group[0].pos)
            for i, b in enumerate(group):
                source.record((key, i), b.pos)
    return validate_data(data, source)
