"""The CMU Intelligent Control Lab's task files: import into plans and export back.

A task file maps step numbers ("1", "2", ...) to ``{"x", "y", "z", "brick_id", "ori", ...}``:
x, y the stud of the brick's minimum corner, z its layer, ``ori`` 1 for a brick turned 90
degrees, ``brick_id`` a shape of ``lego_library.json`` (``height`` studs along x and
``width`` along y at ori 0). Fields the lab's planners add (``brick_seq``, ``press_side``,
``robot_id``, ``sup_*``, ...) are kept in each brick's ``meta`` and written back on export,
so task -> plan -> task round-trips exactly.

Layers: a task whose lowest z is 0 counts layers from 0; otherwise z is the plan layer.
``ground`` rebases the lowest layer onto the plate; ``existing`` puts other tasks' bricks in
place first (for ``*_top`` tasks that continue a structure); ``env_base`` takes the env's
bricks that the task stands on (``env_base_bricks``: bridge_top's pillars) as the structure
in place. The shift applied is stored in the plan's ``meta.lab_layer_offset`` so export
writes the original z again.

``env_setup*.json`` gives the plates (metres and radians, pose of the plate's centre) and
the stock bricks ``b{brick_id}_{seq}``; a task brick picks the slot named by its
``brick_id`` and ``brick_seq``, else any slot or station of its shape. ``b{brick_id}_station{k}``
is a station, a dispenser refilled as it is used: the plan's ``stock.stations``.

``press_side`` (1-4, and APEX-MR's ``press_offset``) says where the lab's tool pressed the
brick; the import gives the brick the ``grasp`` that presses there (``press_grasp``).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

from eif_exec.core import jsonsrc
from eif_exec.core.bricks import BrickType, Cell, brick_type, by_lab_id, by_size
from eif_exec.core.errors import PlanError, SourceIssue, SourcePos
from eif_exec.core.geometry import STUD_PITCH_MM, Pose
from eif_exec.core.source import SourceMap
from eif_exec.core.yamlsrc import parse_yaml
from eif_exec.importers.common import ImportedBrick, loaded_plan
from eif_exec.plan.expand import ResolvedPlan
from eif_exec.plan.loader import LoadedPlan, read_plan_text

CORE_FIELDS = ("x", "y", "z", "brick_id", "ori")
LAYER_OFFSET_KEY = "lab_layer_offset"
SHAPES = dict[int, tuple[BrickType, int]]


@dataclass(frozen=True)
class LabSource:
    """A lab JSON file's text and the name errors should show for it."""

    text: str
    file: str

    @classmethod
    def read(cls, path: str) -> LabSource:
        return cls(read_plan_text(path), path)


def parse_json(src: LabSource) -> tuple[Any, SourceMap]:
    """JSON with the position of every key (through the YAML composer, JSON's superset)."""
    try:
        return parse_yaml(src.text, src.file)
    except PlanError:
        return jsonsrc.loads(src.text, src.file), SourceMap(src.file)


def library_shapes(src: LabSource | None) -> SHAPES:
    """brick_id -> (type, base rot) from a lab library file, or the built-in table."""
    if src is None:
        return {lab_id: (t, 0) for lab_id, t in by_lab_id().items()}
    data, smap = parse_json(src)
    if not isinstance(data, dict):
        raise PlanError.at(src.file, 1, 1, "a lego library maps brick ids to {height, width}")
    shapes: SHAPES = {}
    issues: list[SourceIssue] = []
    for key, entry in data.items():
        pos = smap.key((key,))
        h = entry.get("height") if isinstance(entry, dict) else None
        w = entry.get("width") if isinstance(entry, dict) else None
        found = by_size(h, w) if isinstance(h, int) and isinstance(w, int) else None
        if not key.isdigit():
            issues.append(SourceIssue(pos, f"brick id {key!r} is not a number"))
        elif found is None:
            issues.append(SourceIssue(pos, f"brick id {key}: no library brick is {h} x {w} studs"))
        else:
            shapes[int(key)] = found
    if issues:
        raise PlanError(issues)
    return shapes


def _plate_pose(entry: Any, pos: SourcePos) -> tuple[Pose, tuple[int, int]]:
    """The board frame (corner of stud 0,0) of a lab plate given by its centre pose."""
    try:
        studs = (int(entry["width"]), int(entry["height"]))
        centre = Pose(
            x_mm=float(entry["x"]) * 1000.0,
            y_mm=float(entry["y"]) * 1000.0,
            z_mm=float(entry["z"]) * 1000.0,
            roll_deg=math.degrees(float(entry["roll"])),
            pitch_deg=math.degrees(float(entry["pitch"])),
            yaw_deg=math.degrees(float(entry["yaw"])),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise PlanError.at(
            pos.file,
            pos.line,
            pos.column,
            f"plate needs x, y, z, roll, pitch, yaw, width, height: {exc}",
        ) from None
    cx, cy, cz = centre.apply((-studs[0] * STUD_PITCH_MM / 2, -studs[1] * STUD_PITCH_MM / 2, 0.0))
    corner = centre.model_copy(
        update={"x_mm": round(cx, 4), "y_mm": round(cy, 4), "z_mm": round(cz, 4)}
    )
    return corner, studs


def _env_header(src: LabSource, shapes: SHAPES) -> dict[str, Any]:
    data, smap = parse_json(src)
    if not isinstance(data, dict):
        raise PlanError.at(src.file, 1, 1, "an env_setup file is a JSON object")
    header: dict[str, Any] = {}
    for plate, key in (("assemble_plate", "board"), ("storage_plate", "stock")):
        if plate in data:
            pose, studs = _plate_pose(data[plate], smap.key((plate,)))
            header[key] = {"studs": list(studs), "pose": pose.model_dump()}
    slots: list[dict[str, Any]] = []
    stations: list[dict[str, Any]] = []
    issues: list[SourceIssue] = []
    for name, entry in data.items():
        if not name.startswith("b"):
            continue
        pos = smap.key((name,))
        try:
            lab_id = int(name[1:].split("_", 1)[0])
            t, base = shapes[lab_id]
            at = [int(entry["x"]), int(entry["y"]), int(entry["z"])]
            rot = (base + 90 * int(entry.get("ori", 0))) % 180
        except (KeyError, TypeError, ValueError, IndexError):
            issues.append(
                SourceIssue(
                    pos, f"stock brick {name!r}: expected b<brick_id>_<seq> with x, y, z, ori"
                )
            )
            continue
        station = name.split("_", 1)[-1].startswith("station")
        (stations if station else slots).append({"id": name, "type": t.name, "at": at, "rot": rot})
    if issues:
        raise PlanError(issues)
    header.setdefault("stock", {})["slots"] = slots
    if stations:
        header["stock"]["stations"] = stations
    return header


def _task_bricks(src: LabSource, shapes: SHAPES) -> list[tuple[ImportedBrick, int]]:
    """The task's bricks in step order with their raw z."""
    data, smap = parse_json(src)
    if not isinstance(data, dict) or not data:
        raise PlanError.at(src.file, 1, 1, 'a lab task maps step numbers to bricks: {"1": {...}}')
    issues: list[SourceIssue] = []
    steps: list[tuple[int, str]] = []
    for key in data:
        if not (isinstance(key, str) and key.isdigit()):
            issues.append(SourceIssue(smap.key((key,)), f"step key {key!r} is not a number"))
        else:
            steps.append((int(key), key))
    out: list[tuple[ImportedBrick, int]] = []
    for _, key in sorted(steps):
        entry = data[key]
        pos = smap.key((key,))
        if not isinstance(entry, dict):
            issues.append(
                SourceIssue(pos, f"step {key}: expected an object with x, y, z, brick_id, ori")
            )
            continue
        missing = [f for f in CORE_FIELDS if f not in entry]
        bad = [f for f in CORE_FIELDS if f in entry and not _is_int(entry[f])]
        if missing or bad:
            what = "missing " + ", ".join(missing) if missing else "non-integer " + ", ".join(bad)
            issues.append(SourceIssue(pos, f"step {key}: {what}"))
            continue
        lab_id = entry["brick_id"]
        if lab_id not in shapes:
            known = ", ".join(str(i) for i in sorted(shapes))
            issues.append(
                SourceIssue(
                    smap.value((key, "brick_id")),
                    f"step {key}: unknown brick_id {lab_id}; known: {known}",
                )
            )
            continue
        if entry["ori"] not in (0, 1):
            issues.append(SourceIssue(smap.value((key, "ori")), f"step {key}: ori must be 0 or 1"))
            continue
        t, base = shapes[lab_id]
        meta: dict[str, Any] = {k: v for k, v in entry.items() if k not in CORE_FIELDS}
        color = meta.pop("color", None) if _is_rgb(entry.get("color")) else None
        if not t.lab_ids or lab_id != t.lab_ids[0]:
            meta["brick_id"] = lab_id
        stock = None
        if "brick_seq" in entry:
            stock = f"b{lab_id}_{entry['brick_seq']}"
        grasp = press_grasp(
            t, base, entry["ori"], entry.get("press_side"), entry.get("press_offset")
        )
        brick = ImportedBrick(
            type=t.name,
            x=entry["x"],
            y=entry["y"],
            layer=entry["z"],
            rot=(base + 90 * entry["ori"]) % 180,
            pos=pos,
            color=color,
            stock=stock,
            grasp=grasp,
            meta=meta or None,
        )
        out.append((brick, entry["z"]))
    if issues:
        raise PlanError(issues)
    return out


def lab_pressed_studs(h: int, w: int, ori: int, side: int, offset: int | None = None) -> set[Cell]:
    """The studs (from the brick's minimum corner, board x, y) the lab's tool engages on a
    ``h`` x ``w`` brick (``lego_library``'s height along the brick's own x, width along its
    y) at ``ori``, pressed at ``press_side`` ``side``.

    From the lab's code, ``Lego::calc_brick_grab_pose`` (the place on the assemble plate;
    ``intelligent-control-lab/Robotic_Lego_Manipulation`` ``src/Lego.cpp``, whose tasks
    carry no ``press_offset``; with one, APEX-MR's ``src/lego/Lego.cpp``): the tool's frame
    sits at the middle of one face of the brick, in the brick's frame (``calc_brick_loc``:
    its centre, x along the height, y along the width, turned 90 degrees about z at ori 1):
    side 1 the -x face, 4 the +x face, 2 the +y face, 3 the -y face. Along the face it is
    centred (an even count of studs there), or half a stud off the middle stud (odd: +y on
    side 1, -y on 4, +x on 2, -x on 3); with ``press_offset`` k it is between the face's
    studs k and k+1, counted from -y (sides 1, 4) or -x (2, 3). The tool spans two knobs
    along the face, one stud deep (APEX-MR places it as on a 1x2, ``assemble_pose_from_top``):
    it engages the face's row of studs at the two knob positions beside its frame, one of
    them off the brick where the face has one stud (the end of a 1xN).
    """
    on_x_face = side in (1, 4)  # the face's studs run along the brick's y
    row = {1: 0, 4: h - 1, 2: w - 1, 3: 0}[side]
    n = w if on_x_face else h
    if offset is not None:
        first = offset
    elif n % 2 == 0:
        first = n // 2 - 1
    else:  # odd: the tool's middle half a stud to +y (side 1), -y (4), +x (2), -x (3)
        first = (n - 1) // 2 if side in (1, 2) else (n - 3) // 2
    along = [k for k in (first, first + 1) if 0 <= k < n]
    local = [(row, k) if on_x_face else (k, row) for k in along]
    # brick frame (i along its x from -x, j along its y from -y) to board studs
    return {(i, j) if ori == 0 else (w - 1 - j, i) for i, j in local}


def press_grasp(t: BrickType, base: int, ori: int, side: Any, offset: Any = None) -> int | None:
    """The knob pair of ours that presses where the lab's tool pressed (``press_side``
    ``side``, ``press_offset`` ``offset``): the pair on the studs the lab's tool engaged
    (``lab_pressed_studs``), or, where it engaged one (the end of a 1xN: its tool half off
    the brick), the one pair holding that stud. None: no press side, a 1x1 (one knob), or
    no pair of ours on those studs (a 2-wide brick pressed on its long face: the lab's tool
    takes two studs along the length, our pairs lie across the width).
    """
    if not _is_int(side) or side not in (1, 2, 3, 4) or t.pair_count == 0:
        return None
    if offset is not None and not (_is_int(offset) and offset >= 0):
        return None
    h, w = t.size(base)
    studs = lab_pressed_studs(h, w, ori, side, offset)
    rot = (base + 90 * ori) % 180
    pairs = [set(p) for p in t.pair_offsets[rot]]
    if studs in pairs:
        return pairs.index(studs)
    holding = [k for k, p in enumerate(pairs) if len(studs) == 1 and studs <= p]
    return holding[0] if len(holding) == 1 else None


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_rgb(v: Any) -> bool:
    return isinstance(v, list) and len(v) in (3, 4) and all(isinstance(c, int | float) for c in v)


def env_base_bricks(
    header: dict[str, Any], task: Sequence[ImportedBrick], file: str
) -> list[dict[str, Any]]:
    """The env's stock bricks the task's bricks stand on, directly or through each other.

    A lab env file places its bricks on the storage plate; where that is the assemble plate
    (the same pose and size: ``env_setup_bridge_top.json``), a brick there under a task brick
    is not stock but the structure the task continues (bridge_top's 2x4 pillars b2_1 to b2_14
    under its corbels). The lab's planner analyses each step with every env brick at its
    place (APEX-MR ``lego_assignment.cpp`` ``checkStability``: the task's bricks so far plus
    ``get_init_brick_xyzo`` of each env brick), so its support decisions are for the task on
    them. Raises ``PlanError`` where the env's stock lies on another plate.
    """
    board, stock = header.get("board"), header.get("stock", {})
    if (
        board is None
        or board.get("pose") != stock.get("pose")
        or board.get("studs") != stock.get("studs")
    ):
        raise PlanError.at(
            file, 1, 1, "env base: the env's storage plate is not its assemble plate"
        )

    def cells(type_name: str, x: int, y: int, rot: int) -> set[Cell]:
        sx, sy = brick_type(type_name).size(rot)
        return {(x + i, y + j) for i in range(sx) for j in range(sy)}

    above: list[tuple[int, set[Cell]]] = [(b.layer, cells(b.type, b.x, b.y, b.rot)) for b in task]
    slots = list(stock.get("slots", []))
    base: list[dict[str, Any]] = []
    grew = True
    while grew:
        grew = False
        for s in slots:
            if any(s is b for b in base):
                continue
            x, y, z = s["at"]
            foot = cells(s["type"], x, y, s["rot"])
            if any(layer == z + 1 and foot & c for layer, c in above):
                base.append(s)
                above.append((z, foot))
                grew = True
    return sorted(base, key=lambda s: (s["at"][2], slots.index(s)))


def _layer_offset(zs: Sequence[int], ground: bool) -> int:
    low = min(zs)
    if ground:
        return low - 1
    return -1 if low == 0 else 0


def load_lab(
    task: LabSource,
    *,
    env: LabSource | None = None,
    library: LabSource | None = None,
    existing: Sequence[LabSource] = (),
    ground: bool = False,
    env_base: bool = False,
) -> LoadedPlan:
    """A plan from a lab task (plus optional env_setup, library and prior tasks; with
    ``env_base`` the env's bricks the task stands on in place, ``env_base_bricks``)."""
    shapes = library_shapes(library)
    header = _env_header(env, shapes) if env is not None else {}
    raw = _task_bricks(task, shapes)
    prior = [b for src in existing for b in _task_bricks(src, shapes)]
    if env_base:
        if env is None:
            raise PlanError.at(task.file, 1, 1, "env base: no env_setup file for this task")
        base = env_base_bricks(header, [b for b, _ in raw], env.file)
        taken = {id(s) for s in base}
        header["stock"]["slots"] = [s for s in header["stock"]["slots"] if id(s) not in taken]
        _, env_map = parse_json(env)
        prior += [
            (
                ImportedBrick(
                    type=s["type"], x=s["at"][0], y=s["at"][1], layer=s["at"][2], rot=s["rot"],
                    pos=env_map.key((s["id"],)), meta={"env": s["id"]},
                ),
                s["at"][2],
            )
            for s in base
        ]  # fmt: skip
    slot_ids = {s["id"] for s in header.get("stock", {}).get("slots", [])}
    offset = _layer_offset([z for _, z in raw + prior], ground)

    def place(items: list[tuple[ImportedBrick, int]], keep_stock: bool) -> list[ImportedBrick]:
        out = []
        for b, z in items:
            stock = b.stock if keep_stock and b.stock in slot_ids else None
            out.append(replace(b, layer=z - offset, stock=stock))
        return out

    bricks = place(raw, keep_stock=True)
    prior_bricks = [
        replace(b, id=f"e{i + 1}", grasp=None) for i, b in enumerate(place(prior, keep_stock=False))
    ]
    if offset:
        header["meta"] = {LAYER_OFFSET_KEY: offset}
    header.setdefault("description", f"imported from {os.path.basename(task.file)}")
    name = os.path.splitext(os.path.basename(task.file))[0]
    return loaded_plan(task.file, bricks, name=name, existing=prior_bricks, header=header)


def export_lab(rp: ResolvedPlan) -> dict[str, dict[str, Any]]:
    """The plan's bricks as a lab task (step -> fields), written in plan order.

    Raises ``PlanError`` for a brick whose type has no lab ``brick_id``.
    """
    raw_offset = (rp.plan.meta or {}).get(LAYER_OFFSET_KEY, 0)
    offset = raw_offset if isinstance(raw_offset, int) else 0
    out: dict[str, dict[str, Any]] = {}
    issues: list[SourceIssue] = []
    for i, b in enumerate(rp.bricks, start=1):
        meta = dict(b.meta or {})
        lab_id = meta.pop("brick_id", None)
        if lab_id is None:
            if not b.type.lab_ids:
                issues.append(
                    SourceIssue(b.pos, f"{b.describe()}: a {b.type.name} has no lab brick_id")
                )
                continue
            lab_id = b.type.lab_ids[0]
        entry: dict[str, Any] = {"x": b.x, "y": b.y, "z": b.layer + offset, "brick_id": lab_id}
        if "brick_seq" in meta:
            entry["brick_seq"] = meta.pop("brick_seq")
        entry["ori"] = b.rot // 90
        if isinstance(b.color, list):
            entry["color"] = b.color
        entry.update(meta)
        out[str(i)] = entry
    if issues:
        raise PlanError(issues)
    return out


def dump_lab(task: dict[str, dict[str, Any]]) -> str:
    """Lab-style JSON text (four-space indent, no space after colons)."""
    return json.dumps(task, indent=4, separators=(",", ":")) + "\n"
