"""Structural checks of a resolved plan: what makes a plan impossible before any motion.

Assembly, in the order the bricks will be placed: inside the plate, no overlaps, not under
a brick already in place, supported by the plate or a brick on the layer below sharing a
stud, and a knob pair under the footprint for the peek to servo on. Disassembly: the
existing structure is sound, each brick removed has nothing on top and offers a knob pair,
and no removal leaves a brick hanging free. Every problem is reported, not just the first.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass

from eif_exec.core.bricks import Cell
from eif_exec.core.cancel import checkpoint
from eif_exec.core.errors import PlanError, SourceIssue
from eif_exec.plan.expand import PlacedBrick
from eif_exec.program import PeekKind

Cell3 = tuple[int, int, int]

SINGLE_KNOB_YAWS = (90.0, -90.0, 0.0, 180.0)
"""The tool yaws that engage a single knob (a 1x1) in the tool's +x knob cavity, in order of
preference. The tool's interface is a pair of cavities with a tooth between them, so one
knob goes into one cavity, half a stud off the tool's axis, and the other half of the tool
comes down over the stud beside it (``other_cavity``)."""

_BACK: dict[float, Cell] = {90.0: (0, -1), -90.0: (0, 1), 0.0: (-1, 0), 180.0: (1, 0)}


def other_cavity(cell: Cell, yaw: float) -> Cell:
    """The stud under the tool's other (-x) cavity when its +x cavity is over ``cell`` at
    tool ``yaw`` (one of ``SINGLE_KNOB_YAWS``, in the plate's frame)."""
    dx, dy = _BACK[yaw]
    return (cell[0] + dx, cell[1] + dy)


def single_knob_side(
    top: Callable[[Cell], int], cell: Cell, layer: int, studs: Cell
) -> float | None:
    """The tool yaw for engaging the single knob at ``cell`` with its top at ``layer``: the
    first of ``SINGLE_KNOB_YAWS`` whose other cavity comes down over a stud on the plate
    (``studs``) with nothing on ``layer`` or above (``top``: highest layer at a stud, 0 for
    none); else one with a brick on ``layer`` there (its knob goes into the empty cavity and
    is pressed along, not lifted: the twist turns about the engaged knob); else None (the
    other half of the tool would come down on a brick above)."""
    fallback = None
    for yaw in SINGLE_KNOB_YAWS:
        n = other_cavity(cell, yaw)
        if not (0 <= n[0] < studs[0] and 0 <= n[1] < studs[1]):
            continue
        if top(n) < layer:
            return yaw
        if top(n) == layer and fallback is None:
            fallback = yaw
    return fallback


PRESS_UP = (
    "a brick that hangs from a brick above needs pressing up from below, "
    "which a tool that presses down cannot do"
)


@dataclass(slots=True, eq=False)
class Site:
    """A brick that passed the checks, with the knob pairs the compiler targets."""

    brick: PlacedBrick
    grasp_pair: int | None
    """Index of the knob pair the tool engages (None: a 1x1, engaged on its one knob)."""
    knob_yaw: float | None
    """A 1x1: the tool yaw that engages its knob at the site (``single_knob_side``)."""
    peeks: tuple[tuple[Cell, ...], ...]
    """Per peek, the board studs of the knobs it servos on (support knobs when assembling):
    two adjacent ones (a pair), two on one line of studs further apart (a spanning pair),
    or one (a single knob: position from it, yaw only from other knobs in view). Two peeks
    for a brick bridging supports, one knob on each."""
    peek_kind: PeekKind = "pair"
    """Which knobs constrain the placement (``_peek_knobs``)."""

    @property
    def peek_cells(self) -> tuple[Cell, ...]:
        """The first peek's studs."""
        return self.peeks[0]


class _Structure:
    """Occupied studs per layer and the highest occupied layer per stud."""

    def __init__(self) -> None:
        self.occ: dict[Cell3, PlacedBrick] = {}
        self.top: dict[Cell, int] = {}

    def add(self, b: PlacedBrick) -> None:
        occ, top, layer = self.occ, self.top, b.layer
        for cell in b.cells:
            occ[(*cell, layer)] = b
            if top.get(cell, 0) < layer:
                top[cell] = layer

    def remove(self, b: PlacedBrick) -> None:
        for x, y in b.cells:
            del self.occ[(x, y, b.layer)]
            layer = b.layer - 1
            while layer > 0 and (x, y, layer) not in self.occ:
                layer -= 1
            if layer:
                self.top[(x, y)] = layer
            else:
                self.top.pop((x, y), None)

    def probe(self, cells: Iterable[Cell], layer: int) -> tuple[bool, bool, set[Cell]]:
        """In one pass: is any stud taken on ``layer``, is anything above, and which studs
        have a knob below (all of them on layer 1, the plate's)."""
        occ, top = self.occ, self.top
        clash = blocked = False
        below: set[Cell] = set()
        for x, y in cells:
            if (x, y, layer) in occ:
                clash = True
            if top.get((x, y), 0) > layer:
                blocked = True
            if layer == 1 or (x, y, layer - 1) in occ:
                below.add((x, y))
        return clash, blocked, below

    def at(self, cells: Iterable[Cell], layer: int) -> list[PlacedBrick]:
        """Distinct bricks on ``layer`` over any of ``cells``, in the order met."""
        found: dict[str, PlacedBrick] = {}
        for x, y in cells:
            b = self.occ.get((x, y, layer))
            if b is not None:
                found.setdefault(b.id, b)
        return list(found.values())

    def above(self, cells: Iterable[Cell], layer: int) -> list[PlacedBrick]:
        """Bricks higher than ``layer`` over any of ``cells``."""
        found: dict[str, PlacedBrick] = {}
        for x, y in cells:
            for level in range(layer + 1, self.top.get((x, y), 0) + 1):
                b = self.occ.get((x, y, level))
                if b is not None:
                    found.setdefault(b.id, b)
        return list(found.values())


def _where(b: PlacedBrick) -> str:
    """Where ``b`` is written, file and line: the brick may be in another file than the one
    the error is reported at (an included part, a lab task's ``--existing``)."""
    return f"{b.pos.file}:{b.pos.line}"


def _names(bricks: Sequence[PlacedBrick]) -> str:
    shown = ", ".join(f"{b.id} ({_where(b)})" for b in bricks[:4])
    return shown + (f" and {len(bricks) - 4} more" if len(bricks) > 4 else "")


class _Checker:
    def __init__(self, board_studs: tuple[int, int]) -> None:
        self.w, self.h = board_studs
        self.issues: list[SourceIssue] = []
        self.ids: dict[str, PlacedBrick] = {}
        self.failed: dict[int, str] = {}
        """Why each brick that failed did, by ``id()`` of the brick (ids may repeat)."""

    def fail(self, b: PlacedBrick, why: str) -> None:
        self.issues.append(SourceIssue(b.pos, f"{b.describe()}: {why}"))
        self.failed.setdefault(id(b), why)

    def basic(self, b: PlacedBrick) -> bool:
        """Id, plate bounds, layer and grasp: the checks that need no neighbours."""
        ok = True
        first = self.ids.setdefault(b.id, b)
        if first is not b:
            self.fail(b, f"duplicate id {b.id!r} (first used at {_where(first)})")
            ok = False
        (x0, y0), (x1, y1) = b.cells[0], b.cells[-1]  # the footprint's opposite corners
        if x0 < 0 or y0 < 0 or x1 >= self.w or y1 >= self.h:
            self.fail(
                b,
                f"off the plate: it covers studs x {x0}..{x1}, y {y0}..{y1} "
                f"but the board has x 0..{self.w - 1}, y 0..{self.h - 1}",
            )
            ok = False
        if b.layer < 1:
            self.fail(b, f"layer {b.layer} is below the plate (layer 1 stands on the plate)")
            ok = False
        return ok

    def grasp_pair(self, b: PlacedBrick) -> tuple[bool, int | None]:
        n = b.type.pair_count
        if n == 0:
            return True, None
        if b.grasp == "start":
            return True, 0
        if b.grasp == "end":
            return True, n - 1
        assert isinstance(b.grasp, int)
        if b.grasp >= n:
            self.fail(b, f"grasp {b.grasp} does not exist: a {b.type.name} has pairs 0..{n - 1}")
            return False, None
        return True, b.grasp


def _at(b: PlacedBrick, pair: tuple[Cell, Cell]) -> tuple[Cell, Cell]:
    (dx1, dy1), (dx2, dy2) = pair
    return ((b.x + dx1, b.y + dy1), (b.x + dx2, b.y + dy2))


def _pair_candidates(b: PlacedBrick, k: int | None) -> Iterator[tuple[Cell, Cell]]:
    """Knob pairs under the footprint: the engaged pair, the brick's other pairs, then any
    two adjacent studs (lazily: the first usually fits)."""
    pairs = b.type.pair_offsets[b.rot]
    order = ([k] if k is not None else []) + [i for i in range(len(pairs)) if i != k]
    for i in order:
        yield _at(b, pairs[i])
    cells = set(b.cells)
    for x, y in b.cells:
        for other in ((x + 1, y), (x, y + 1)):
            if other in cells:
                yield ((x, y), other)


def check_assembly(
    board_studs: tuple[int, int],
    existing: Sequence[PlacedBrick],
    bricks: Sequence[PlacedBrick],
    in_view: Callable[[int], bool] = lambda spacing: False,
) -> list[Site]:
    """Check ``bricks`` placed in this order onto ``existing``; ``PlanError`` lists all issues.

    ``in_view(n)``: whether the camera sees two knobs ``n`` studs apart at once from a peek
    over their midpoint (``PeekView.fits_pair``; the default: none more than a stud apart,
    the shipped camera), which decides a bridging brick's ``spanning_pair``."""
    sites, c = _assembly(board_studs, existing, bricks, in_view)
    if c.issues:
        raise PlanError(c.issues)
    return sites


def assembly_report(
    board_studs: tuple[int, int],
    existing: Sequence[PlacedBrick],
    bricks: Sequence[PlacedBrick],
    in_view: Callable[[int], bool] = lambda spacing: False,
) -> tuple[list[Site], dict[int, str]]:
    """``check_assembly`` without raising: the sites of the bricks that can be placed, and
    why each of the others cannot (keyed by ``id()`` of the brick); the existing structure's
    problems are under the existing bricks."""
    sites, c = _assembly(board_studs, existing, bricks, in_view)
    return sites, c.failed


def _assembly(
    board_studs: tuple[int, int],
    existing: Sequence[PlacedBrick],
    bricks: Sequence[PlacedBrick],
    in_view: Callable[[int], bool],
) -> tuple[list[Site], _Checker]:
    c = _Checker(board_studs)
    world = _check_existing(c, existing)
    sites: list[Site] = []
    floating: list[PlacedBrick] = []
    for b in bricks:
        checkpoint()
        ok, k = c.grasp_pair(b)
        if not c.basic(b) or not ok:
            continue
        cells, layer = b.cells, b.layer
        clash, blocked, below = world.probe(cells, layer)
        if clash:
            c.fail(b, f"overlaps {_names(world.at(cells, layer))}")
            continue
        over = world.above(cells, layer) if blocked else []
        if over and not below:
            c.fail(b, f"hangs from {_names(over)} above it: {PRESS_UP}")
        elif over:
            c.fail(b, f"cannot be pressed into place under {_names(over)}, already in place above")
        elif not below:
            floating.append(b)
        else:
            knob_yaw = None
            if k is None:
                knob_yaw = single_knob_side(lambda n: world.top.get(n, 0), b.cells[0], layer,
                                            (c.w, c.h))  # fmt: skip
                if knob_yaw is None:
                    c.fail(b, _no_side_reason(b, world))
                    world.add(b)
                    continue
            kind, peeks = _peek_knobs(b, k, below, world.top, (c.w, c.h), in_view)
            sites.append(Site(b, k, knob_yaw, peeks, kind))
        world.add(b)
    for b in floating:
        c.fail(b, _float_reason(b, world))
    return sites, c


def _peek_knobs(
    b: PlacedBrick,
    k: int | None,
    below: set[Cell],
    top: dict[Cell, int],
    studs: Cell,
    in_view: Callable[[int], bool],
) -> tuple[PeekKind, tuple[tuple[Cell, ...], ...]]:
    """The knobs that best constrain the placement (``below`` is not empty; ``top`` the
    highest layer per stud before ``b`` goes down):

    * ``pair``: two adjacent knobs under the footprint: the engaged pair if both its studs
      have knobs below, else another pair of the brick, else any two adjacent supported
      studs (the offset is a rigid shift of the site, so any pair at its height measures it);
    * ``spanning_pair``: a brick bridging supports (supported studs, none adjacent) whose
      two farthest apart lie on one line of studs, n apart, and are both in view from over
      their midpoint (``in_view(n)``): one peek at them as a pair n studs apart (position
      and, from the long baseline, yaw), where ``supports`` takes two;
    * ``supports``: a brick bridging supports otherwise: one knob on each of the two
      farthest apart, combined by the place (position and, from the long baseline between
      them, yaw);
    * ``neighbour_pair``: one supported stud, whose neighbour beside the footprint shows a
      knob at the same height (a neighbouring brick's, on the same layer): that pair;
    * ``knob``: the one supported stud alone (a 1x1 always: it needs no yaw).
    """
    for pair in _pair_candidates(b, k):
        if pair[0] in below and pair[1] in below:
            return "pair", (pair,)
    if len(below) >= 2:
        cells = sorted(below)
        a, z = max(
            ((p, q) for i, p in enumerate(cells) for q in cells[i + 1 :]),
            key=lambda pq: (
                (pq[0][0] - pq[1][0]) ** 2 + (pq[0][1] - pq[1][1]) ** 2,
                pq[0][0] == pq[1][0] or pq[0][1] == pq[1][1],  # of the farthest: in line
            ),
        )
        if (a[0] == z[0] or a[1] == z[1]) and in_view(abs(z[0] - a[0]) + abs(z[1] - a[1])):
            return "spanning_pair", ((a, z),)
        return "supports", ((a,), (z,))
    (s,) = below
    if k is not None:
        footprint = set(b.cells)
        for n in ((s[0] + 1, s[1]), (s[0], s[1] + 1), (s[0] - 1, s[1]), (s[0], s[1] - 1)):
            on_plate = 0 <= n[0] < studs[0] and 0 <= n[1] < studs[1]
            if on_plate and n not in footprint and top.get(n, 0) == b.layer - 1:
                return "neighbour_pair", ((min(s, n), max(s, n)),)
    return "knob", ((s,),)


def _no_side_reason(b: PlacedBrick, world: _Structure) -> str:
    (x, y), layer = b.cells[0], b.layer
    around = [(x, y - 1), (x, y + 1), (x - 1, y), (x + 1, y)]
    over = world.above(around, layer)
    held = f": {_names(over)} beside it" if over else ""
    return (
        "the tool takes a 1x1's knob in one of its two knob cavities, and its other half has "
        f"no room on any side (each stud beside it is off the plate or holds a brick above "
        f"layer {layer}{held})"
    )


def _float_reason(b: PlacedBrick, final: _Structure) -> str:
    """Why a brick floats, with what would hold it in the finished structure."""
    cells = b.cells
    head = f"floats when it is placed: nothing on layer {b.layer - 1} under it"
    later_below = [o for o in final.at(cells, b.layer - 1) if o is not b]
    if later_below:
        first = "place them first or use order: auto"
        return f"{head}; {_names(later_below)} below it come later in the plan: {first}"
    holders = [
        o
        for o in final.at(cells, b.layer + 1)
        if o.layer == 1 or any(u is not b for u in final.at(o.cells, o.layer - 1))
    ]
    if holders:
        return f"{head}; it only hangs from {_names(holders)} added later above it: {PRESS_UP}"
    return (
        f"{head}, and nothing ever will be: a plan that continues a structure needs that "
        "structure as existing bricks, or its lowest layer on the plate"
    )


def _check_existing(c: _Checker, existing: Sequence[PlacedBrick]) -> _Structure:
    """Existing bricks: in bounds, no overlaps, and every one connected to the plate."""
    world = _Structure()
    placed: list[PlacedBrick] = []
    for b in existing:
        if not c.basic(b):
            continue
        clash = world.at(b.cells, b.layer)
        if clash:
            c.fail(b, f"overlaps {_names(clash)}")
            continue
        world.add(b)
        placed.append(b)
    parent = {b.id: b.id for b in placed}

    def find(i: str) -> str:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    ground = "\0plate"
    parent[ground] = ground
    for b in placed:
        if b.layer == 1:
            parent[find(b.id)] = find(ground)
        for o in world.at(b.cells, b.layer - 1):
            parent[find(b.id)] = find(o.id)
    for b in placed:
        if find(b.id) != find(ground):
            c.fail(b, "is not connected to the plate through the bricks of the existing structure")
    return world


def check_disassembly(
    board_studs: tuple[int, int], existing: Sequence[PlacedBrick], removals: Sequence[PlacedBrick]
) -> list[Site]:
    """Check removing ``removals`` (bricks of ``existing``) in this order."""
    c = _Checker(board_studs)
    world = _check_existing(c, existing)
    if c.issues:
        raise PlanError(c.issues)
    sites: list[Site] = []
    gone: set[str] = set()
    for b in removals:
        ok, k = c.grasp_pair(b)
        if not ok:
            continue
        if b.id in gone:
            c.fail(b, "is removed twice")
            continue
        over = world.above(b.cells, b.layer)
        if over:
            c.fail(b, f"cannot be removed while {_names(over)} above it is in place")
            continue
        world.remove(b)
        gone.add(b.id)
        for o in world.at(b.cells, b.layer - 1):
            held = o.layer == 1 or world.at(o.cells, o.layer - 1) or world.at(o.cells, o.layer + 1)
            if not held:
                c.fail(b, f"removing it leaves {_names([o])} hanging with nothing holding it")
        knob_yaw = None
        if k is None:  # a 1x1: its one knob, engaged from a side with room
            knob_yaw = single_knob_side(lambda n: world.top.get(n, 0), b.cells[0], b.layer,
                                        (c.w, c.h))  # fmt: skip
            if knob_yaw is None:
                c.fail(b, _no_side_reason(b, world))
                continue
        knobs = next(_pair_candidates(b, k), None)
        sites.append(Site(b, k, knob_yaw, (knobs or ((b.x, b.y),),), "pair" if knobs else "knob"))
    if c.issues:
        raise PlanError(c.issues)
    return sites
