"""A job's video: its endoscope frames with their measurement drawn, beside the board as
built at that moment, made from the job's recording after the job.

One video frame per camera frame of the recording (``/eif/camera``), played at ``FPS``:
on the left the frame with its ``/eif/annotations`` drawn by the one drawing of a
measurement (``perception.overlay``), on the right a top view of the build from the
``/eif/scene`` updates so far (bricks in their scene colours, lower layers first, zoomed
to the structure), and under both the time into the job and the bricks placed. A
recording without camera frames gives one video frame per scene update.

The video is VP8 in WebM: royalty free, played by every Chromium build (H.264 depends on
the build), and written by OpenCV's ``VideoWriter`` through the FFmpeg it bundles (libvpx;
its H.264 encoder wants a hardware device here), so no dependency is added.
:func:`cached_timelapse` builds it once, beside the recording (``timelapse_path``), into a
temporary file renamed into place when whole: a reader never sees half a video, and two
builds of one file wait for each other.
See ``docs/recording.md``.
"""

from __future__ import annotations

import base64
import math
import os
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from eif_exec.core.errors import EifError
from eif_exec.core.geometry import BRICK_HEIGHT_MM
from eif_exec.recorder.read import stream_messages
from perception.overlay import Circle, Cross, Dot, Polyline, Rgba, Shape, Text, draw

FPS = 10.0
"""Video frames per second: a house's ~700 camera frames play in about a minute."""
PANE_PX = 360
"""Height of the camera pane and side of the board pane, in pixels."""
CAPTION_PX = 28
SUFFIX = ".timelapse.webm"
FOURCC = "VP80"
TOPICS = {"/eif/camera", "/eif/annotations", "/eif/scene"}
DEFAULT_ASPECT = 4 / 3
"""The camera pane's width over height when the recording has no frame to measure."""
_BG = (24, 24, 24)
_PLATE_MARGIN_MM = 8.0


class TimelapseError(EifError):
    """The video could not be made (no encoder for VP8, or nothing to show)."""


@dataclass(frozen=True, slots=True)
class Timelapse:
    """A made video: where, how many frames, at what rate."""

    path: Path
    frames: int
    fps: float


def timelapse_path(recording: Path) -> Path:
    """Where the video of ``recording`` (``JOB.mcap``) is kept: ``JOB.timelapse.webm``."""
    return recording.with_name(recording.stem + SUFFIX)


# -- reading the recording --------------------------------------------------------------------


def _rgba(c: dict[str, Any]) -> Rgba:
    return (float(c["r"]), float(c["g"]), float(c["b"]), float(c["a"]))


def _px(p: dict[str, Any]) -> tuple[float, float]:
    return (float(p["x"]), float(p["y"]))


POINTS, LINE_STRIP, LINE_LIST = 1, 3, 4


def annotation_shapes(message: dict[str, Any]) -> list[Shape]:
    """A ``foxglove.ImageAnnotations`` message back as ``perception.overlay`` shapes (the
    recorder wrote them from those shapes: drawn again, the frame looks as it did live)."""
    shapes: list[Shape] = []
    for c in message.get("circles", []):
        fill = _rgba(c["fill_color"])
        shapes.append(
            Circle(
                _px(c["position"]),
                float(c["diameter"]) / 2.0,
                _rgba(c["outline_color"]),
                float(c["thickness"]),
                fill if fill[3] > 0 else None,
            )
        )
    for p in message.get("points", []):
        points = [_px(q) for q in p["points"]]
        colour = _rgba(p["outline_color"])
        if p["type"] == POINTS:
            shapes.extend(Dot(q, float(p["thickness"]), colour) for q in points)
        elif p["type"] == LINE_LIST and len(points) == 4 and points[2][0] == points[3][0]:
            # a crosshair (``Cross``): its horizontal, then its vertical stroke
            (a, b), half = points[0], (points[1][0] - points[0][0]) / 2.0
            shapes.append(Cross((a + half, b), half, colour))
        elif p["type"] == LINE_LIST:
            shapes.extend(
                Polyline((points[i], points[i + 1]), colour, float(p["thickness"]))
                for i in range(0, len(points) - 1, 2)
            )
        else:
            shapes.append(Polyline(tuple(points), colour, float(p["thickness"])))
    for t in message.get("texts", []):
        shapes.append(
            Text(
                _px(t["position"]),
                str(t["text"]),
                _rgba(t["text_color"]),
                float(t["font_size"]),
                _rgba(t["background_color"]),
            )
        )
    return shapes


@dataclass(slots=True)
class _Box:
    """A scene cube seen from above: centre and size (mm, board frame), z, colour, state."""

    x: float
    y: float
    sx: float
    sy: float
    z: float
    colour: Rgba
    state: str


def _box(entity: dict[str, Any]) -> _Box | None:
    cubes = entity.get("cubes") or []
    if not cubes:
        return None
    cube = cubes[0]
    pos, size = cube["pose"]["position"], cube["size"]
    meta = {m["key"]: m["value"] for m in entity.get("metadata", [])}
    return _Box(
        float(pos["x"]) * 1e3, float(pos["y"]) * 1e3, float(size["x"]) * 1e3,
        float(size["y"]) * 1e3, float(pos["z"]) * 1e3, _rgba(cube["color"]),
        meta.get("state", ""),
    )  # fmt: skip


class Board:
    """The build as the scene updates so far describe it (the plate and each brick)."""

    def __init__(self) -> None:
        self.plate: _Box | None = None
        self.bricks: dict[str, _Box] = {}
        self.seen: dict[str, _Box] = {}
        """Every brick ever in the scene (the zoom keeps a removed brick's place in view)."""

    def update(self, message: dict[str, Any]) -> None:
        for d in message.get("deletions", []):
            self.bricks.pop(str(d["id"]), None)
        for entity in message.get("entities", []):
            box = _box(entity)
            if box is None:
                continue
            if entity["id"] == "plate":
                self.plate = box
            else:
                self.bricks[str(entity["id"])] = box
                self.seen[str(entity["id"])] = box

    def placed(self) -> tuple[int, int]:
        """(bricks placed, bricks in the scene)."""
        return sum(b.state == "placed" for b in self.bricks.values()), len(self.bricks)

    def extent(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) in mm to show: the bricks ever seen with a margin, else the
        plate."""
        boxes = list(self.seen.values()) or ([self.plate] if self.plate else [])
        if not boxes:
            return (0.0, 0.0, 100.0, 100.0)
        m = _PLATE_MARGIN_MM if self.seen else 0.0
        return (
            min(b.x - b.sx / 2 for b in boxes) - m,
            min(b.y - b.sy / 2 for b in boxes) - m,
            max(b.x + b.sx / 2 for b in boxes) + m,
            max(b.y + b.sy / 2 for b in boxes) + m,
        )

    def render(self, side: int) -> np.ndarray:
        """A ``side`` x ``side`` BGR top view (board +y up), lower layers drawn first."""
        image = np.full((side, side, 3), _BG, np.uint8)
        x0, y0, x1, y1 = self.extent()
        scale = (side - 16) / max(x1 - x0, y1 - y0, 1e-6)
        ox = (side - (x1 - x0) * scale) / 2 - x0 * scale
        oy = (side - (y1 - y0) * scale) / 2 - y0 * scale

        def corners(b: _Box) -> tuple[tuple[int, int], tuple[int, int]]:
            u0, u1 = ox + (b.x - b.sx / 2) * scale, ox + (b.x + b.sx / 2) * scale
            v0 = side - (oy + (b.y + b.sy / 2) * scale)
            v1 = side - (oy + (b.y - b.sy / 2) * scale)
            return (round(u0), round(v0)), (round(u1) - 1, round(v1) - 1)

        if self.plate is not None:
            cv2.rectangle(image, *corners(self.plate), _bgr(self.plate.colour), -1)
        bricks = sorted(self.bricks.values(), key=lambda b: b.z)
        top = max((b.z for b in bricks), default=0.0)
        for b in bricks:
            a, c = corners(b)
            if b.colour[3] < 0.5:  # pending: an outline, the plate showing through
                cv2.rectangle(image, a, c, _bgr(b.colour), 1)
                continue
            # each layer under the top one a shade darker: the courses stay apart
            shade = max(0.45, 1.0 - 0.18 * round((top - b.z) / BRICK_HEIGHT_MM))
            colour = _bgr(b.colour)
            cv2.rectangle(image, a, c, tuple(round(v * shade) for v in colour), -1)
            cv2.rectangle(image, a, c, (20, 20, 20), 1)  # neighbours and layers stay apart
        return image


def _bgr(c: Rgba) -> tuple[int, int, int]:
    return (round(c[2] * 255), round(c[1] * 255), round(c[0] * 255))


@dataclass(slots=True)
class _Frame:
    t_ns: int
    image: np.ndarray | None


def _frames(recording: Path, board: Board) -> Iterator[_Frame]:
    """Each camera frame (decoded, its annotations drawn) with ``board`` updated to the
    scene at that moment."""
    pending: tuple[int, np.ndarray] | None = None
    for m in stream_messages(recording, TOPICS):
        if m.topic == "/eif/annotations" and pending is not None and m.log_time_ns == pending[0]:
            shapes = annotation_shapes(m.json())
            yield _Frame(pending[0], draw(pending[1], shapes) if shapes else pending[1])
            pending = None
            continue
        if pending is not None:  # a frame without its annotations
            yield _Frame(*pending)
            pending = None
        if m.topic == "/eif/camera":
            data = np.frombuffer(base64.b64decode(m.json()["data"]), np.uint8)
            image = cv2.imdecode(data, cv2.IMREAD_COLOR)
            if image is not None:
                pending = (m.log_time_ns, image)
        elif m.topic == "/eif/scene":
            board.update(m.json())
    if pending is not None:
        yield _Frame(*pending)


def _scene_frames(recording: Path, board: Board) -> Iterator[_Frame]:
    """One frame without a camera image per scene update (a recording without frames)."""
    for m in stream_messages(recording, {"/eif/scene"}):
        board.update(m.json())
        yield _Frame(m.log_time_ns, None)


# -- writing the video ------------------------------------------------------------------------


def _even(n: int) -> int:
    return n + (n % 2)


def _caption(canvas: np.ndarray, text: str) -> None:
    h = canvas.shape[0]
    cv2.putText(
        canvas, text, (8, h - 9), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (235, 235, 235), 1, cv2.LINE_AA
    )


def _video_frames(recording: Path, board: Board) -> Iterator[_Frame]:
    shown = False
    for frame in _frames(recording, board):
        shown = True
        yield frame
    if not shown:
        board.bricks.clear()  # the zoom keeps every brick seen: the same from the first frame
        yield from _scene_frames(recording, board)


def _writer(out: Path, width: int, height: int, fps: float) -> cv2.VideoWriter:
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter.fourcc(*FOURCC), fps, (width, height))
    if not writer.isOpened():
        raise TimelapseError(
            f"OpenCV cannot write {FOURCC} to {out.name} (no libvpx in its FFmpeg)"
        )
    return writer


def build_timelapse(recording: Path, out: Path, *, fps: float = FPS) -> Timelapse:
    """Write the video of ``recording`` to ``out`` (a ``.webm`` path), streaming the
    recording; ``TimelapseError`` if nothing in it can be shown or VP8 cannot be written."""
    board = Board()
    writer: cv2.VideoWriter | None = None
    cam = (0, PANE_PX)  # (width, height) of the camera pane, set by the first frame
    start = 0
    frames = 0
    try:
        for frame in _video_frames(recording, board):
            if writer is None:
                shape = frame.image.shape if frame.image is not None else None
                aspect = shape[1] / shape[0] if shape is not None else DEFAULT_ASPECT
                cam = (_even(round(PANE_PX * aspect)), PANE_PX)
                writer = _writer(out, cam[0] + PANE_PX, PANE_PX + CAPTION_PX, fps)
                start = frame.t_ns
            canvas = np.full((PANE_PX + CAPTION_PX, cam[0] + PANE_PX, 3), _BG, np.uint8)
            if frame.image is not None:
                canvas[:PANE_PX, : cam[0]] = cv2.resize(
                    frame.image, cam, interpolation=cv2.INTER_AREA
                )
            canvas[:PANE_PX, cam[0] :] = board.render(PANE_PX)
            done, total = board.placed()
            seconds = max(0.0, (frame.t_ns - start) / 1e9)
            _caption(canvas, f"t {_clock(seconds)}   bricks placed {done} / {total}")
            writer.write(canvas)
            frames += 1
    finally:
        if writer is not None:
            writer.release()
    if frames == 0:
        raise TimelapseError(f"{recording.name} holds no camera frame and no scene to show")
    return Timelapse(out, frames, fps)


def _clock(seconds: float) -> str:
    m, s = divmod(math.floor(seconds), 60)
    return f"{m:d}:{s:02d}"


_LOCKS: dict[Path, threading.Lock] = {}
_LOCKS_LOCK = threading.Lock()


def cached_timelapse(recording: Path) -> Path:
    """The video of ``recording``, made now unless a whole one newer than the recording is
    already beside it; concurrent calls for one recording make it once."""
    out = timelapse_path(recording)
    with _LOCKS_LOCK:
        lock = _LOCKS.setdefault(out, threading.Lock())
    with lock:
        try:
            if out.stat().st_mtime_ns >= recording.stat().st_mtime_ns:
                return out
        except FileNotFoundError:
            pass
        tmp = out.with_name(f".{out.stem}.{os.getpid()}.{threading.get_ident()}.webm")
        try:
            build_timelapse(recording, tmp)
            os.replace(tmp, out)
        finally:
            tmp.unlink(missing_ok=True)
    return out
