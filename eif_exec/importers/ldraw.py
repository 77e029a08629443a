"""Import LDraw models (``.ldr`` and multi-part ``.mpd``) made of basic bricks.

Units and axes: 1 stud = 20 LDU, one brick layer = 24 LDU, -Y is up. LDraw X maps to board
x, LDraw Z to board y and -Y to up (a right-handed frame, like the board's).

A type-1 line ``1 <colour> x y z a b c d e f g h i <file>`` places a part: its origin (the
centre of the brick's top face) goes to ``(x, y, z)`` and its local axes are turned by the
matrix with rows ``a b c / d e f / g h i``. The only matrices accepted are rotations about
the vertical axis by a multiple of 90 degrees; in its own frame a brick's long side lies
along X, so at 0 or 180 degrees it lies along board x and at 90 or 270 along board y. The
brick's minimum corner is ``x = X/20 - nx/2``, ``y = Z/20 - ny/2`` for a footprint of
``nx`` by ``ny`` studs, and both must be whole studs; ``-Y/24`` must be a whole layer.
The lowest brick becomes layer 1, and an axis with a negative stud is shifted so that its
minimum is 0 (models are often centred on the origin); otherwise studs are kept as written.

A part is named by its file (directory and extension ignored, case-insensitive: ``3001.DAT``
and ``parts\\3001.dat`` are both part 3001) and must be a basic brick of the library.
Colour codes are kept (``0x2RRGGBB`` direct colours become ``#rrggbb``); colour 16 inherits
the colour of the line that placed the submodel, and stays 16 at the top level.

In an MPD file ``0 FILE <name>`` starts a submodel; the first one is the main model (lines
before it belong to it too). A type-1 line whose file is a submodel's name (compared
case-insensitively, before part numbers) inserts its bricks with the composed placement.
Other type-0 lines (comments, ``STEP``, ``NOFILE``, meta commands) and well-formed
geometry lines (types 2 to 5) are ignored. ``ldraw_export`` writes plans the other way.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import PurePath
from typing import NamedTuple

from eif_exec.core.bricks import BrickType, by_ldraw, library
from eif_exec.core.errors import PlanError, SourceIssue, SourcePos
from eif_exec.importers.common import ImportedBrick, loaded_plan
from eif_exec.plan.loader import LoadedPlan

LDU_PER_STUD = 20
LDU_PER_LAYER = 24
INHERIT_COLOUR = 16
GRID_TOLERANCE = 1e-6
"""How far (in studs, layers or matrix units) a value may be from a whole number."""
MAX_NESTING = 100
"""Deepest chain of submodels followed."""
MAX_BRICKS = 1_000_000
"""Most bricks a model may expand to (submodels can multiply quickly)."""
TYPE1_FIELDS = 15
TYPE1_SYNTAX = "1 <colour> x y z a b c d e f g h i <file>"
MATRIX_FIELD = 5
"""Index of ``a``, the first matrix entry, in a type-1 line; ``x y z`` come before it."""
GEOMETRY_FIELDS = {"2": 8, "3": 11, "4": 14, "5": 14}
"""Field count of the line, triangle, quad and optional line commands."""

LdrawColour = int | str

_TOKEN = re.compile(r"\S+")
_COLOUR = re.compile(r"([0-9]{1,9})|0x2([0-9A-Fa-f]{6})", re.ASCII)
_COS_SIN = ((1, 0), (0, 1), (-1, 0), (0, -1))
"""Cosine and sine of 0, 90, 180 and 270 degrees."""
_TURNS: dict[tuple[float, ...], int] = {
    (c, 0, s, 0, 1, 0, -s, 0, c): turns for turns, (c, s) in enumerate(_COS_SIN)
}
"""The accepted matrices (rows a b c d e f g h i) by quarter turns about Y."""


@dataclass(frozen=True, slots=True)
class Placement:
    """A rotation by quarter turns about LDraw Y, then a translation in LDU."""

    turns: int
    x: float
    y: float
    z: float

    def then(self, child: Placement) -> Placement:
        """``child`` (a placement inside this one's frame) in this one's parent frame."""
        cos, sin = _COS_SIN[self.turns]
        return Placement(
            (self.turns + child.turns) % 4,
            cos * child.x + sin * child.z + self.x,
            child.y + self.y,
            -sin * child.x + cos * child.z + self.z,
        )


@dataclass(frozen=True, slots=True)
class Reference:
    """A type-1 line: a part or a submodel, its colour and placement in its model."""

    pos: SourcePos
    colour: LdrawColour
    placement: Placement
    name: str


@dataclass(frozen=True, slots=True)
class Placed:
    """A brick of a (sub)model in that model's frame, from the line at ``pos``."""

    pos: SourcePos
    part: BrickType
    placement: Placement
    colour: LdrawColour

    def under(self, ref: Reference) -> Placed:
        """This brick as placed by ``ref``, which inserts its submodel."""
        colour = ref.colour if self.colour == INHERIT_COLOUR else self.colour
        return Placed(self.pos, self.part, ref.placement.then(self.placement), colour)


Target = BrickType | str
"""What a reference inserts: a brick, or the key of a submodel."""
Models = dict[str, list[Reference]]
"""Each model's references, by lower-case name (the main model's key is first)."""


def load_ldraw(text: str, file: str) -> LoadedPlan:
    """The plan of an LDraw ``.ldr`` or ``.mpd`` model, named after the file's stem."""
    models, issues = _read_models(text, file)
    resolved = _resolve(models, issues)
    main = next(iter(models))
    placed = _Flattener(resolved, issues).flatten(main, (main,))
    on_grid = [b for b in (_on_grid(p, issues) for p in placed) if b is not None]
    if issues:
        raise PlanError(set(issues))
    return loaded_plan(file, _board_bricks(on_grid), name=PurePath(file).stem)


@dataclass(slots=True)
class _Line:
    """One line of the file and its whitespace-separated fields (the 15th holds the rest)."""

    file: str
    number: int
    text: str
    fields: list[str]

    @property
    def start(self) -> SourcePos:
        """Where the line's first field is."""
        return SourcePos(self.file, self.number, len(self.text) - len(self.text.lstrip()) + 1)

    def issue(self, index: int, message: str) -> SourceIssue:
        """An issue at field ``index`` (columns are only worked out for errors)."""
        starts = [m.start() for m in _TOKEN.finditer(self.text)]
        return SourceIssue(SourcePos(self.file, self.number, starts[index] + 1), message)


def _read_models(text: str, file: str) -> tuple[Models, list[SourceIssue]]:
    """Every model's references and the issues of lines that cannot be read."""
    main: list[Reference] = []
    models: Models = {}
    defined_at: dict[str, int] = {}
    current = main
    issues: list[SourceIssue] = []
    for number, raw in enumerate(text.split("\n"), start=1):
        fields = raw.split(maxsplit=TYPE1_FIELDS - 1)
        if not fields:
            continue
        line = _Line(file, number, raw.rstrip("\r"), fields)
        if fields[0] == "0":
            if fields[1:2] == ["FILE"]:
                started = _start_model(line, main, models, defined_at)
                if isinstance(started, SourceIssue):
                    issues.append(started)
                    started = []
                current = started
            continue
        parsed = _parse_command(line)
        if isinstance(parsed, Reference):
            current.append(parsed)
        elif parsed is not None:
            issues.append(parsed)
    if not models:
        models[""] = main
    return models, issues


def _start_model(
    line: _Line, main: list[Reference], models: Models, defined_at: dict[str, int]
) -> list[Reference] | SourceIssue:
    """The reference list a ``0 FILE`` line starts (the main one for the first FILE)."""
    rest = line.text.split(maxsplit=2)
    if len(rest) < 3:
        return line.issue(0, "expected '0 FILE <name>'")
    name = rest[2].strip()
    key = name.lower()
    if key in defined_at:
        return line.issue(
            0, f"submodel {name!r} is defined twice (first at line {defined_at[key]})"
        )
    defined_at[key] = line.number
    models[key] = main if not models else []
    return models[key]


def _parse_command(line: _Line) -> Reference | SourceIssue | None:
    """A type-1 line's reference, the issue with a line, or None for ignored geometry."""
    kind = line.fields[0]
    if kind == "1":
        return _parse_reference(line)
    if kind in GEOMETRY_FIELDS:
        return _check_geometry(line, GEOMETRY_FIELDS[kind])
    return line.issue(0, f"unknown line type {kind!r}: LDraw lines start with 0 to 5")


def _check_geometry(line: _Line, expected: int) -> SourceIssue | None:
    """None for a well-formed line, triangle, quad or optional line, else its issue."""
    fields = line.text.split()
    if len(fields) != expected:
        return line.issue(0, f"a type {fields[0]} line has {expected} fields, not {len(fields)}")
    colour = _parse_colour(line, fields[1])
    if isinstance(colour, SourceIssue):
        return colour
    numbers = _parse_numbers(line, fields, 2)
    return numbers if isinstance(numbers, SourceIssue) else None


def _parse_reference(line: _Line) -> Reference | SourceIssue:
    fields = line.fields
    if len(fields) < TYPE1_FIELDS:
        return line.issue(0, f"expected {TYPE1_SYNTAX!r}, got {len(fields)} fields")
    colour = _parse_colour(line, fields[1])
    if isinstance(colour, SourceIssue):
        return colour
    numbers = _parse_numbers(line, fields[: TYPE1_FIELDS - 1], 2)
    if isinstance(numbers, SourceIssue):
        return numbers
    x, y, z, *matrix = numbers
    turns = _quarter_turns(matrix)
    if turns is None:
        written = " ".join(fields[MATRIX_FIELD : TYPE1_FIELDS - 1])
        return line.issue(
            MATRIX_FIELD,
            f"matrix {written} is not a rotation about the vertical axis by a multiple of "
            "90 degrees (tilted, mirrored and scaled parts are not supported)",
        )
    name = fields[TYPE1_FIELDS - 1].strip()
    return Reference(line.start, colour, Placement(turns, x, y, z), name)


def _parse_colour(line: _Line, field: str) -> LdrawColour | SourceIssue:
    match = _COLOUR.fullmatch(field)
    if match is None:
        return line.issue(1, f"expected an LDraw colour code, got {field!r}")
    code, direct = match.groups()
    return int(code) if code is not None else f"#{direct.lower()}"


def _parse_numbers(line: _Line, fields: list[str], first: int) -> list[float] | SourceIssue:
    """The numbers ``fields[first:]``, or the issue at the first that is not one."""
    values: list[float] = []
    for index in range(first, len(fields)):
        value = _number(fields[index])
        if value is None:
            return line.issue(index, f"expected a number, got {fields[index]!r}")
        values.append(value)
    return values


def _number(field: str) -> float | None:
    """A finite decimal number written in ASCII (no ``nan``, ``inf`` or ``1_000``)."""
    try:
        value = float(field)
    except ValueError:
        return None
    return value if math.isfinite(value) and field.isascii() and "_" not in field else None


def _whole(value: float) -> int | None:
    """``value`` as an integer if it is one (within the grid tolerance)."""
    nearest = round(value)
    return nearest if abs(value - nearest) <= GRID_TOLERANCE else None


def _quarter_turns(matrix: list[float]) -> int | None:
    """Quarter turns about Y of a 3x3 matrix (row by row), None for any other matrix."""
    exact = _TURNS.get(tuple(matrix))
    if exact is not None:
        return exact
    nearest = tuple(round(v) for v in matrix)
    if any(abs(v - n) > GRID_TOLERANCE for v, n in zip(matrix, nearest, strict=True)):
        return None
    return _TURNS.get(nearest)


def _part_number(name: str) -> str:
    """``parts\\3001.DAT`` -> ``3001``."""
    base = name.replace("\\", "/").rpartition("/")[2]
    stem, dot, _ = base.rpartition(".")
    return (stem if dot else base).lower()


def _supported_parts() -> str:
    return ", ".join(f"{t.ldraw} {t.name}" for t in library().values())


def _target(name: str, models: Models, parts: dict[str, BrickType]) -> Target | None:
    """The submodel named ``name``, else the basic brick of that part number, else None."""
    key = name.lower()
    if key in models:
        return key
    return parts.get(_part_number(name))


def _resolve(
    models: Models, issues: list[SourceIssue]
) -> dict[str, list[tuple[Reference, Target]]]:
    """What each reference inserts; references to unsupported parts become issues."""
    parts = {number.lower(): t for number, t in by_ldraw().items()}
    resolved: dict[str, list[tuple[Reference, Target]]] = {}
    for key, refs in models.items():
        resolved[key] = []
        for ref in refs:
            target = _target(ref.name, models, parts)
            if target is None:
                issues.append(
                    SourceIssue(
                        ref.pos,
                        f"unsupported part {ref.name} (not a basic brick; supported: "
                        f"{_supported_parts()})",
                    )
                )
            else:
                resolved[key].append((ref, target))
    return resolved


class _Flattener:
    """Expands submodels into bricks, each submodel once (then reused at every placement)."""

    def __init__(
        self, models: dict[str, list[tuple[Reference, Target]]], issues: list[SourceIssue]
    ) -> None:
        self.models = models
        self.issues = issues
        self.done: dict[str, list[Placed]] = {}

    def flatten(self, key: str, path: tuple[str, ...]) -> list[Placed]:
        """The bricks of model ``key`` in its own frame; ``path`` leads to it from the main."""
        if key in self.done:
            return self.done[key]
        bricks: list[Placed] = []
        for ref, target in self.models[key]:
            if isinstance(target, BrickType):
                bricks.append(Placed(ref.pos, target, ref.placement, ref.colour))
            elif self._can_enter(ref, target, path):
                bricks.extend(b.under(ref) for b in self.flatten(target, (*path, target)))
            if len(bricks) > MAX_BRICKS:
                raise PlanError([SourceIssue(ref.pos, f"model has more than {MAX_BRICKS} bricks")])
        self.done[key] = bricks
        return bricks

    def _can_enter(self, ref: Reference, target: str, path: tuple[str, ...]) -> bool:
        if target in path:
            cycle = " -> ".join([*path[path.index(target) :], target])
            self.issues.append(SourceIssue(ref.pos, f"submodel cycle: {cycle}"))
            return False
        if len(path) >= MAX_NESTING:
            self.issues.append(
                SourceIssue(ref.pos, f"submodels nested more than {MAX_NESTING} deep")
            )
            return False
        return True


class _OnGrid(NamedTuple):
    """A placed brick's minimum corner stud, level (-Y in layers) and rot on the board."""

    placed: Placed
    x: int
    y: int
    level: int
    rot: int


def _on_grid(placed: Placed, issues: list[SourceIssue]) -> _OnGrid | None:
    """Where a placed brick is on the board grid, or None and an issue saying why not."""
    p, part = placed.placement, placed.part
    along_x = part.length if p.turns % 2 == 0 else part.width
    along_y = part.width if p.turns % 2 == 0 else part.length
    x = _whole(p.x / LDU_PER_STUD - along_x / 2)
    y = _whole(p.z / LDU_PER_STUD - along_y / 2)
    level = _whole(-p.y / LDU_PER_LAYER)
    if x is None or y is None:
        issues.append(
            SourceIssue(
                placed.pos,
                f"{part.ldraw} ({part.name}) is not on the stud grid: centre at "
                f"X={p.x:g}, Z={p.z:g} LDU",
            )
        )
    if level is None:
        issues.append(
            SourceIssue(
                placed.pos,
                f"{part.ldraw} ({part.name}) is not on a brick layer: Y={p.y:g} LDU is not "
                f"a multiple of {LDU_PER_LAYER}",
            )
        )
    if x is None or y is None or level is None:
        return None
    rot = 0 if part.size(0) == (along_x, along_y) else 90
    return _OnGrid(placed, x, y, level, rot)


def _board_bricks(on_grid: list[_OnGrid]) -> list[ImportedBrick]:
    """The bricks with the lowest on layer 1 and an axis with negative studs starting at 0."""
    if not on_grid:
        return []
    lift = 1 - min(b.level for b in on_grid)
    shift_x = max(0, -min(b.x for b in on_grid))
    shift_y = max(0, -min(b.y for b in on_grid))
    return [
        ImportedBrick(
            b.placed.part.name,
            b.x + shift_x,
            b.y + shift_y,
            b.level + lift,
            b.rot,
            b.placed.pos,
            color=b.placed.colour,
        )
        for b in on_grid
    ]
