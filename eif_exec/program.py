"""The compiled program: the steps an executor runs, as plain JSON-serialisable data."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict

from eif_exec.geometry import Pose

StepKind = Literal["peek", "pick", "place", "inspect"]
PROGRAM_VERSION: Literal[1] = 1


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Target(_Model):
    """Where the tool centre goes: on a plate (``frame``) and in the robot frame.

    ``x_mm``/``y_mm`` are in the plate's board frame, ``z_mm`` is the height of the surface
    the camera looks at or the tool presses on (knob tops; the flat top for a reflection
    target), ``yaw_deg`` the direction of the knob pair axis. ``robot`` is the same point
    through the plate's calibration, with the plate's roll and pitch.
    """

    frame: Literal["board", "stock"]
    x_mm: float
    y_mm: float
    z_mm: float
    yaw_deg: float
    robot: Pose


class Step(_Model):
    """One motion step. ``id`` is stable: the same plan always compiles to the same ids."""

    id: str
    index: int
    kind: StepKind
    brick: str
    brick_type: str
    at: tuple[int, int, int]
    rot: int
    target: Target
    site: str
    """Key of the placement site: the peek records its measured offset under it."""
    apply_offset: str | None = None
    """For place (and a disassembly's pick): the site whose recorded offset to apply."""
    slot: str | None = None
    """The stock slot picked from (assembly) or put into (disassembly)."""
    inspect: Literal["full", "position"] | None = None
    reflection: Target | None = None
    """Inspect: where the LED ring's reflection is read (flat top between 2 or 4 knobs)."""


class Program(_Model):
    """A plan compiled for one board calibration."""

    version: Literal[1] = PROGRAM_VERSION
    plan: str
    mode: Literal["assemble", "disassemble"]
    order: Literal["plan", "auto"]
    board_studs: tuple[int, int]
    board_pose: Pose
    stock_pose: Pose
    bricks: int
    travel_mm: float
    """Estimated tool travel in the plate plane over the whole program."""
    steps: list[Step]
