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

The contact physics (first contact, capture, press, twist, release, loose bricks) is
``sim.contact.Contact``: ``set_tcp`` calls it, and it moves the bricks, the held brick and
the events here.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from eif_exec.core.bricks import BrickType, Cell
from eif_exec.core.geometry import STUD_PITCH_MM, Pose, wrap_deg
from sim.contact import Contact, WorldEvent
from sim.eif_look import Look
from sim.eif_scene import BRICK_COLOURS, PLATE_GREY, Bgr
from sim.physics import PhysicsConfig

FIRMWARE_VERSION = (1, 2, 0)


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


@dataclass(frozen=True)
class PressPeak:
    """One contact of the tool with the bricks, from the first load-cell reading above 0 to
    the next reading of 0 (a release or a lift): the highest reading (``peak_n``, newtons),
    the true TCP there (robot frame, mm) and when it was reached (``t``, Unix seconds, wall
    clock). Read-only truth for benchmarks: ``World.presses``."""

    index: int
    peak_n: float
    x_mm: float
    y_mm: float
    z_mm: float
    t: float


@dataclass
class Station:
    """A dispenser at one place on a plate (a plan's ``stock.stations``): ``at_place`` the
    brick there now (None: empty), ``queue`` the bricks still in it, the first of which
    takes the place when the one there is picked."""

    id: str
    at_place: str | None
    queue: list[WorldBrick] = field(default_factory=list)


@dataclass(frozen=True)
class SupportHold:
    """A pusher holding from below (a support arm's): it pushes up on the underside of the
    brick on ``layer`` of ``plate`` at (``x_mm``, ``y_mm``), the plate's board frame, as
    hard as a press above needs (``sim.contact``: a joint the hold relieves does not
    break)."""

    plate: str
    x_mm: float
    y_mm: float
    layer: int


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
    presses: list[PressPeak] = field(default_factory=list)
    """Every finished press (see ``PressPeak``), in order; ``pressing`` is the one going on."""
    stations: list[Station] = field(default_factory=list)
    pressing: PressPeak | None = None
    support: SupportHold | None = None
    """Where a support arm holds from below now, if it does."""
    look: Look | None = None
    """How the camera's frames look (``sim.eif_look``: LED, gloss, ambient); None: the
    renderer's own."""
    _contact: Contact = field(init=False, repr=False)
    _cover: dict[str, dict[Cell, list[WorldBrick]]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._contact = Contact(self.seed)
        self._reindex()

    # -- what the peers call -------------------------------------------------------------

    def tcp(self) -> Pose:
        with self.lock:
            return self.tcp_pose

    def force_n(self) -> float:
        """The load cell's reading: pressing along the tool axis, in newtons (>= 0)."""
        with self.lock:
            return self._contact.force_n

    def set_tcp(self, pose: Pose) -> None:
        """Move the true TCP (the arm server calls this on every motion tick) and let the
        contact physics react."""
        with self.lock:
            self.tcp_pose = pose
            self._contact.move(self, pose)
            self._track_press(pose, self._contact.force_n)

    def _track_press(self, pose: Pose, force_n: float) -> None:
        """Keep the peak of the press in progress; a reading of 0 ends it (``presses``)."""
        peak = self.pressing
        if force_n > 0.0:
            if peak is None or force_n > peak.peak_n:
                index = peak.index if peak is not None else len(self.presses)
                self.pressing = PressPeak(
                    index, force_n, pose.x_mm, pose.y_mm, pose.z_mm, time.time()
                )
        elif peak is not None:
            self.presses.append(peak)
            self.pressing = None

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

    # -- state changes -------------------------------------------------------------------

    def hold(self, brick: WorldBrick) -> None:
        """Put ``brick`` in the tool as if picked by its first pair (a resumed job's state)."""
        with self.lock:
            self._contact.hold(self, brick)

    def take_into_tool(
        self, brick: WorldBrick, mid_local_mm: tuple[float, float], rel_yaw_deg: float
    ) -> None:
        """``brick`` off its plate and into the tool, held by the pair whose midpoint is at
        ``mid_local_mm`` (brick frame, from its centre) at ``rel_yaw_deg`` to the tool (the
        contact's pick). Held, it is seated, not loose and not tilted."""
        with self.lock:
            brick.plate = None
            brick.loose, brick.seated, brick.roll_deg, brick.pitch_deg = False, True, 0.0, 0.0
            self.held = Held(brick, mid_local_mm, rel_yaw_deg)
            self._refill(brick.id)
            self._reindex()

    def _refill(self, brick_id: str) -> None:
        """The station whose brick ``brick_id`` was puts its next one in its place."""
        for station in self.stations:
            if station.at_place == brick_id:
                station.at_place = None
                if station.queue:
                    nxt = station.queue.pop(0)
                    self.bricks.append(nxt)
                    station.at_place = nxt.id

    def dispense(self, brick_id: str) -> None:
        """The station holding ``brick_id`` in its place lets it go and refills, as a pick
        would, the brick staying where it is (a resumed job's bricks done before, in order)."""
        with self.lock:
            self._refill(brick_id)
            self._reindex()

    def set_down(self, brick: WorldBrick, plate: str, layer: int) -> None:
        """The held ``brick`` out of the tool onto ``plate`` at ``layer`` (the contact's
        place, which has set its pose, seating and tilt)."""
        with self.lock:
            brick.plate, brick.layer = plate, layer
            self.held = None
            self._reindex()

    def restage(
        self,
        plates: dict[str, Plate],
        bricks: list[WorldBrick],
        seed: int | None = None,
        stations: Sequence[Station] = (),
    ) -> None:
        """Replace the plates and bricks in place (under the lock) and start over: nothing
        held, no events, no contact in progress, the physics' random stream reseeded with
        ``seed`` (default: the world's own). The TCP and the tool's registers stay: the
        arm is where it is. For experiments that run many trials on one running cell."""
        with self.lock:
            self.plates = dict(plates)
            self.bricks = list(bricks)
            self.stations = list(stations)
            self.held = None
            self.events = []
            if seed is not None:
                self.seed = seed
            self._contact.reset(self.seed)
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

    def held_centre(self, held: Held, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """Where the held brick's centre is (plate frame) with the tool at (x, y, yaw)."""
        byaw = yaw + held.rel_yaw_deg
        c, s = math.cos(math.radians(byaw)), math.sin(math.radians(byaw))
        mx, my = held.mid_local_mm
        return (x - (c * mx - s * my), y - (s * mx + c * my), byaw)


def _centre_pose(plate: Plate, b: WorldBrick) -> Pose:
    """The robot-frame pose of ``b``'s top centre (on ``plate``), yaw included."""
    x, y, z = plate.true.apply((b.cx_mm, b.cy_mm, 0.0))
    return Pose(x_mm=x, y_mm=y, z_mm=z, yaw_deg=wrap_deg(plate.true.yaw_deg + b.yaw_deg))
