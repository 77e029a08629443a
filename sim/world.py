"""The simulated cell's ground truth: one world that every simulated peer reads and moves.

The UR-protocol server moves the TCP (``set_tcp``) and reads it back (``tcp``); the tool
servers read the load cell (``force_n``) and the tool's registers (``tool``); the HTTP
camera renders the view from the true TCP (``sim.world_view``). Every access goes through
``lock`` (an ``RLock``: the peers share one asyncio loop, but renders run in worker threads
and tests poke the world from theirs).

Frames and units: the robot base frame, mm and degrees; the TCP convention is the one of
``drivers.base`` (roll = pitch = 0: tool pointing down; the TCP is the tool's knob
interface). Each plate has a nominal pose (what the cell config says) and a true pose
(nominal plus the injected calibration error); bricks live in their plate's true board
frame.

Contact, pick and place (``sim.physics`` decides capture):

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
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field, replace

import numpy as np

from eif_exec.core.bricks import BrickType, Cell
from eif_exec.core.geometry import (
    BRICK_HEIGHT_MM,
    KNOB_HEIGHT_MM,
    STUD_PITCH_MM,
    Pose,
    layer_top_mm,
    wrap_deg,
)
from sim.eif_scene import BRICK_COLOURS, PLATE_GREY, Bgr
from sim.physics import (
    PhysicsConfig,
    capture_probability,
    effective_misalignment_mm,
    loose_probability,
)

FIRMWARE_VERSION = (1, 2, 0)
SEATED_MARGIN_MM = 0.3
"""How close to seated the tool must be pressed for a twist to pick or release."""


@dataclass
class ToolState:
    """What the EiF tool's registers hold (``docs/protocols/tool-modbus.md``)."""

    led_on: bool = False
    led_brightness_pct: int = 100
    camera_on: bool = True
    fault_code: int = 0
    firmware: tuple[int, int, int] = FIRMWARE_VERSION

    @property
    def fault(self) -> bool:
        return self.fault_code != 0

    def apply_command(self, offset: int, value: int) -> None:
        """A write to the command block's register ``offset`` (0 LED on, 1 brightness,
        2 camera power, 3 clear fault): the same over Modbus (1000 + offset) and CANopen
        (object 0x2000 + offset). The caller holds the world's lock and checked the range."""
        if offset == 0:
            self.led_on = bool(value)
        elif offset == 1:
            self.led_brightness_pct = value
        elif offset == 2:
            self.camera_on = bool(value)
        elif offset == 3 and value:
            self.fault_code = 0


@dataclass
class Plate:
    """A baseplate: ``studs`` along its x and y, where the cell thinks it is and where it is."""

    name: str
    studs: Cell
    nominal: Pose
    true: Pose
    colour: Bgr = PLATE_GREY

    def to_local(self, pose: Pose) -> tuple[float, float, float, float]:
        """A robot-frame TCP as (x, y, z, yaw) in this plate's true board frame."""
        r = np.array(self.true.rotation())
        p = np.array(
            [pose.x_mm - self.true.x_mm, pose.y_mm - self.true.y_mm, pose.z_mm - self.true.z_mm]
        )
        x, y, z = r.T @ p
        return float(x), float(y), float(z), wrap_deg(pose.yaw_deg - self.true.yaw_deg)

    def contains(self, x_mm: float, y_mm: float) -> bool:
        return (
            0 <= x_mm < self.studs[0] * STUD_PITCH_MM and 0 <= y_mm < self.studs[1] * STUD_PITCH_MM
        )


@dataclass(eq=False)
class WorldBrick:
    """A brick's true state. ``cx_mm``/``cy_mm``: centre of its top face in its plate's board
    frame; ``yaw_deg``: its own x axis (``studs_x``) against the plate's x (0 or 90 nominally,
    plus error). ``plate`` is None while the tool holds it; ``seated`` is False for a brick
    left resting on the knobs."""

    id: str
    type: BrickType
    plate: str | None
    cx_mm: float
    cy_mm: float
    yaw_deg: float
    layer: int
    colour: Bgr = BRICK_COLOURS["red"]
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    loose: bool = False
    seated: bool = True

    @property
    def rot(self) -> int:
        return 0 if abs(wrap_deg(self.yaw_deg, 180.0)) < 45 else 90

    @property
    def corner(self) -> Cell:
        """The nominal stud (x, y) of its minimum corner: where it sits on the grid."""
        sx, sy = self.type.size(self.rot)
        return (
            round(self.cx_mm / STUD_PITCH_MM - sx / 2),
            round(self.cy_mm / STUD_PITCH_MM - sy / 2),
        )

    def cells(self) -> list[Cell]:
        return self.type.footprint(*self.corner, self.rot)

    def tilt_deg(self) -> float:
        return math.hypot(self.roll_deg, self.pitch_deg)

    def studs_mm(self) -> list[tuple[Cell, tuple[float, float]]]:
        """Brick-local (i, j) of each stud (i along its x) with its true plate-frame centre."""
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        out = []
        for i in range(self.type.studs_x):
            for j in range(self.type.studs_y):
                lx = (i + 0.5 - self.type.studs_x / 2) * STUD_PITCH_MM
                ly = (j + 0.5 - self.type.studs_y / 2) * STUD_PITCH_MM
                out.append(((i, j), (self.cx_mm + c * lx - s * ly, self.cy_mm + s * lx + c * ly)))
        return out


@dataclass
class Held:
    """The brick in the tool: its pair midpoint (brick frame, from its centre) on the tool
    axis, and its yaw relative to the tool's."""

    brick: WorldBrick
    mid_local_mm: tuple[float, float]
    rel_yaw_deg: float
    armed: bool = False  # set once the tool has lifted it clear of where it came from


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
    twisted: bool = False
    reseat_tried: bool = False


@dataclass(frozen=True)
class WorldEvent:
    """Something the physics decided: ``kind`` is picked, pick_failed, placed, loose,
    place_failed or reseated; ``misalignment_mm`` is what decided it."""

    kind: str
    brick: str
    misalignment_mm: float


@dataclass
class World:
    """Ground truth of the simulated cell (see the module docstring)."""

    plates: dict[str, Plate] = field(default_factory=dict)
    bricks: list[WorldBrick] = field(default_factory=list)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    seed: int = 0
    tcp_pose: Pose = field(default_factory=lambda: Pose(z_mm=200.0))
    tool: ToolState = field(default_factory=ToolState)
    lock: threading.RLock = field(default_factory=threading.RLock, repr=False)
    held: Held | None = None
    events: list[WorldEvent] = field(default_factory=list)
    _force_n: float = 0.0
    _engagement: _Engagement | None = None
    _await_lift: bool = False
    _twisted: _Engagement | None = None  # the engagement that twisted, until the tool lifts
    _rng: np.random.Generator = field(init=False, repr=False)
    _cover: dict[str, dict[Cell, list[WorldBrick]]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._reindex()

    # -- what the peers call -------------------------------------------------------------

    def tcp(self) -> Pose:
        with self.lock:
            return self.tcp_pose

    def force_n(self) -> float:
        """The load cell's reading: pressing along the tool axis, in newtons (>= 0)."""
        with self.lock:
            return self._force_n

    def set_tcp(self, pose: Pose) -> None:
        """Move the true TCP (the arm server calls this on every motion tick) and let the
        contact physics react."""
        with self.lock:
            self.tcp_pose = pose
            found = self.plate_under(pose)
            if found is None:
                self._release_contact(lifted=True)
                return
            plate, (x, y, z, yaw) = found
            tilt = math.hypot(pose.roll_deg, pose.pitch_deg)
            if self.held is None:
                self._contact_free(plate, x, y, z, yaw, tilt)
            else:
                self._contact_held(plate, x, y, z, yaw, tilt, self.held)

    # -- queries -------------------------------------------------------------------------

    def plate_under(self, pose: Pose) -> tuple[Plate, tuple[float, float, float, float]] | None:
        """The plate under the TCP and the TCP in its board frame, or None over the table.

        Plates may overlap (the lab's cells keep their stock on the assembly plate: both
        frames are one plate): then the one with the highest brick under the TCP."""
        best: tuple[int, Plate, tuple[float, float, float, float]] | None = None
        for plate in self.plates.values():
            local = plate.to_local(pose)
            if plate.contains(local[0], local[1]):
                cell = (math.floor(local[0] / STUD_PITCH_MM), math.floor(local[1] / STUD_PITCH_MM))
                top = self.top_at(plate.name, cell)
                height = top.layer if top is not None else 0
                if best is None or height > best[0]:
                    best = (height, plate, local)
        return None if best is None else (best[1], best[2])

    def bricks_seen_from(self, plate: Plate) -> list[WorldBrick]:
        """The bricks on ``plate`` and, re-expressed in its frame, those of the plates that
        lie on it (the same surface, e.g. stock kept on the assembly plate)."""
        out = self.bricks_on(plate.name)
        for other in self.plates.values():
            if other is plate or abs(other.true.z_mm - plate.true.z_mm) > 1e-6:
                continue
            for b in self.bricks_on(other.name):
                x, y, _, yaw = plate.to_local(_centre_pose(other, b))
                if plate.contains(x, y):
                    out.append(replace(b, cx_mm=x, cy_mm=y, yaw_deg=yaw))
        return out

    def top_at(self, plate: str, cell: Cell) -> WorldBrick | None:
        """The highest brick on ``plate`` covering stud ``cell``."""
        stack = self._cover.get(plate, {}).get(cell)
        return max(stack, key=lambda b: b.layer) if stack else None

    def bricks_on(self, plate: str) -> list[WorldBrick]:
        return [b for b in self.bricks if b.plate == plate]

    def brick(self, brick_id: str) -> WorldBrick:
        for b in self.bricks:
            if b.id == brick_id:
                return b
        raise KeyError(brick_id)

    # -- physics -------------------------------------------------------------------------

    def hold(self, brick: WorldBrick) -> None:
        """Put ``brick`` in the tool as if picked by its first pair (a resumed job's state)."""
        with self.lock:
            pairs = _pairs(brick)
            mid, direction = pairs[0]
            self._pick(brick, mid[0], mid[1], direction)
            if self.held is not None:
                self.held.armed = True

    def restage(
        self, plates: dict[str, Plate], bricks: list[WorldBrick], seed: int | None = None
    ) -> None:
        """Replace the plates and bricks in place (under the lock) and start over: nothing
        held, no events, no contact in progress, the physics' random stream reseeded with
        ``seed`` (default: the world's own). The TCP and the tool's registers stay: the
        arm is where it is. For experiments that run many trials on one running cell."""
        with self.lock:
            self.plates = dict(plates)
            self.bricks = list(bricks)
            self.held = None
            self.events = []
            self._release_contact(lifted=True)
            if seed is not None:
                self.seed = seed
            self._rng = np.random.default_rng(self.seed)
            self._reindex()

    def reindex(self) -> None:
        with self.lock:
            self._reindex()

    def _reindex(self) -> None:
        cover: dict[str, dict[Cell, list[WorldBrick]]] = {}
        for b in self.bricks:
            if b.plate is not None:
                for cell in b.cells():
                    cover.setdefault(b.plate, {}).setdefault(cell, []).append(b)
        self._cover = cover

    def _noise_mm(self) -> tuple[float, float]:
        sigma = self.physics.repeatability_mm
        if sigma == 0:
            return (0.0, 0.0)
        dx, dy = self._rng.normal(0.0, sigma, 2)
        return (float(dx), float(dy))

    def _release_contact(self, *, lifted: bool) -> None:
        self._engagement = None
        self._force_n = 0.0
        if lifted:
            self._await_lift, self._twisted = False, None

    def _press_force(self, e: _Engagement, z: float) -> float:
        k = self.physics.stiffness_n_per_mm
        if not e.captured:
            return k * max(0.0, e.contact_z - z)
        return self.physics.insertion_force_n + k * max(0.0, e.seat_z - z)

    def _contact_free(
        self, plate: Plate, x: float, y: float, z: float, yaw: float, tilt: float
    ) -> None:
        cell = (math.floor(x / STUD_PITCH_MM), math.floor(y / STUD_PITCH_MM))
        brick = self.top_at(plate.name, cell)
        surface = layer_top_mm(brick.layer) if brick is not None else 0.0
        contact = surface + KNOB_HEIGHT_MM
        if z >= contact:
            self._release_contact(lifted=True)
            return
        if self._await_lift:
            # still on what it twisted: seated on the brick it just placed (its knobs in the
            # tool), or standing on the knobs it failed to take
            t = self._twisted
            self._force_n = (
                self._press_force(t, z)
                if t is not None
                else self.physics.stiffness_n_per_mm * (contact - z)
            )
            return
        e = self._engagement
        if e is None or e.kind != "pick" or e.brick is not brick:
            captured, d = False, math.inf
            if brick is not None:
                d = self._pick_misalignment(brick, x, y, yaw)
                captured = bool(
                    self._rng.random() < capture_probability(self.physics.pick_curve, d)
                )
            e = _Engagement("pick", brick, captured, d, contact, surface)
            self._engagement = e
        self._force_n = self._press_force(e, z)
        if brick is None:
            return
        if (
            e.captured
            and brick.loose
            and not e.reseat_tried
            and self._force_n >= self.physics.reseat_force_n
        ):
            e.reseat_tried = True
            if self._rng.random() < self.physics.reseat:
                brick.loose, brick.roll_deg, brick.pitch_deg = False, 0.0, 0.0
                self.events.append(WorldEvent("reseated", brick.id, e.misalignment_mm))
        if tilt < self.physics.twist_deg or e.twisted:
            return
        if e.captured and z <= e.seat_z + SEATED_MARGIN_MM:
            e.twisted = True
            self._pick(brick, x, y, yaw)
            self.events.append(WorldEvent("picked", brick.id, e.misalignment_mm))
            self._await_lift = True
        elif not e.captured:
            e.twisted = True
            self.events.append(WorldEvent("pick_failed", brick.id, e.misalignment_mm))
            self._await_lift, self._twisted = True, e

    def _pick_misalignment(self, brick: WorldBrick, x: float, y: float, yaw: float) -> float:
        """Misalignment between the tool (axis at x, y; pair axis at ``yaw``) and the
        brick's nearest knob pair (adjacent studs along the tool's pair axis)."""
        best = math.inf
        nx, ny = self._noise_mm()
        for mid, direction in _pairs(brick):
            lateral = math.hypot(mid[0] - x - nx, mid[1] - y - ny)
            yaw_err = wrap_deg(direction - yaw, 180.0)
            best = min(best, effective_misalignment_mm(lateral, yaw_err))
        return best

    def _pick(self, brick: WorldBrick, x: float, y: float, yaw: float) -> None:
        """Take ``brick`` into the tool: the chamfer has centred its nearest pair on the axis."""
        mid, _ = min(
            _pairs(brick),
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
        brick.plate = None
        brick.loose, brick.seated, brick.roll_deg, brick.pitch_deg = False, True, 0.0, 0.0
        self.held = Held(brick, local, rel_yaw)
        self._reindex()

    def held_centre(self, held: Held, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """Where the held brick's centre is (plate frame) with the tool at (x, y, yaw)."""
        byaw = yaw + held.rel_yaw_deg
        c, s = math.cos(math.radians(byaw)), math.sin(math.radians(byaw))
        mx, my = held.mid_local_mm
        return (x - (c * mx - s * my), y - (s * mx + c * my), byaw)

    def _contact_held(
        self, plate: Plate, x: float, y: float, z: float, yaw: float, tilt: float, held: Held
    ) -> None:
        brick = held.brick
        cx, cy, byaw = self.held_centre(held, x, y, yaw)
        rot = 0 if abs(wrap_deg(byaw, 180.0)) < 45 else 90
        sx, sy = brick.type.size(rot)
        gx, gy = round(cx / STUD_PITCH_MM - sx / 2), round(cy / STUD_PITCH_MM - sy / 2)
        snapped = ((gx + sx / 2) * STUD_PITCH_MM, (gy + sy / 2) * STUD_PITCH_MM)
        below = max(
            (
                t.layer
                for c in brick.type.footprint(gx, gy, rot)
                if (t := self.top_at(plate.name, c))
            ),
            default=0,
        )
        seat = layer_top_mm(below) + BRICK_HEIGHT_MM
        contact = seat + KNOB_HEIGHT_MM
        if z >= contact:
            held.armed = True
            self._release_contact(lifted=True)
            return
        if not held.armed or self._await_lift:
            self._force_n = (
                0.0 if not held.armed else self.physics.stiffness_n_per_mm * (contact - z)
            )
            return
        e = self._engagement
        if e is None or e.kind != "place":
            nx, ny = self._noise_mm()
            lateral = math.hypot(cx + nx - snapped[0], cy + ny - snapped[1])
            yaw_err = wrap_deg(byaw - rot, 180.0)
            d = effective_misalignment_mm(lateral, yaw_err)
            captured = bool(self._rng.random() < capture_probability(self.physics.place_curve, d))
            e = _Engagement(
                "place", brick, captured, d, contact, seat, (*snapped, float(rot)), below
            )
            self._engagement = e
        self._force_n = self._press_force(e, z)
        if tilt < self.physics.twist_deg or e.twisted:
            return
        if e.captured and z > e.seat_z + SEATED_MARGIN_MM:
            return  # not pressed home yet: the tool cannot release it
        e.twisted = True
        self._place(held, e, cx, cy, byaw, plate.name)
        self._await_lift, self._twisted = True, e

    def _place(
        self, held: Held, e: _Engagement, cx: float, cy: float, byaw: float, plate: str
    ) -> None:
        brick = held.brick
        brick.plate, brick.layer = plate, e.below + 1
        assert e.target is not None
        if e.captured:
            brick.cx_mm, brick.cy_mm = e.target[0], e.target[1]
            brick.yaw_deg = round(byaw / 90.0) * 90.0
            brick.seated = True
            loose = self._rng.random() < loose_probability(self.physics, e.misalignment_mm)
            brick.loose = bool(loose)
            tilt = self._rng.uniform(*self.physics.loose_tilt_deg) if loose else 0.0
            kind = "loose" if loose else "placed"
        else:
            brick.cx_mm, brick.cy_mm, brick.yaw_deg = cx, cy, byaw
            brick.seated, brick.loose = False, True
            tilt = self._rng.uniform(*self.physics.misplaced_tilt_deg)
            kind = "place_failed"
        direction = self._rng.uniform(0.0, 2 * math.pi)
        brick.roll_deg, brick.pitch_deg = tilt * math.cos(direction), tilt * math.sin(direction)
        self.held = None
        self._reindex()
        self.events.append(WorldEvent(kind, brick.id, e.misalignment_mm))


def _centre_pose(plate: Plate, b: WorldBrick) -> Pose:
    """The robot-frame pose of ``b``'s top centre (on ``plate``), yaw included."""
    x, y, z = plate.true.apply((b.cx_mm, b.cy_mm, 0.0))
    return Pose(x_mm=x, y_mm=y, z_mm=z, yaw_deg=wrap_deg(plate.true.yaw_deg + b.yaw_deg))


def _pairs(brick: WorldBrick) -> list[tuple[tuple[float, float], float]]:
    """Every pair of adjacent studs of ``brick``: true midpoint (plate frame) and direction."""
    studs = dict(brick.studs_mm())
    out = []
    for (i, j), (x, y) in studs.items():
        for di, dj, extra in ((1, 0, 0.0), (0, 1, 90.0)):
            other = studs.get((i + di, j + dj))
            if other is not None:
                mid = ((x + other[0]) / 2, (y + other[1]) / 2)
                out.append((mid, wrap_deg(brick.yaw_deg + extra, 180.0)))
    return out
