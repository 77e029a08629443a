"""Flattening a plan: repeats unrolled, includes read, defaults applied, ids given.

The result is a ``ResolvedPlan``: plain bricks in plan order, each with the position of
the item it came from, ready for the structural checks and the compiler.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from pydantic import JsonValue

from eif_exec.core.bricks import BrickType, brick_type
from eif_exec.core.cancel import checkpoint
from eif_exec.core.errors import PlanError, SourceIssue, SourcePos
from eif_exec.core.gcpause import paused_gc
from eif_exec.core.source import Path, SourceMap
from eif_exec.plan.loader import LoadedPlan, parse_plan, read_plan_text
from eif_exec.plan.model import Board, Brick, Color, Defaults, Include, Item, Plan, Repeat, Stock

IncludeReader = Callable[[str, SourcePos], tuple[str, str]]
"""Reads an included plan: (reference as written, position of the include) -> (text, name)."""

MAX_BRICKS = 1_000_000
MAX_INCLUDE_DEPTH = 16


@dataclass(slots=True, eq=False)
class PlacedBrick:
    """One brick of a resolved plan, with everything the checks and compiler need.

    Read-only by convention (not ``frozen``: plans have up to a million of them, and a
    frozen dataclass is four times slower to build). Compared by identity.
    """

    id: str
    type: BrickType
    x: int
    y: int
    layer: int
    rot: int
    color: Color | None
    grasp: str | int
    inspect: str
    stock: str | None
    meta: dict[str, JsonValue] | None
    pos: SourcePos
    cells: tuple[tuple[int, int], ...]
    """Board studs covered (the footprint), worked out once."""
    grasp_given: bool = True
    """Whether the plan chose ``grasp`` (the brick's own or the plan's ``defaults``): one it
    did not may be changed by the compiler to a knob pair whose press the structure holds
    (``eif_exec.plan.stability``)."""

    def describe(self) -> str:
        return f"brick {self.id} ({self.type.name} at [{self.x}, {self.y}, {self.layer}])"


@dataclass
class ResolvedPlan:
    """A plan with its bricks flattened, in the order written."""

    name: str
    mode: str
    order: str
    board: Board
    stock: Stock
    existing: list[PlacedBrick]
    bricks: list[PlacedBrick]
    source: SourceMap
    plan: Plan
    files: list[str] = field(default_factory=list)


def filesystem_reader(ref: str, at: SourcePos) -> tuple[str, str]:
    """Read ``ref`` relative to the folder of the file that includes it."""
    base = os.path.dirname(at.file)
    path = os.path.normpath(os.path.join(base, ref))
    return read_plan_text(path, path, at), path


def no_includes(ref: str, at: SourcePos) -> tuple[str, str]:
    """A reader for untrusted plans: any include is an error."""
    raise PlanError.at(at.file, at.line, at.column, f"include {ref!r}: includes are disabled here")


def resolve(
    loaded: LoadedPlan,
    reader: IncludeReader = filesystem_reader,
    *,
    max_bricks: int = MAX_BRICKS,
    limit_name: str | None = None,
) -> ResolvedPlan:
    """Flatten ``loaded``; every problem (in any included file too) is one ``PlanError``.

    The size it expands to (repeats multiplied, included plans counted) is worked out
    first, from the plan's tree without expanding it, and a plan over ``max_bricks`` is
    refused before any brick is made (``limit_name``: the setting the message names); so is
    an include cycle or an include that cannot be read."""
    with paused_gc():
        return _resolve(loaded, reader, max_bricks, limit_name)


def _resolve(
    loaded: LoadedPlan, reader: IncludeReader, max_bricks: int, limit_name: str | None
) -> ResolvedPlan:
    plan = loaded.plan
    x = _Expander(reader, loaded.source.file)
    size = x.size(plan.existing, ("existing",), loaded.source, ()) + x.size(
        plan.bricks, ("bricks",), loaded.source, ()
    )
    if x.issues:
        raise PlanError(x.issues)
    if size > max_bricks:
        setting = f" (setting {limit_name})" if limit_name else ""
        raise PlanError.at(
            loaded.source.file, 1, 1,
            f"the plan expands to {size} bricks (repeats multiplied, includes counted): over"
            f" the limit of {max_bricks}{setting}",
        )  # fmt: skip
    existing = x.items(plan.existing, ("existing",), loaded.source, plan.defaults, _Ctx())
    bricks = x.items(plan.bricks, ("bricks",), loaded.source, plan.defaults, _Ctx())
    if x.issues:
        raise PlanError(x.issues)
    _assign_ids(existing, "e")
    _assign_ids(bricks, "b", taken={b.id for b in existing if b.id})
    return ResolvedPlan(
        name=plan.name or os.path.splitext(os.path.basename(loaded.source.file))[0],
        mode=plan.mode,
        order=plan.order,
        board=plan.board,
        stock=plan.stock,
        existing=existing,
        bricks=bricks,
        source=loaded.source,
        plan=plan,
        files=x.files,
    )


@dataclass(frozen=True)
class _Ctx:
    dx: int = 0
    dy: int = 0
    dl: int = 0
    prefix: str = ""
    suffix: str = ""
    stack: tuple[str, ...] = ()


class _Expander:
    def __init__(self, reader: IncludeReader, root_file: str) -> None:
        self.reader = reader
        self.issues: list[SourceIssue] = []
        self.files = [root_file]
        self.count = 0
        self.root = root_file
        self._parsed: dict[tuple[str, str], tuple[str, LoadedPlan]] = {}

    def size(
        self, items: Sequence[Item], path: Path, src: SourceMap, stack: tuple[str, ...]
    ) -> int:
        """How many bricks ``items`` expand to, from the tree (each include read once);
        problems with includes (a cycle, too deep, unreadable) go to ``issues``."""
        n = 0
        for i, item in enumerate(items):
            here = (*path, i)
            if isinstance(item, Brick):
                n += 1
            elif isinstance(item, Repeat):
                n += item.repeat * self.size(item.items, (*here, "items"), src, stack)
            else:
                at = src.value(here)
                stack = stack or (self.root,)
                if len(stack) > MAX_INCLUDE_DEPTH:
                    self.issues.append(
                        SourceIssue(at, f"includes nest deeper than {MAX_INCLUDE_DEPTH}")
                    )
                    continue
                try:
                    name, loaded = self._read(item, at)
                except PlanError as exc:
                    self.issues.extend(exc.issues)
                    continue
                if os.path.abspath(name) in {os.path.abspath(s) for s in stack}:
                    chain = " -> ".join([*stack, name])
                    self.issues.append(SourceIssue(at, f"include cycle: {chain}"))
                    continue
                n += self.size(loaded.plan.bricks, ("bricks",), loaded.source, (*stack, name))
        return n

    def _read(self, item: Include, at: SourcePos) -> tuple[str, LoadedPlan]:
        key = (item.include, at.file)
        if key not in self._parsed:
            text, name = self.reader(item.include, at)
            self._parsed[key] = (name, parse_plan(text, name))
        return self._parsed[key]

    def items(
        self, items: Sequence[Item], path: Path, src: SourceMap, defaults: Defaults, ctx: _Ctx
    ) -> list[PlacedBrick]:
        out: list[PlacedBrick] = []
        for i, item in enumerate(items):
            here = (*path, i)
            if isinstance(item, Brick):
                checkpoint()  # a client gone: stop (eif_exec.core.cancel)
                self.count += 1
                if self.count > MAX_BRICKS:
                    p = src.value(here)
                    raise PlanError.at(p.file, p.line, p.column, f"more than {MAX_BRICKS} bricks")
                out.append(_placed(item, defaults, ctx, src.value(here)))
            elif isinstance(item, Repeat):
                for k in range(item.repeat):
                    dx, dy, dl = (k * o for o in item.offset)
                    sub = _Ctx(
                        ctx.dx + dx, ctx.dy + dy, ctx.dl + dl, ctx.prefix,
                        f"{ctx.suffix}-{k + 1}", ctx.stack,
                    )  # fmt: skip
                    out.extend(self.items(item.items, (*here, "items"), src, defaults, sub))
            else:
                out.extend(self.include(item, src.value(here), defaults, ctx))
        return out

    def include(
        self, item: Include, at: SourcePos, defaults: Defaults, ctx: _Ctx
    ) -> list[PlacedBrick]:
        stack = ctx.stack or (self.root,)
        if len(stack) > MAX_INCLUDE_DEPTH:
            self.issues.append(SourceIssue(at, f"includes nest deeper than {MAX_INCLUDE_DEPTH}"))
            return []
        try:
            name, loaded = self._read(item, at)
            if os.path.abspath(name) in {os.path.abspath(s) for s in stack}:
                chain = " -> ".join([*stack, name])
                self.issues.append(SourceIssue(at, f"include cycle: {chain}"))
                return []
        except PlanError as exc:
            self.issues.extend(exc.issues)
            return []
        self.files.append(name)
        own = loaded.plan.defaults
        merged = defaults.model_copy(update={k: getattr(own, k) for k in own.model_fields_set})
        dx, dy, dl = item.offset
        sub = _Ctx(
            ctx.dx + dx, ctx.dy + dy, ctx.dl + dl, ctx.prefix + (item.prefix or ""), ctx.suffix,
            (*stack, name),
        )  # fmt: skip
        return self.items(loaded.plan.bricks, ("bricks",), loaded.source, merged, sub)


def _assign_ids(bricks: list[PlacedBrick], letter: str, taken: set[str] | None = None) -> None:
    """Give bricks without an id ``<letter><n>``, skipping ids already in use."""
    used = set(taken or ()) | {b.id for b in bricks if b.id}
    n = 0
    for b in bricks:
        if not b.id:
            n += 1
            while f"{letter}{n}" in used:
                n += 1
            b.id = f"{letter}{n}"


def _placed(b: Brick, df: Defaults, c: _Ctx, pos: SourcePos) -> PlacedBrick:
    """The brick as placed: offsets of its blocks added, defaults filled in (id "" until
    ``_assign_ids``)."""
    x, y, layer = b.at
    x, y = x + c.dx, y + c.dy
    t = brick_type(b.type)
    rot = b.rot if b.rot is not None else df.rot
    return PlacedBrick(
        id="" if b.id is None else f"{c.prefix}{b.id}{c.suffix}",
        type=t,
        x=x,
        y=y,
        layer=layer + c.dl,
        rot=rot,
        color=b.color if b.color is not None else df.color,
        grasp=b.grasp if b.grasp is not None else df.grasp,
        inspect=b.inspect if b.inspect is not None else df.inspect,
        stock=b.stock,
        meta=b.meta,
        pos=pos,
        cells=tuple(t.footprint(x, y, rot)),
        grasp_given=b.grasp is not None or "grasp" in df.model_fields_set,
    )
