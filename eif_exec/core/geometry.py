"""LEGO dimensions, frames and the board-to-robot transform.

Units: lengths in mm, angles in degrees at every boundary; names carry the unit.

Board frame: origin at the outer corner of stud (0, 0) on the top surface of the plate
(the base of its knobs), x along plate columns, y along rows, z up. A brick on layer
``L`` (1 = standing on the plate) has its top surface at ``L * BRICK_HEIGHT_MM`` and its
knob tops ``KNOB_HEIGHT_MM`` higher. The plate's pose in the robot frame comes from the
cell calibration (``Pose``); calibration error in experiments is injected there.
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import Field

from eif_exec.core.loading import StrictModel

STUD_PITCH_MM = 8.0
BRICK_HEIGHT_MM = 9.6
PLATE_HEIGHT_MM = 3.2
KNOB_DIAMETER_MM = 4.8
KNOB_HEIGHT_MM = 1.7

Vec3 = tuple[float, float, float]
Matrix3 = tuple[Vec3, Vec3, Vec3]

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


class Pose(StrictModel):
    """A rigid pose: position in mm, orientation as roll/pitch/yaw in degrees.

    The rotation is R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (extrinsic x-y-z), the convention of
    URDF, ROS and the lab's env_setup files.
    """

    x_mm: FiniteFloat = 0.0
    y_mm: FiniteFloat = 0.0
    z_mm: FiniteFloat = 0.0
    roll_deg: FiniteFloat = 0.0
    pitch_deg: FiniteFloat = 0.0
    yaw_deg: FiniteFloat = 0.0

    def rotation(self) -> Matrix3:
        return rotation_rpy(self.roll_deg, self.pitch_deg, self.yaw_deg)

    def apply(self, point: Vec3) -> Vec3:
        """Map a point from this pose's local frame into its parent frame."""
        r = self.rotation()
        x, y, z = point
        return (
            r[0][0] * x + r[0][1] * y + r[0][2] * z + self.x_mm,
            r[1][0] * x + r[1][1] * y + r[1][2] * z + self.y_mm,
            r[2][0] * x + r[2][1] * y + r[2][2] * z + self.z_mm,
        )


def rotation_rpy(roll_deg: float, pitch_deg: float, yaw_deg: float) -> Matrix3:
    """Rz(yaw) @ Ry(pitch) @ Rx(roll) as a row-major 3x3 matrix."""
    cr, sr = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
    cp, sp = math.cos(math.radians(pitch_deg)), math.sin(math.radians(pitch_deg))
    cy, sy = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def stud_centre_mm(x: float, y: float) -> tuple[float, float]:
    """Board-frame centre of stud ``(x, y)``; fractional indices give points between studs."""
    return ((x + 0.5) * STUD_PITCH_MM, (y + 0.5) * STUD_PITCH_MM)


def layer_top_mm(layer: int) -> float:
    """Height of the top surface of a brick on ``layer`` (0 = the plate's own surface)."""
    return layer * BRICK_HEIGHT_MM


def knob_top_mm(layer: int) -> float:
    """Height of the knob tops of a brick on ``layer`` (0 = the plate's knobs)."""
    return layer_top_mm(layer) + KNOB_HEIGHT_MM


def wrap_deg(angle_deg: float, period_deg: float = 360.0) -> float:
    """An angle folded into (-period/2, period/2]: (-180, 180] by default; a period of 180
    folds the direction of an axis (a knob pair) into (-90, 90]."""
    half = period_deg / 2
    a = math.fmod(angle_deg, period_deg)
    if a <= -half:
        a += period_deg
    elif a > half:
        a -= period_deg
    return a


def tilted_about_tool_y(pose: Pose, angle_deg: float) -> Pose:
    """``pose`` turned by ``angle_deg`` about its own y axis, about its origin (the TCP):
    the EiF tool's twist, which frees a pressed brick from below or releases a held one."""
    r = rotation_rpy(pose.roll_deg, pose.pitch_deg, pose.yaw_deg)
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    # r @ Ry(angle): columns x and z turn about y
    m = [[r[i][0] * c - r[i][2] * s, r[i][1], r[i][0] * s + r[i][2] * c] for i in range(3)]
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, -m[2][0]))))
    roll = math.degrees(math.atan2(m[2][1], m[2][2]))
    yaw = math.degrees(math.atan2(m[1][0], m[0][0]))
    return pose.model_copy(update={"roll_deg": roll, "pitch_deg": pitch, "yaw_deg": yaw})
