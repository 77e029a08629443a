"""The compiled program: the steps an executor runs, as plain JSON-serialisable data.

Slotted dataclasses rather than pydantic models (and not frozen, whose ``__init__`` is
four times slower): the compiler builds tens of thousands of steps from data it has
already checked, and validating each again cost more than the whole compilation. Treat
them as read-only. ``program_json`` / ``program_from_json`` go through one pydantic
``TypeAdapter``, which validates a program read back from outside.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import Field, TypeAdapter

from eif_exec.core.geometry import Pose

StepKind = Literal["peek", "pick", "place", "inspect"]
PeekKind = Literal["pair", "neighbour_pair", "supports", "spanning_pair", "knob"]
"""Which knobs a peek measures the site by: a pair under the footprint, a pair with a
neighbouring brick's knob at the same height, one knob on each support of a bridging brick
(two peeks, combined), the two farthest supports of a bridging brick as one pair more than
a stud apart when the camera has both in view (``Step.spacing``), or a single knob."""
PROGRAM_VERSION: Literal[1] = 1


@dataclass(slots=True)
class RobotPose:
    """A target in the robot frame: mm and degrees (the UR driver converts at its edge)."""

    x_mm: float
    y_mm: float
    z_mm: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float


@dataclass(slots=True)
class Target:
    """Where the tool centre goes: on a plate (``frame``) and in the robot frame.

    ``x_mm``/``y_mm`` are in the plate's board frame, ``z_mm`` is the height of the surface
    the camera looks at or the tool presses on (knob tops; the flat top for a reflection
    target), ``yaw_deg`` the direction of the knob pair axis (0 along x, 90 along y).
    ``robot`` is the same point through the plate's calibration, with its roll and pitch.
    """

    frame: Literal["board", "stock"]
    x_mm: float
    y_mm: float
    z_mm: float
    yaw_deg: float
    robot: RobotPose


@dataclass(slots=True)
class Step:
    """One motion step. ``id`` is stable: the same plan always compiles to the same ids.

    ``site`` keys the placement site: the peek records its measured offset under it and a
    place (or a disassembly's pick) with ``apply_offset`` applies it. ``slot`` is the stock
    slot picked from (assembly) or put into (disassembly). An inspect step re-measures the
    brick at ``target`` and, for ``inspect == "full"``, reads tilt at ``reflection``.
    ``relation`` (peeks): which knobs constrain the placement (``PeekKind``); a second peek
    of a bridging brick has the id ``<brick>/peek-2`` and the site ``<site>/2``, and the
    place combines the two (``executor.steps``). ``knobs`` is what the servo aligns on at
    ``target`` (and the tool engages there, for a pick or place): 2, a knob pair; 1, a
    single knob (a 1x1 brick, or a peek at a support that offers one knob), whose fit gives
    the position and, only when other knobs at its height are in view, the yaw (else the
    calibrated yaw stands). ``spacing``: how many studs apart a pair's two knobs are (1,
    adjacent; more for a ``spanning_pair`` peek, whose target is their midpoint).
    ``hold`` (a place whose press needs a hold below, for a cell with a support arm:
    ``compile_plan(support_arm=True)``): where the support arm's pusher holds from below
    while the brick is pressed, released after: the centre of a stud of the brick under the
    pressed one, at that brick's underside (``executor.support`` drives the support arm).
    ``load`` and ``needs_support`` (a place of an assembly, when the compiler analysed its
    stability: ``eif-exec compile``/``validate``/``run`` and the service's compiles): the
    highest stud load of the structure while the brick is pressed, as a share of the stud
    capacity (with the hold where there is one: 0 to 1), and whether its press needs the hold.
    ``hold_entry`` (with ``hold``): where the pusher comes in from, beyond the board's edge at
    the hold's height (its way in along a row or column of studs under the structure is
    free of bricks on the layer under the held brick).
    """

    id: str
    index: int
    kind: StepKind
    brick: str
    brick_type: str
    at: tuple[int, int, int]
    rot: int
    target: Target
    site: str
    apply_offset: str | None = None
    slot: str | None = None
    inspect: Literal["full", "position"] | None = None
    reflection: Target | None = None
    knobs: Literal[1, 2] = 2
    relation: PeekKind | None = None
    spacing: Annotated[int, Field(ge=1)] = 1
    hold: Target | None = None
    load: float | None = None
    needs_support: bool = False
    hold_entry: Target | None = None


@dataclass(frozen=True)
class Program:
    """A plan compiled for one board calibration."""

    plan: str
    mode: Literal["assemble", "disassemble"]
    order: Literal["plan", "auto"]
    board_studs: tuple[int, int]
    board_pose: Pose
    stock_pose: Pose
    bricks: int
    travel_mm: float
    """Estimated tool travel in the plate plane over the whole program."""
    steps: tuple[Step, ...]
    version: Literal[1] = PROGRAM_VERSION


_ADAPTER: TypeAdapter[Program] = TypeAdapter(Program)


def program_json(program: Program, *, indent: int | None = None) -> str:
    """The program as JSON text."""
    return _ADAPTER.dump_json(program, indent=indent).decode()


def program_from_json(text: str | bytes) -> Program:
    """A program read back from JSON, validated (``pydantic.ValidationError`` if not one)."""
    return _ADAPTER.validate_json(text)
