"""The brick library and brick-local geometry: footprints, knob pairs, inspection targets.

A brick type ``AxB`` has A studs along board x and B along y at ``rot`` 0 (A <= B); at rot
90 the two swap. The library itself is data (``data/bricks.json``).

Knob pairs are what the EiF tool engages and what the camera servos on: two adjacent knobs.
For a 1-wide brick they lie along its length (pair ``k`` = studs k and k+1); for a 2-wide
brick they lie across its width (pair ``k`` = the two studs of row k). A 1x1 brick has no
pair.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cache
from importlib import resources

Cell = tuple[int, int]


@dataclass(frozen=True)
class BrickType:
    """One brick shape of the library."""

    name: str
    studs_x: int
    studs_y: int
    ldraw: str
    lab_ids: tuple[int, ...]
    title: str
    pair_count: int = field(init=False)
    """How many knob pairs the brick offers (0 for a 1x1)."""

    pair_offsets: dict[int, tuple[tuple[Cell, Cell], ...]] = field(init=False, repr=False)
    """Per rot, the board offsets (from the brick's corner) of each knob pair's two studs."""

    def __post_init__(self) -> None:
        pairs = max(self.studs_y - 1, 0) if self.studs_x == 1 else self.studs_y
        object.__setattr__(self, "pair_count", pairs)
        offsets = {
            rot: tuple(
                (to_board(c1, 0, 0, rot), to_board(c2, 0, 0, rot))
                for c1, c2 in (self.pair_cells(k) for k in range(pairs))
            )
            for rot in (0, 90)
        }
        object.__setattr__(self, "pair_offsets", offsets)

    @property
    def width(self) -> int:
        """Studs across the short side."""
        return self.studs_x

    @property
    def length(self) -> int:
        """Studs along the long side."""
        return self.studs_y

    def size(self, rot: int) -> Cell:
        """Studs covered along board (x, y) at ``rot``."""
        return (self.studs_x, self.studs_y) if rot == 0 else (self.studs_y, self.studs_x)

    def footprint(self, x: int, y: int, rot: int) -> list[Cell]:
        """Board studs covered by the brick with its minimum corner at stud (x, y)."""
        sx, sy = self.size(rot)
        return [(x + i, y + j) for i in range(sx) for j in range(sy)]

    def pair_cells(self, k: int) -> tuple[Cell, Cell]:
        """Brick-local (across, along) studs of knob pair ``k``."""
        if not 0 <= k < self.pair_count:
            raise ValueError(f"{self.name} has knob pairs 0..{self.pair_count - 1}, not {k}")
        if self.width == 1:
            return ((0, k), (0, k + 1))
        return ((0, k), (1, k))

    def reflection_cells(self, k: int) -> tuple[Cell, ...]:
        """Brick-local studs whose centre is the LED reflection target near pair ``k``.

        The paper's rule: for a 1-wide brick the midpoint of two adjacent knobs, for wider
        bricks the centre of four adjacent knobs (where the top is flat).
        """
        if self.width == 1:
            return self.pair_cells(k)
        j = min(k, self.length - 2)
        return ((0, j), (1, j), (0, j + 1), (1, j + 1))


def to_board(local: Cell, x: int, y: int, rot: int) -> Cell:
    """Board stud of a brick-local (across, along) stud for a brick at (x, y, rot)."""
    across, along = local
    return (x + across, y + along) if rot == 0 else (x + along, y + across)


@cache
def library() -> dict[str, BrickType]:
    """All brick types by name, in library order."""
    text = resources.files("eif_exec.core").joinpath("data/bricks.json").read_text(encoding="utf-8")
    raw = json.loads(text)["bricks"]
    types = {
        b["type"]: BrickType(
            name=b["type"],
            studs_x=b["studs_x"],
            studs_y=b["studs_y"],
            ldraw=b["ldraw"],
            lab_ids=tuple(b["lab_ids"]),
            title=b["name"],
        )
        for b in raw
    }
    for t in types.values():
        if not 1 <= t.studs_x <= 2 or t.studs_x > t.studs_y:
            raise ValueError(f"brick library: {t.name} must be 1 or 2 wide, short side on x")
    return types


def brick_type(name: str) -> BrickType:
    """The library entry for ``name``; ``KeyError`` when unknown."""
    return library()[name]


def known_types() -> str:
    """The known type names, comma separated, for error messages."""
    return ", ".join(library())


@cache
def by_lab_id() -> dict[int, BrickType]:
    return {lab_id: t for t in library().values() for lab_id in t.lab_ids}


@cache
def by_ldraw() -> dict[str, BrickType]:
    return {t.ldraw: t for t in library().values()}


def by_size(along_x: int, along_y: int) -> tuple[BrickType, int] | None:
    """The type and rot covering ``along_x`` by ``along_y`` studs, or None."""
    for t in library().values():
        for rot in (0, 90):
            if t.size(rot) == (along_x, along_y):
                return t, rot
    return None
