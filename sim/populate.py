"""A world for a plan: its existing structure on the board and its bricks in the stock.

The board and the storage plate are where the plan (or the cell config) says, shifted by
the injected calibration error: a magnitude in mm in a direction drawn from the seed (the
paper's protocol: errors of magnitude delta with random orientations), unless a direction
is given.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from eif_exec.compiler import layout
from eif_exec.core.errors import EifError
from eif_exec.core.geometry import STUD_PITCH_MM, Pose
from eif_exec.plan.expand import PlacedBrick, ResolvedPlan
from eif_exec.plan.model import Color
from sim.eif_scene import BRICK_COLOURS, Bgr
from sim.physics import PhysicsConfig
from sim.world import Plate, Station, World, WorldBrick

LDRAW_COLOURS: dict[int, str] = {
    0: "black",
    1: "blue",
    2: "green",
    4: "red",
    14: "yellow",
    15: "white",
    71: "dark_grey",
    72: "dark_grey",
}
DEFAULT_COLOUR = "red"


def colour_bgr(colour: Color | None) -> Bgr:
    """The renderer's albedo for a plan colour (a name, ``#rrggbb``, an LDraw code, RGB)."""
    if isinstance(colour, str):
        if colour in BRICK_COLOURS:
            return BRICK_COLOURS[colour]
        if colour.startswith("#") and len(colour) == 7:
            r, g, b = (int(colour[i : i + 2], 16) for i in (1, 3, 5))
            return (b, g, r)
    elif isinstance(colour, int):
        return BRICK_COLOURS[LDRAW_COLOURS.get(colour, DEFAULT_COLOUR)]
    elif isinstance(colour, list):
        r, g, b = (int(max(0, min(255, c if max(colour[:3]) > 1 else c * 255))) for c in colour[:3])
        return (b, g, r)
    return BRICK_COLOURS[DEFAULT_COLOUR]


def shifted(
    pose: Pose, error_mm: float, direction_deg: float, z_mm: float = 0.0, yaw_deg: float = 0.0
) -> Pose:
    """``pose`` moved ``error_mm`` in the robot's xy plane towards ``direction_deg``,
    ``z_mm`` up, and turned ``yaw_deg`` about its own origin."""
    a = math.radians(direction_deg)
    return pose.model_copy(
        update={
            "x_mm": pose.x_mm + error_mm * math.cos(a),
            "y_mm": pose.y_mm + error_mm * math.sin(a),
            "z_mm": pose.z_mm + z_mm,
            "yaw_deg": pose.yaw_deg + yaw_deg,
        }
    )


def _world_brick(
    b: PlacedBrick, plate: str, x: int, y: int, layer: int, rot: int, colour: Bgr
) -> WorldBrick:
    sx, sy = b.type.size(rot)
    return WorldBrick(
        id=b.id,
        type=b.type,
        plate=plate,
        cx_mm=(x + sx / 2) * STUD_PITCH_MM,
        cy_mm=(y + sy / 2) * STUD_PITCH_MM,
        yaw_deg=float(rot),
        layer=layer,
        colour=colour,
    )


def world_from_plan(
    rp: ResolvedPlan,
    *,
    calibration_error_mm: float = 0.0,
    error_direction_deg: float | None = None,
    calibration_z_mm: float = 0.0,
    calibration_yaw_deg: float = 0.0,
    board_pose: Pose | None = None,
    stock_pose: Pose | None = None,
    physics: PhysicsConfig | None = None,
    seed: int = 0,
    stock_held: Mapping[str, int] | None = None,
) -> World:
    """The world before ``rp`` runs: existing bricks placed, the bricks to place in stock
    (assembly) or the stock empty (disassembly). A station holds its bricks one at its
    place, the rest in its queue; ``stock_held`` (slot or station id: bricks it holds)
    leaves slots empty (0) and stations short, as an operator who did not fill them would.
    ``board_pose``/``stock_pose`` are the nominal poses (default: the plan's); both plates
    carry the same calibration error: ``calibration_error_mm`` in the xy plane,
    ``calibration_z_mm`` up (the plates higher than calibrated: the camera nearer the knobs
    at every peek, the press meeting them sooner), ``calibration_yaw_deg`` turned about
    each plate's origin (counter-clockwise seen from above)."""
    rng = np.random.default_rng(seed)
    direction = (
        float(rng.uniform(0.0, 360.0)) if error_direction_deg is None else error_direction_deg
    )
    plates = {}
    for name, nominal, studs in (
        ("board", board_pose or rp.board.pose, rp.board.studs),
        ("stock", stock_pose or rp.stock.pose, rp.stock.studs),
    ):
        plates[name] = Plate(
            name,
            studs,
            nominal,
            shifted(
                nominal, calibration_error_mm, direction, calibration_z_mm, calibration_yaw_deg
            ),
        )
    bricks = [
        _world_brick(b, "board", b.x, b.y, b.layer, b.rot, colour_bgr(b.color)) for b in rp.existing
    ]
    stations: dict[str, Station] = {}
    if rp.mode == "assemble":
        sites, slots = layout(rp)
        held = dict(stock_held or {})
        for site, slot in zip(sites, slots, strict=True):
            b = site.brick
            wb = _world_brick(b, "stock", slot.x, slot.y, slot.layer, slot.rot, colour_bgr(b.color))
            if held.get(slot.id, 1) <= 0:
                continue  # not loaded: this and (a station's) every later brick missing
            if slot.id in held:
                held[slot.id] -= 1
            if not slot.station:
                bricks.append(wb)
            elif slot.id not in stations:
                stations[slot.id] = Station(slot.id, wb.id)
                bricks.append(wb)
            else:
                stations[slot.id].queue.append(wb)
        unknown = sorted(set(held) - {s.id for s in slots})
        if unknown:
            raise EifError(
                f"no stock slot or station {', '.join(unknown)} holds a brick of the plan "
                f"(its slots: {', '.join(sorted({s.id for s in slots}))})"
            )
    return World(
        plates=plates,
        bricks=bricks,
        physics=physics or PhysicsConfig(),
        seed=int(rng.integers(0, 2**31)),
        stations=list(stations.values()),
    )


def apply_progress(world: World, rp: ResolvedPlan, done: set[str]) -> None:
    """Move the world on to where a job left it: every brick whose place step is in
    ``done`` (step ids) sits at its destination, a brick picked but not yet placed is in
    the tool. For ``eif-exec run --sim --resume``, whose simulated cell died with the job."""
    sites, slots = layout(rp)
    for site, slot in zip(sites, slots, strict=True):
        b = site.brick
        placed, picked = f"{b.id}/place" in done, f"{b.id}/pick" in done
        if not (placed or picked):
            continue
        world.dispense(b.id)  # out of its station, which refills (a slot's brick: no-op)
        wb = world.brick(b.id)
        if placed:
            if rp.mode == "assemble":
                dest = _world_brick(b, "board", b.x, b.y, b.layer, b.rot, wb.colour)
            else:
                dest = _world_brick(b, "stock", slot.x, slot.y, slot.layer, slot.rot, wb.colour)
            wb.plate, wb.cx_mm, wb.cy_mm, wb.yaw_deg, wb.layer = (
                dest.plate, dest.cx_mm, dest.cy_mm, dest.yaw_deg, dest.layer,
            )  # fmt: skip
        else:
            world.hold(wb)
    world.reindex()
