"""The tool's contact with the bricks: the state machine that ``sim.world.World`` runs on
every TCP move, deciding with ``sim.physics``' capture curves what first contact, pressing,
twisting and lifting do to the bricks.

Frames and units: the plate's true board frame, mm and degrees; forces in newtons.

* Pressing down, the tool meets the knobs under it. At first contact the chamfer either
  captures them (the probability of the paper's curve at the misalignment) and the tool
  slides on to seat on the brick's top, or it does not and the tool stands on the knobs.
  The load cell reads ``insertion_force_n`` while sliding on, then rises with
  ``stiffness_n_per_mm`` once seated (or at once, on the knobs).
* Tilting the pressed tool by ``twist_deg`` or more twists a captured brick free (pick),
  or releases the held brick onto the knobs under it (place: snapped onto the grid if
  captured, possibly loose; left misplaced and tilted if not). After a twist the tool must
  lift clear of the knobs before it can engage again.
* Pressing a loose brick again seats it with probability ``reseat``.
* A 1x1 has a single knob: the tool takes it in one of its two knob cavities (half a stud
  either side of its axis along its x, ``CAVITY_MM``: a tooth parts them), the nearer one,
  with the single knob's curves (``PhysicsConfig.knob_pick_curve``, ``knob_place_curve``)
  against the lateral distance from that cavity alone (any yaw is fine); it holds the
  brick at whatever yaw it had, and sets it down at that yaw. What the tool comes down on
  is the highest brick under its axis or either cavity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from eif_exec.core.bricks import BrickType
from eif_exec.core.errors import SourcePos
from eif_exec.core.geometry import (
    BRICK_HEIGHT_MM,
    KNOB_HEIGHT_MM,
    STUD_PITCH_MM,
    Pose,
    layer_top_mm,
    wrap_deg,
)
from eif_exec.plan.expand import PlacedBrick
from eif_exec.plan.stability import StabilityModel, press_load
from sim.physics import (
    PhysicsConfig,
    capture_probability,
    effective_misalignment_mm,
    loose_probability,
)

if TYPE_CHECKING:  # the world calls the contact: its types only, not a runtime import
    from sim.world import Held, Plate, World, WorldBrick

CAVITY_MM = STUD_PITCH_MM / 2
"""The tool's two knob cavities lie this far either side of its axis, along its x."""

SEATED_MARGIN_MM = 0.3
"""How close to seated the tool must be pressed for a twist to pick or release."""


@dataclass(frozen=True)
class WorldEvent:
    """Something the physics decided: ``kind`` is picked, pick_failed, placed, loose,
    place_failed, reseated or joint_broken; ``misalignment_mm`` is what decided it (for
    joint_broken: the press force in newtons that broke the joint under ``brick``)."""

    kind: str
    brick: str
    misalignment_mm: float


@dataclass
class _Engagement:
    kind: str  # "pick" or "place"
    brick: WorldBrick | None
    captured: bool
    misalignment_mm: float
    contact_z: float
    seat_z: float
    target: tuple[float, float, float] | None = None  # place: snapped centre x, y and yaw
    below: int = 0
    single: bool = False  # a 1x1: one knob engaged
    twisted: bool = False
    reseat_tried: bool = False
    break_n: float = math.inf  # place: the press at which a joint breaks (``_break_force``)
    joint: tuple[str, str] | None = None  # ... and that joint: upper brick, lower or plate
    broke: bool = False


class Contact:
    """The tool against the bricks (the module docstring's rules): the engagement in
    progress, whether the tool must lift before the next one, the load cell's reading
    (``force_n``, newtons) and the physics' random stream (seeded, so a world replays).

    The world owns one and calls it with its lock held; the contact moves the world's
    bricks, its held brick and its events, and reads ``world.physics`` on every call (a
    test may swap the config)."""

    def __init__(self, seed: int) -> None:
        self.force_n = 0.0
        self._engagement: _Engagement | None = None
        self._await_lift = False
        self._twisted: _Engagement | None = None  # the engagement that twisted, until a lift
        self._rng = np.random.default_rng(seed)

    def reset(self, seed: int) -> None:
        """No contact in progress, and the random stream started over from ``seed``."""
        self.release(lifted=True)
        self._rng = np.random.default_rng(seed)

    def release(self, *, lifted: bool) -> None:
        """The tool is off the knobs (``lifted``: clear of them, so it may engage again)."""
        self._engagement = None
        self.force_n = 0.0
        if lifted:
            self._await_lift, self._twisted = False, None

    def move(self, world: World, pose: Pose) -> None:
        """React to the TCP now at ``pose`` (robot frame): engage, press, twist or lift."""
        found = world.plate_under(pose)
        if found is None:
            self.release(lifted=True)
            return
        plate, (x, y, z, yaw) = found
        tilt = math.hypot(pose.roll_deg, pose.pitch_deg)
        if world.held is None:
            self._contact_free(world, plate, x, y, z, yaw, tilt)
        else:
            self._contact_held(world, plate, x, y, z, yaw, tilt, world.held)

    def hold(self, world: World, brick: WorldBrick) -> None:
        """Put ``brick`` in the tool as if picked by its first pair (a 1x1: its knob),
        lifted clear."""
        if brick.type.pair_count == 0:  # a 1x1: its knob in the tool's +x cavity
            c, s = _direction(brick.yaw_deg)
            x, y = brick.cx_mm - CAVITY_MM * c, brick.cy_mm - CAVITY_MM * s
            self._pick(world, brick, x, y, brick.yaw_deg)
        else:
            mid, direction = knob_pairs(brick)[0]
            self._pick(world, brick, mid[0], mid[1], direction)
        if world.held is not None:
            world.held.armed = True

    def _noise_mm(self, physics: PhysicsConfig) -> tuple[float, float]:
        sigma = physics.repeatability_mm
        if sigma == 0:
            return (0.0, 0.0)
        dx, dy = self._rng.normal(0.0, sigma, 2)
        return (float(dx), float(dy))

    def _press_force(self, physics: PhysicsConfig, e: _Engagement, z: float) -> float:
        k = physics.stiffness_n_per_mm
        if not e.captured:
            return k * max(0.0, e.contact_z - z)
        insertion = physics.knob_insertion_force_n if e.single else physics.insertion_force_n
        return insertion + k * max(0.0, e.seat_z - z)

    def _contact_free(
        self, world: World, plate: Plate, x: float, y: float, z: float, yaw: float, tilt: float
    ) -> None:
        physics = world.physics
        brick = _under_tool(world, plate, x, y, yaw)
        surface = layer_top_mm(brick.layer) if brick is not None else 0.0
        contact = surface + KNOB_HEIGHT_MM
        if z >= contact:
            self.release(lifted=True)
            return
        if self._await_lift:
            # still on what it twisted: seated on the brick it just placed (its knobs in the
            # tool), or standing on the knobs it failed to take
            t = self._twisted
            self.force_n = (
                self._press_force(physics, t, z)
                if t is not None
                else physics.stiffness_n_per_mm * (contact - z)
            )
            return
        e = self._engagement
        if e is None or e.kind != "pick" or e.brick is not brick:
            captured, d, single = False, math.inf, False
            if brick is not None:
                single = brick.type.pair_count == 0
                d = self._pick_misalignment(physics, brick, x, y, yaw)
                curve = physics.knob_pick_curve if single else physics.pick_curve
                captured = bool(self._rng.random() < capture_probability(curve, d))
            e = _Engagement("pick", brick, captured, d, contact, surface, single=single)
            self._engagement = e
        self.force_n = self._press_force(physics, e, z)
        if brick is None:
            return
        if (
            e.captured
            and brick.loose
            and not e.reseat_tried
            and self.force_n >= physics.reseat_force_n
        ):
            e.reseat_tried = True
            if self._rng.random() < physics.reseat:
                brick.loose, brick.roll_deg, brick.pitch_deg = False, 0.0, 0.0
                world.events.append(WorldEvent("reseated", brick.id, e.misalignment_mm))
        if tilt < physics.twist_deg or e.twisted:
            return
        if e.captured and z <= e.seat_z + SEATED_MARGIN_MM:
            e.twisted = True
            self._pick(world, brick, x, y, yaw)
            world.events.append(WorldEvent("picked", brick.id, e.misalignment_mm))
            self._await_lift = True
        elif not e.captured:
            e.twisted = True
            world.events.append(WorldEvent("pick_failed", brick.id, e.misalignment_mm))
            self._await_lift, self._twisted = True, e

    def _pick_misalignment(
        self, physics: PhysicsConfig, brick: WorldBrick, x: float, y: float, yaw: float
    ) -> float:
        """Misalignment between the tool (axis at x, y; pair axis at ``yaw``) and the
        brick's nearest knob pair (adjacent studs along the tool's pair axis); a 1x1's:
        the lateral distance to its one knob."""
        best = math.inf
        nx, ny = self._noise_mm(physics)
        if brick.type.pair_count == 0:
            return min(
                math.hypot(brick.cx_mm - cx - nx, brick.cy_mm - cy - ny)
                for cx, cy in _cavities(x, y, yaw)
            )
        for mid, direction in knob_pairs(brick):
            lateral = math.hypot(mid[0] - x - nx, mid[1] - y - ny)
            yaw_err = wrap_deg(direction - yaw, 180.0)
            best = min(best, effective_misalignment_mm(lateral, yaw_err))
        return best

    def _pick(self, world: World, brick: WorldBrick, x: float, y: float, yaw: float) -> None:
        """Take ``brick`` into the tool: the chamfer has centred its nearest pair on the axis
        (a 1x1: its knob, at the yaw it had to the tool)."""
        if brick.type.pair_count == 0:
            # the chamfer centres the knob in the nearer cavity; the axis, seen from the brick
            kx, ky = min(
                _cavities(x, y, yaw),
                key=lambda p: math.hypot(brick.cx_mm - p[0], brick.cy_mm - p[1]),
            )
            c, s = _direction(brick.yaw_deg)
            dx, dy = x - kx, y - ky
            world.take_into_tool(
                brick, (c * dx + s * dy, -s * dx + c * dy), wrap_deg(brick.yaw_deg - yaw)
            )
            return
        mid, _ = min(
            knob_pairs(brick),
            key=lambda p: effective_misalignment_mm(
                math.hypot(p[0][0] - x, p[0][1] - y), wrap_deg(p[1] - yaw, 180.0)
            ),
        )
        # The pair's midpoint in the brick's own frame, and the brick's yaw relative to the
        # tool's: a multiple of 90 degrees once the chamfer has aligned the pair with the tool.
        c, s = math.cos(math.radians(brick.yaw_deg)), math.sin(math.radians(brick.yaw_deg))
        dx, dy = mid[0] - brick.cx_mm, mid[1] - brick.cy_mm
        local = (c * dx + s * dy, -s * dx + c * dy)
        rel_yaw = round(wrap_deg(brick.yaw_deg - yaw) / 90.0) * 90.0
        world.take_into_tool(brick, local, rel_yaw)

    def _contact_held(
        self,
        world: World,
        plate: Plate,
        x: float,
        y: float,
        z: float,
        yaw: float,
        tilt: float,
        held: Held,
    ) -> None:
        physics = world.physics
        brick = held.brick
        cx, cy, byaw = world.held_centre(held, x, y, yaw)
        rot = 0 if abs(wrap_deg(byaw, 180.0)) < 45 else 90
        sx, sy = brick.type.size(rot)
        gx, gy = round(cx / STUD_PITCH_MM - sx / 2), round(cy / STUD_PITCH_MM - sy / 2)
        snapped = ((gx + sx / 2) * STUD_PITCH_MM, (gy + sy / 2) * STUD_PITCH_MM)
        below = max(
            (
                t.layer
                for c in brick.type.footprint(gx, gy, rot)
                if (t := world.top_at(plate.name, c))
            ),
            default=0,
        )
        seat = layer_top_mm(below) + BRICK_HEIGHT_MM
        contact = seat + KNOB_HEIGHT_MM
        if z >= contact:
            held.armed = True
            self.release(lifted=True)
            return
        if not held.armed or self._await_lift:
            self.force_n = 0.0 if not held.armed else physics.stiffness_n_per_mm * (contact - z)
            return
        e = self._engagement
        if e is None or e.kind != "place":
            nx, ny = self._noise_mm(physics)
            lateral = math.hypot(cx + nx - snapped[0], cy + ny - snapped[1])
            single = brick.type.pair_count == 0
            d = (
                lateral
                if single
                else effective_misalignment_mm(lateral, wrap_deg(byaw - rot, 180.0))
            )
            curve = physics.knob_place_curve if single else physics.place_curve
            captured = bool(self._rng.random() < capture_probability(curve, d))
            e = _Engagement(
                "place", brick, captured, d, contact, seat, (*snapped, float(rot)), below, single
            )
            e.break_n, e.joint = _break_force(world, plate.name, brick, (gx, gy, rot), below, x, y)
            self._engagement = e
        self.force_n = self._press_force(physics, e, z)
        if self.force_n >= e.break_n and not e.broke:
            self._break(world, plate.name, e)
        if tilt < physics.twist_deg or e.twisted:
            return
        if e.captured and z > e.seat_z + SEATED_MARGIN_MM:
            return  # not pressed home yet: the tool cannot release it
        e.twisted = True
        self._place(world, held, e, cx, cy, byaw, plate.name)
        self._await_lift, self._twisted = True, e

    def _break(self, world: World, plate: str, e: _Engagement) -> None:
        """The press pulled a joint's studs out (``e.joint``): its upper brick comes loose,
        tilted, with the bricks on it; the held brick itself, if it is the upper one, does
        not seat (its place fails)."""
        assert e.joint is not None
        e.broke = True
        upper = e.joint[0]
        held = world.held
        if held is not None and held.brick.id == upper:
            e.captured = False
        else:
            physics = world.physics
            loose = _resting_on(world, plate, world.brick(upper))
            for b in loose:
                tilt = self._rng.uniform(*physics.misplaced_tilt_deg)
                direction = self._rng.uniform(0.0, 2 * math.pi)
                b.loose, b.seated = True, False
                b.roll_deg, b.pitch_deg = tilt * math.cos(direction), tilt * math.sin(direction)
        world.events.append(WorldEvent("joint_broken", upper, self.force_n))

    def _place(
        self,
        world: World,
        held: Held,
        e: _Engagement,
        cx: float,
        cy: float,
        byaw: float,
        plate: str,
    ) -> None:
        physics = world.physics
        brick = held.brick
        assert e.target is not None
        if e.captured:
            brick.cx_mm, brick.cy_mm = e.target[0], e.target[1]
            brick.yaw_deg = wrap_deg(byaw) if e.single else round(byaw / 90.0) * 90.0
            brick.seated = True
            curve = physics.knob_place_curve if e.single else None
            loose = self._rng.random() < loose_probability(physics, e.misalignment_mm, curve)
            brick.loose = bool(loose)
            tilt = self._rng.uniform(*physics.loose_tilt_deg) if loose else 0.0
            kind = "loose" if loose else "placed"
        else:
            brick.cx_mm, brick.cy_mm, brick.yaw_deg = cx, cy, byaw
            brick.seated, brick.loose = False, True
            tilt = self._rng.uniform(*physics.misplaced_tilt_deg)
            kind = "place_failed"
        direction = self._rng.uniform(0.0, 2 * math.pi)
        brick.roll_deg, brick.pitch_deg = tilt * math.cos(direction), tilt * math.sin(direction)
        world.set_down(brick, plate, e.below + 1)
        world.events.append(WorldEvent(kind, brick.id, e.misalignment_mm))


def _break_force(
    world: World,
    plate: str,
    held: WorldBrick,
    site: tuple[int, int, int],
    below: int,
    x_mm: float,
    y_mm: float,
) -> tuple[float, tuple[str, str] | None]:
    """The press on the held brick going down at ``site`` (corner x, y and rot; onto layer
    ``below``) with the tool's axis at (``x_mm``, ``y_mm``) that loads a stud of the
    structure to its capacity (``eif_exec.plan.stability``, at the 15 N press the analysis
    is calibrated at and scaled: the load grows with the press, the bricks' weights apart),
    and the joint it breaks; inf when none does (or ``stud_capacity_n`` is None). A support
    arm's hold (``world.support``) pushes up under its brick."""
    capacity = world.physics.stud_capacity_n
    if capacity is None:
        return math.inf, None
    seated = [b for b in world.bricks_on(plate) if b.seated and b is not held]
    bricks = [_placed(b.id, b.type, *b.corner, b.rot, b.layer) for b in seated]
    bricks.append(_placed(held.id, held.type, site[0], site[1], site[2], below + 1))
    at = (x_mm / STUD_PITCH_MM, y_mm / STUD_PITCH_MM)
    model = StabilityModel(stud_capacity_n=capacity)
    holds = []
    hold = world.support
    if hold is not None and hold.plate == plate:
        cell = (math.floor(hold.x_mm / STUD_PITCH_MM), math.floor(hold.y_mm / STUD_PITCH_MM))
        holds = [
            (i, hold.x_mm / STUD_PITCH_MM, hold.y_mm / STUD_PITCH_MM)
            for i, b in enumerate(bricks)
            if b.layer == hold.layer and cell in b.cells
        ]
    load, joint = press_load(bricks, len(bricks) - 1, at, REFERENCE_PRESS_N, model, holds)
    if joint is None or load <= 0:
        return math.inf, None
    return REFERENCE_PRESS_N / load, joint


REFERENCE_PRESS_N = 15.0
"""The press the contact model analyses a structure at (the executor's ``press_force_n``)."""


def _placed(brick_id: str, t: BrickType, x: int, y: int, rot: int, layer: int) -> PlacedBrick:
    return PlacedBrick(
        brick_id, t, x, y, layer, rot, None, "start", "full", None, None,
        SourcePos("<world>", 1, 1), tuple(t.footprint(x, y, rot)),
    )  # fmt: skip


def _resting_on(world: World, plate: str, brick: WorldBrick) -> list[WorldBrick]:
    """``brick`` and every seated brick resting on it, directly or through others."""
    out = [brick]
    seen = {brick.id}
    for b in out:
        cells = set(b.cells())
        for o in world.bricks_on(plate):
            if o.id not in seen and o.layer == b.layer + 1 and cells & set(o.cells()):
                seen.add(o.id)
                out.append(o)
    return out


def _direction(yaw_deg: float) -> tuple[float, float]:
    return math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))


def _cavities(x: float, y: float, yaw: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The tool's two knob cavities (plate frame) with its axis at (x, y) and its x at ``yaw``."""
    c, s = _direction(yaw)
    return ((x + CAVITY_MM * c, y + CAVITY_MM * s), (x - CAVITY_MM * c, y - CAVITY_MM * s))


def _under_tool(world: World, plate: Plate, x: float, y: float, yaw: float) -> WorldBrick | None:
    """The highest brick under the tool's axis or either of its cavities (the axis's on a
    tie): what the tool comes down on."""
    best: WorldBrick | None = None
    for px, py in ((x, y), *_cavities(x, y, yaw)):
        cell = (math.floor(px / STUD_PITCH_MM), math.floor(py / STUD_PITCH_MM))
        b = world.top_at(plate.name, cell)
        if b is not None and (best is None or b.layer > best.layer):
            best = b
    return best


def knob_pairs(brick: WorldBrick) -> list[tuple[tuple[float, float], float]]:
    """Every pair of adjacent studs of ``brick``: true midpoint (plate frame, mm) and
    direction (degrees, an axis: folded into (-90, 90])."""
    studs = dict(brick.studs_mm())
    out = []
    for (i, j), (x, y) in studs.items():
        for di, dj, extra in ((1, 0, 0.0), (0, 1, 90.0)):
            other = studs.get((i + di, j + dj))
            if other is not None:
                mid = ((x + other[0]) / 2, (y + other[1]) / 2)
                out.append((mid, wrap_deg(brick.yaw_deg + extra, 180.0)))
    return out
