"""The Foxglove messages of a recording, built from our data: camera images, their
calibration, image annotations, the scene of plate and bricks, frame transforms and log
lines.

Pure functions to the message dicts (or, for images, the JSON bytes) that Foxglove's own
schemas in ``schemas`` describe; no file I/O. ``mcap_recorder.McapRecorder`` decides what to write
when and writes it. Units: the messages are in metres and seconds as Foxglove expects;
the arguments are in mm, degrees and ns since the epoch, as everywhere in eif-exec.
"""

from __future__ import annotations

import base64
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from eif_exec.core.bricks import brick_type
from eif_exec.core.geometry import BRICK_HEIGHT_MM, PLATE_HEIGHT_MM, STUD_PITCH_MM, Pose
from eif_exec.program import RobotPose
from eif_exec.recorder import schemas
from perception.camera import CameraConfig
from perception.overlay import Circle, Cross, Dot, Polyline, overlay
from perception.report import MeasurementReport

ROOT_FRAME = "robot_base"
BOARD_FRAME = "board"
STOCK_FRAME = "stock"
TOOL_FRAME = "eif_tool"
CAMERA_FRAME = "eif_camera"

BrickState = Literal["pending", "placed", "defective", "removed"]

Color = tuple[float, float, float, float]
STATE_COLORS: dict[str, Color] = {
    "pending": (0.62, 0.62, 0.62, 0.25),
    "placed": (0.18, 0.72, 0.30, 1.0),
    "defective": (0.90, 0.15, 0.15, 1.0),
}
"""Scene colours (r, g, b, a in 0..1) per brick state; a removed brick is deleted."""
PLATE_COLOR: Color = (0.22, 0.27, 0.33, 1.0)
BRICK_GAP_MM = 0.2
"""Drawn bricks are this much smaller than their footprint, so neighbours stay distinct."""

_NONE = (0.0, 0.0, 0.0, 0.0)


def dumps(message: dict[str, Any]) -> bytes:
    """A message as compact JSON; ``ValueError`` on a NaN or infinity (not JSON)."""
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()


def _time(t_ns: int) -> dict[str, int]:
    t_ns = max(t_ns, 0)
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _color(c: Color) -> dict[str, float]:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


def _vec(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": x, "y": y, "z": z}


def quaternion_rpy(roll_deg: float, pitch_deg: float, yaw_deg: float) -> dict[str, float]:
    """The unit quaternion (x, y, z, w) of ``Pose``'s rotation Rz(yaw) Ry(pitch) Rx(roll)."""
    hr, hp, hy = (math.radians(a) / 2 for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr = math.cos(hr), math.sin(hr)
    cp, sp = math.cos(hp), math.sin(hp)
    cy, sy = math.cos(hy), math.sin(hy)
    return {
        "x": sr * cp * cy - cr * sp * sy,
        "y": cr * sp * cy + sr * cp * sy,
        "z": cr * cp * sy - sr * sp * cy,
        "w": cr * cp * cy + sr * sp * sy,
    }


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_CAMERA_IN_TOOL = {"x": math.sqrt(0.5), "y": -math.sqrt(0.5), "z": 0.0, "w": 0.0}
"""Nominal orientation of the camera's optical frame (Foxglove's: +x right in the image, +y
down, +z into it) in the tool: +x = tool -y, +y = tool -x, +z = tool -z (looking down the
tool axis), as the executor reads images (``executor.motion.image_to_robot``) and the
simulator renders them; 180 deg about (x - y) / sqrt 2. Not a calibration."""


def _pose(x_mm: float, y_mm: float, z_mm: float, orientation: dict[str, float]) -> dict[str, Any]:
    return {"position": _vec(x_mm / 1e3, y_mm / 1e3, z_mm / 1e3), "orientation": orientation}


# --- camera ------------------------------------------------------------------------------


def compressed_image(t_ns: int, jpeg: bytes, frame_id: str) -> bytes:
    """A ``foxglove.CompressedImage`` of a JPEG, already as JSON bytes (``data`` base64)."""
    # Built by hand: base64 needs no JSON escaping, and json.dumps would scan ~70 kB.
    stamp = _time(t_ns)
    return b"".join(
        (
            b'{"timestamp":{"sec":%d,"nsec":%d},"frame_id":' % (stamp["sec"], stamp["nsec"]),
            json.dumps(frame_id).encode(),
            b',"data":"',
            base64.b64encode(jpeg),
            b'","format":"jpeg"}',
        )
    )


def camera_calibration(t_ns: int, camera: CameraConfig, frame_id: str) -> dict[str, Any]:
    """A ``foxglove.CameraCalibration`` of the EiF camera: the pinhole intrinsics perception
    measures with (``camera.intrinsics``: size, fx, fy, cx, cy in px), no distortion
    (``plumb_bob`` with D = 0: the camera config has no distortion terms), K the 3x3 and P
    the 3x4 row-major matrices of those intrinsics, R the identity (a monocular camera).
    ``frame_id`` must be the images' own: Foxglove pairs a calibration with an image only
    when the two frame ids agree."""
    intr = camera.intrinsics
    cx, cy = intr.centre
    fx, fy = intr.fx, intr.fy
    return {
        "timestamp": _time(t_ns),
        "frame_id": frame_id,
        "width": intr.width,
        "height": intr.height,
        "distortion_model": "plumb_bob",
        "D": [0.0, 0.0, 0.0, 0.0, 0.0],
        "K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "P": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    }


def _points_annotation(
    stamp: dict[str, int],
    kind: str,
    points: Iterable[tuple[float, float]],
    color: Color,
    size: float,
) -> dict[str, Any]:
    return {
        "timestamp": stamp,
        "type": schemas.POINTS_TYPE[kind],
        "points": [{"x": u, "y": v} for u, v in points],
        "outline_color": _color(color),
        "outline_colors": [],
        "fill_color": _color(color if kind == "POINTS" else _NONE),
        "thickness": size,
    }


def image_annotations(t_ns: int, report: MeasurementReport | None) -> dict[str, Any]:
    """A ``foxglove.ImageAnnotations`` message for one frame's measurement: the one drawing
    of a measurement (``perception.overlay``) as Foxglove's circles, points and texts, in
    image pixels. No measurement: an empty message."""
    stamp = _time(t_ns)
    circles: list[dict[str, Any]] = []
    points: list[dict[str, Any]] = []
    texts: list[dict[str, Any]] = []
    for s in overlay(report) if report is not None else ():
        if isinstance(s, Circle):
            circles.append(
                {
                    "timestamp": stamp,
                    "position": {"x": s.centre[0], "y": s.centre[1]},
                    "diameter": 2.0 * s.radius,
                    "thickness": s.thickness,
                    "fill_color": _color(s.fill or _NONE),
                    "outline_color": _color(s.colour),
                }
            )
        elif isinstance(s, Dot):
            points.append(_points_annotation(stamp, "POINTS", [s.centre], s.colour, s.diameter))
        elif isinstance(s, Cross):
            u, v = s.centre
            h = s.half
            cross = [(u - h, v), (u + h, v), (u, v - h), (u, v + h)]
            points.append(_points_annotation(stamp, "LINE_LIST", cross, s.colour, 2.0))
        elif isinstance(s, Polyline):
            points.append(_points_annotation(stamp, "LINE_STRIP", s.points, s.colour, s.thickness))
        else:
            texts.append(
                {
                    "timestamp": stamp,
                    "position": {"x": s.at[0], "y": s.at[1]},
                    "text": s.text,
                    "font_size": s.size_px,
                    "text_color": _color(s.colour),
                    "background_color": _color(s.background),
                }
            )
    return {"circles": circles, "points": points, "texts": texts}


# --- scene -------------------------------------------------------------------------------


@dataclass(slots=True)
class SceneBrick:
    """A brick as the scene draws it: ``at`` (x, y, layer) in studs and layers of the
    board, ``rot`` 0 or 90, and its ``state`` (which the recorder updates)."""

    id: str
    type: str
    at: tuple[int, int, int]
    rot: int
    state: BrickState


def _entity(
    stamp: dict[str, int], entity_id: str, cube: dict[str, Any], meta: dict[str, str]
) -> dict[str, Any]:
    entity: dict[str, Any] = {
        "timestamp": stamp,
        "frame_id": BOARD_FRAME,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True,
        "metadata": [{"key": k, "value": v} for k, v in meta.items()],
    }
    for name in schemas.SCENE_ENTITY_PRIMITIVES:
        entity[name] = []
    entity["cubes"] = [cube]
    return entity


def plate_entity(t_ns: int, board_studs: tuple[int, int]) -> dict[str, Any]:
    """The ``foxglove.SceneEntity`` ``plate``: the assembly plate of ``board_studs`` (x, y)
    studs, its top at z = 0 of the board frame."""
    nx, ny = board_studs
    sx, sy = nx * STUD_PITCH_MM, ny * STUD_PITCH_MM
    cube = {
        "pose": _pose(sx / 2, sy / 2, -PLATE_HEIGHT_MM / 2, _IDENTITY),
        "size": _vec(sx / 1e3, sy / 1e3, PLATE_HEIGHT_MM / 1e3),
        "color": _color(PLATE_COLOR),
    }
    return _entity(_time(t_ns), "plate", cube, {"studs": f"{nx}x{ny}"})


def brick_entity(t_ns: int, b: SceneBrick) -> dict[str, Any]:
    """The ``foxglove.SceneEntity`` of a brick (id = the brick's id) in the board frame,
    coloured by its state (``STATE_COLORS``); ``KeyError`` for a ``removed`` brick, which
    is deleted rather than drawn."""
    nx, ny = brick_type(b.type).size(b.rot)
    x, y, layer = b.at
    cube = {
        "pose": _pose(
            (x + nx / 2) * STUD_PITCH_MM,
            (y + ny / 2) * STUD_PITCH_MM,
            (layer - 0.5) * BRICK_HEIGHT_MM,
            _IDENTITY,
        ),
        "size": _vec(
            (nx * STUD_PITCH_MM - BRICK_GAP_MM) / 1e3,
            (ny * STUD_PITCH_MM - BRICK_GAP_MM) / 1e3,
            (BRICK_HEIGHT_MM - BRICK_GAP_MM) / 1e3,
        ),
        "color": _color(STATE_COLORS[b.state]),
    }
    meta = {"type": b.type, "at": f"{x},{y},{layer}", "rot": str(b.rot), "state": b.state}
    return _entity(_time(t_ns), b.id, cube, meta)


def scene_update(
    t_ns: int, bricks: Iterable[SceneBrick], board_studs: tuple[int, int] | None
) -> dict[str, Any]:
    """A ``foxglove.SceneUpdate`` of ``bricks`` (a ``removed`` one as a deletion), preceded
    by the plate when ``board_studs`` is given (a whole scene rather than a change)."""
    entities = [] if board_studs is None else [plate_entity(t_ns, board_studs)]
    deletions = []
    for b in bricks:
        if b.state == "removed":
            deletions.append({"timestamp": _time(t_ns), "type": 0, "id": b.id})
        else:
            entities.append(brick_entity(t_ns, b))
    return {"deletions": deletions, "entities": entities}


# --- transforms and logs -----------------------------------------------------------------


def frame_transform(
    t_ns: int,
    parent: str,
    child: str,
    xyz_mm: tuple[float, float, float],
    rotation: dict[str, float],
) -> dict[str, Any]:
    """A ``foxglove.FrameTransform``: ``child``'s pose in ``parent``, the translation in mm
    (written in metres), ``rotation`` a unit quaternion (x, y, z, w)."""
    return {
        "timestamp": _time(t_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": _vec(xyz_mm[0] / 1e3, xyz_mm[1] / 1e3, xyz_mm[2] / 1e3),
        "rotation": rotation,
    }


def pose_transform(t_ns: int, child: str, pose: Pose | RobotPose) -> dict[str, Any]:
    """The ``foxglove.FrameTransform`` ``robot_base -> child`` of a pose in the robot frame."""
    q = quaternion_rpy(pose.roll_deg, pose.pitch_deg, pose.yaw_deg)
    return frame_transform(t_ns, ROOT_FRAME, child, (pose.x_mm, pose.y_mm, pose.z_mm), q)


def static_transforms(t_ns: int, board_pose: Pose, stock_pose: Pose) -> list[dict[str, Any]]:
    """The transforms that do not move during a job: ``robot_base -> board``, ``robot_base
    -> stock`` and the nominal ``eif_tool -> eif_camera``, in that order."""
    return [
        pose_transform(t_ns, BOARD_FRAME, board_pose),
        pose_transform(t_ns, STOCK_FRAME, stock_pose),
        frame_transform(t_ns, TOOL_FRAME, CAMERA_FRAME, (0.0, 0.0, 0.0), _CAMERA_IN_TOOL),
    ]


def log_message(t_ns: int, level: int, name: str, message: str) -> dict[str, Any]:
    """A ``foxglove.Log`` line; ``level`` is Foxglove's (1 debug, 2 info, 3 warning,
    4 error, 5 fatal, 0 unknown), ``name`` the source (``job``, ``step``, a device, ...)."""
    return {
        "timestamp": _time(t_ns),
        "level": level,
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    }
