"""The plan language (``version: 1``) as pydantic models.

These are exactly what a person writes: every model forbids unknown keys and every field
carries its range, so a typo is an error at its line. ``eif-exec schema`` emits the JSON
Schema of ``Plan`` for editors.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    Discriminator,
    Field,
    JsonValue,
    StrictInt,
    Tag,
    field_validator,
)

from eif_exec.core.bricks import known_types, library
from eif_exec.core.geometry import Pose
from eif_exec.core.loading import StrictModel

GRID_LIMIT = 100_000

GridInt = Annotated[int, Field(ge=-GRID_LIMIT, le=GRID_LIMIT)]
Studs = Annotated[int, Field(ge=1, le=4096, description="a size in studs")]
Rot = Literal[0, 90]
Grasp = Literal["start", "end"] | Annotated[int, Field(ge=0, le=64)]
Inspect = Literal["full", "position", "none"]
Color = (
    Annotated[str, Field(min_length=1, max_length=64, description="a colour name or #rrggbb")]
    | Annotated[StrictInt, Field(ge=0, le=100_000, description="an LDraw colour code")]
    | Annotated[list[StrictInt | float], Field(min_length=3, max_length=4, description="RGB(A)")]
)
Id = Annotated[str, Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9_.:\-/]+$")]
Meta = dict[Annotated[str, Field(max_length=64)], JsonValue]


class Board(StrictModel):
    """The assembly plate."""

    studs: tuple[Studs, Studs] = Field(
        default=(32, 32), description="plate size in studs along board x and y"
    )
    pose: Pose = Field(
        default_factory=Pose,
        description="nominal pose of the board frame (corner of stud 0,0) in the robot frame; "
        "a cell config's calibration overrides it",
    )


class StockSlot(StrictModel):
    """A brick waiting on the storage plate (or, in a disassembly, a free place for one)."""

    id: Id | None = None
    type: str
    at: tuple[GridInt, GridInt, GridInt] = Field(description="[x, y, layer] on the storage plate")
    rot: Rot = 0

    @field_validator("type")
    @classmethod
    def _known_type(cls, v: str) -> str:
        return _check_type(v)


class Stock(StrictModel):
    """Where bricks are picked from (assembly) or put down (disassembly).

    Without ``slots`` or ``stations`` the compiler lays the plan's bricks out on the storage
    plate itself, column by column, ``gap`` studs apart. A slot holds one brick; a station
    is refilled after every pick, so any number of bricks of its type come from it.
    """

    studs: tuple[Studs, Studs] = (32, 32)
    pose: Pose = Field(
        default_factory=lambda: Pose(y_mm=-300.0),
        description="nominal pose of the storage plate's board frame in the robot frame",
    )
    gap: Annotated[int, Field(ge=0, le=16)] = 2
    slots: list[StockSlot] | None = None
    stations: list[StockSlot] | None = Field(
        default=None,
        description="places refilled as they are used (dispensers, the lab's stations): a "
        "brick of its type is picked from a station again and again",
    )


class Defaults(StrictModel):
    """Values for brick fields a brick leaves out."""

    rot: Rot = 0
    color: Color | None = None
    grasp: Grasp = "start"
    inspect: Inspect = "full"


def _check_type(v: str) -> str:
    if v not in library():
        raise ValueError(f"brick type {v!r} is unknown; known types: {known_types()}")
    return v


class Brick(StrictModel):
    """One brick: its type, the stud of its minimum corner and its layer."""

    type: str = Field(description="brick type, e.g. 2x4 (2 studs along x, 4 along y at rot 0)")
    at: tuple[GridInt, GridInt, GridInt] = Field(
        description="[x, y, layer]: stud of the minimum corner, layer 1 = on the plate"
    )
    rot: Rot | None = None
    id: Id | None = None
    color: Color | None = None
    grasp: Grasp | None = Field(
        default=None, description="knob pair the tool engages: start, end or a pair index"
    )
    inspect: Inspect | None = None
    stock: Id | None = Field(default=None, description="id of the stock slot to pick it from")
    meta: Meta | None = Field(
        default=None, description="free annotations (e.g. a planner's fields), kept on export"
    )

    @field_validator("type")
    @classmethod
    def _known_type(cls, v: str) -> str:
        return _check_type(v)


class Repeat(StrictModel):
    """``count`` copies of ``items``, copy k shifted by k times ``offset``."""

    repeat: Annotated[int, Field(ge=1, le=10_000, description="number of copies")]
    offset: tuple[GridInt, GridInt, GridInt] = Field(description="[dx, dy, dlayer] per copy")
    items: list[Item] = Field(min_length=1)


class Include(StrictModel):
    """The bricks of another plan file, shifted by ``offset``."""

    include: Annotated[str, Field(min_length=1, max_length=1024, description="plan file path")]
    offset: tuple[GridInt, GridInt, GridInt] = (0, 0, 0)
    prefix: Id | None = Field(default=None, description="prefix for the included bricks' ids")


ITEM_TAGS = frozenset({"Brick", "Repeat", "Include"})


def _item_kind(v: Any) -> str:
    if isinstance(v, dict):
        if "repeat" in v:
            return "Repeat"
        if "include" in v:
            return "Include"
        return "Brick"
    if isinstance(v, Repeat):
        return "Repeat"
    if isinstance(v, Include):
        return "Include"
    return "Brick"


Item = Annotated[
    Annotated[Brick, Tag("Brick")]
    | Annotated[Repeat, Tag("Repeat")]
    | Annotated[Include, Tag("Include")],
    Discriminator(_item_kind),
]


class Plan(StrictModel):
    """A build plan. Of a file that is included, only ``bricks`` and ``defaults`` count."""

    version: Literal[1] = Field(description="plan language version")
    name: Annotated[str, Field(max_length=200)] | None = None
    description: Annotated[str, Field(max_length=10_000)] | None = None
    mode: Literal["assemble", "disassemble"] = "assemble"
    order: Literal["plan", "auto"] = Field(
        default="plan",
        description="plan: keep the written order; auto: bottom-up (top-down to disassemble), "
        "short travel",
    )
    board: Board = Field(default_factory=Board)
    stock: Stock = Field(default_factory=Stock)
    defaults: Defaults = Field(default_factory=Defaults)
    existing: list[Item] = Field(
        default_factory=list,
        description="bricks in place when the job starts: the structure a build continues or "
        "a disassembly takes apart",
    )
    meta: Meta | None = Field(
        default=None, description="free annotations (e.g. an importer's), kept on export"
    )
    bricks: list[Item] = Field(
        default_factory=list,
        description="assemble: bricks to place, in order; disassemble: bricks to remove, in "
        "order (default: all of existing, top-down)",
    )


Repeat.model_rebuild()
