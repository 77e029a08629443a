"""Ground truth for the simulated Eye-in-Finger view: bricks on a plate and the camera over them.

Units: mm and degrees; pixels only where a name says ``px``.

Board frame (as ``eif_exec.core.geometry``): x along plate columns, y along rows, z up; stud
``(i, j)`` is centred at ``((i + 0.5) * 8, (j + 0.5) * 8)`` mm on the plate surface (z = 0).
A brick on ``layer`` L has its top surface at ``L * 9.6`` mm and its knob tops 1.7 mm higher.

A brick may be misplaced: shifted in plane by ``(dx_mm, dy_mm)``, turned by ``dyaw_deg`` and
tilted by ``roll_deg`` (about board x) and ``pitch_deg`` (about board y), all about the centre
of its top surface, with the rotation ``Rz(dyaw) @ Ry(pitch) @ Rx(roll)`` of ``Pose``.

Camera frame: a pinhole at ``camera_position_mm`` looking straight down. Its axes in the board
frame, for the camera yawed by ``yaw`` about board z (counter-clockwise seen from above):

* image +u (camera x) = board ( cos yaw,  sin yaw, 0)
* image +v (camera y) = board ( sin yaw, -cos yaw, 0)
* optical axis (camera z, depth) = board (0, 0, -1)

So at yaw 0 **image +u is board +x and image +v is board -y** (the board seen from above,
not mirrored). A board point ``d`` mm from the camera in camera axes ``(xc, yc, zc)`` projects
to ``u = cx + fx * xc / zc``, ``v = cy + fy * yc / zc``: true perspective, so the knob tops and
the brick top 1.7 mm below them appear at slightly different scales.

Image angles (``image_angle_deg``) are measured counter-clockwise as seen in the image, from
+u towards -v (up), folded into (-90, 90] for an undirected pair: a pair along board x appears
at ``-yaw``, a pair along board y at ``90 - yaw``. Moving the camera by +dx mm moves the scene
by ``-dx * fx / depth`` px along u; yawing the camera by +a turns image angles by -a.

The camera height ``ToolView.height_mm`` is measured from the knob tops of the highest brick
whose (nominal) footprint contains the optical axis, or from the plate's knob tops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from eif_exec.core.bricks import BrickType, Cell, brick_type
from eif_exec.core.geometry import (
    BRICK_HEIGHT_MM,
    STUD_PITCH_MM,
    knob_top_mm,
    layer_top_mm,
    rotation_rpy,
)

Bgr = tuple[int, int, int]
FloatArray = NDArray[np.float64]

BRICK_COLOURS: dict[str, Bgr] = {
    "red": (30, 60, 215),
    "yellow": (20, 200, 245),
    "blue": (170, 85, 20),
    "green": (60, 140, 30),
    "white": (235, 235, 230),
    "black": (32, 30, 30),
    "dark_grey": (90, 90, 92),
}
"""BGR albedos of common brick colours, as the endoscope sees them under its LED."""

PLATE_GREY: Bgr = (150, 152, 150)
PLATE_GREEN: Bgr = (70, 150, 40)
DEFAULT_PLATE_STUDS: Cell = (48, 48)
DEFAULT_HEIGHT_MM = 25.0


@dataclass(frozen=True)
class SceneBrick:
    """One brick: its nominal placement on the board plus an optional misplacement."""

    type_name: str
    x: int
    y: int
    layer: int = 1
    rot: int = 0
    colour: Bgr = BRICK_COLOURS["red"]
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    dx_mm: float = 0.0
    dy_mm: float = 0.0
    dyaw_deg: float = 0.0

    def __post_init__(self) -> None:
        if self.rot not in (0, 90):
            raise ValueError(f"rot must be 0 or 90, not {self.rot}")
        if self.layer < 1:
            raise ValueError(f"a brick stands on layer >= 1, not {self.layer}")
        brick_type(self.type_name)

    @property
    def kind(self) -> BrickType:
        return brick_type(self.type_name)

    @property
    def size(self) -> Cell:
        """Studs covered along board (x, y)."""
        return self.kind.size(self.rot)

    def footprint(self) -> list[Cell]:
        return self.kind.footprint(self.x, self.y, self.rot)

    def knob_pairs(self) -> tuple[tuple[Cell, Cell], ...]:
        """The board studs of each knob pair the tool can engage (``bricks.py`` rules)."""
        return tuple(
            ((self.x + a[0], self.y + a[1]), (self.x + b[0], self.y + b[1]))
            for a, b in self.kind.pair_offsets[self.rot]
        )

    def pair_midpoint_mm(self, pair: int = 0) -> tuple[float, float]:
        """Board (x, y) of the nominal midpoint of knob pair ``pair``: where to peek."""
        (i1, j1), (i2, j2) = self.knob_pairs()[pair]
        return ((i1 + i2 + 1) / 2 * STUD_PITCH_MM, (j1 + j2 + 1) / 2 * STUD_PITCH_MM)

    @property
    def top_z_mm(self) -> float:
        return layer_top_mm(self.layer)

    def pivot_mm(self) -> FloatArray:
        """Centre of the (displaced) top surface in the board frame: the tilt's pivot."""
        sx, sy = self.size
        return np.array(
            [
                self.x * STUD_PITCH_MM + sx * STUD_PITCH_MM / 2 + self.dx_mm,
                self.y * STUD_PITCH_MM + sy * STUD_PITCH_MM / 2 + self.dy_mm,
                self.top_z_mm,
            ]
        )

    def rotation(self) -> FloatArray:
        return np.array(rotation_rpy(self.roll_deg, self.pitch_deg, self.dyaw_deg))

    def normal(self) -> FloatArray:
        """Unit normal of the top surface in the board frame."""
        return self.rotation()[:, 2]

    def to_board(self, local_mm: FloatArray) -> FloatArray:
        """Board coordinates of points (N x 3) given relative to the top centre, board axes."""
        return local_mm @ self.rotation().T + self.pivot_mm()

    def stud_offsets_mm(self) -> FloatArray:
        """(N x 2) centres of the brick's studs relative to its top centre, in footprint order."""
        sx, sy = self.size
        cells = np.array([(i, j) for i in range(sx) for j in range(sy)], dtype=float)
        offsets: FloatArray = (cells + 0.5 - np.array([sx, sy]) / 2) * STUD_PITCH_MM
        return offsets

    def corners_mm(self) -> FloatArray:
        """(8 x 3) board corners: the top face (counter-clockwise) then the bottom face."""
        hx, hy = (s * STUD_PITCH_MM / 2 for s in self.size)
        ring = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        local = [(a, b, 0.0) for a, b in ring] + [(a, b, -BRICK_HEIGHT_MM) for a, b in ring]
        return self.to_board(np.array(local))


@dataclass(frozen=True)
class ToolView:
    """Where the EiF camera is: optical axis over board (x_mm, y_mm), yawed, at a height."""

    x_mm: float
    y_mm: float
    yaw_deg: float = 0.0
    height_mm: float = DEFAULT_HEIGHT_MM
    exposure: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.height_mm <= 0 or self.exposure <= 0:
            raise ValueError("height_mm and exposure must be positive")


@dataclass(frozen=True)
class EifScene:
    """Bricks on a baseplate of ``plate_studs`` studs whose own knobs show where uncovered."""

    bricks: tuple[SceneBrick, ...] = ()
    plate_colour: Bgr = PLATE_GREY
    plate_studs: Cell = DEFAULT_PLATE_STUDS
    _covered: frozenset[tuple[int, int, int]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        covered = {(b.layer, *cell) for b in self.bricks for cell in b.footprint()}
        object.__setattr__(self, "_covered", frozenset(covered))

    def covered(self, layer: int, stud: Cell) -> bool:
        """Whether a brick on ``layer`` sits on ``stud`` (so lower knobs there are hidden)."""
        return (layer, *stud) in self._covered

    def top_layer_at(self, x_mm: float, y_mm: float) -> int:
        """Highest layer whose nominal footprint contains board point (x, y); 0: the plate."""
        stud = (math.floor(x_mm / STUD_PITCH_MM), math.floor(y_mm / STUD_PITCH_MM))
        return max((b.layer for b in self.bricks if self.covered(b.layer, stud)), default=0)

    def camera_position_mm(self, view: ToolView) -> FloatArray:
        z = knob_top_mm(self.top_layer_at(view.x_mm, view.y_mm)) + view.height_mm
        return np.array([view.x_mm, view.y_mm, z])


@dataclass(frozen=True)
class CameraPose:
    """The camera's centre and axes (rows: image u, image v, depth) in the board frame."""

    centre_mm: FloatArray
    yaw_deg: float

    @cached_property
    def axes(self) -> FloatArray:
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        return np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])

    def to_camera(self, points_mm: FloatArray) -> FloatArray:
        """Board points (N x 3) in camera coordinates (xc, yc, depth)."""
        return (points_mm - self.centre_mm) @ self.axes.T

    def direction_to_camera(self, vectors: FloatArray) -> FloatArray:
        """Board-frame direction vectors (N x 3) expressed in camera axes."""
        return vectors @ self.axes.T


def camera_pose(scene: EifScene, view: ToolView) -> CameraPose:
    return CameraPose(scene.camera_position_mm(view), view.yaw_deg)


def image_angle_deg(p1: tuple[float, float], p2: tuple[float, float]) -> float:
    """Image angle of the undirected line p1-p2 (counter-clockwise from +u), in (-90, 90]."""
    a = math.degrees(math.atan2(-(p2[1] - p1[1]), p2[0] - p1[0]))
    while a <= -90.0:
        a += 180.0
    while a > 90.0:
        a -= 180.0
    return a
