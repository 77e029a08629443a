"""The tool's opening as a calibrated image mask: where the camera sees past the tool.

``CameraConfig.opening_mask`` names an image file at the intrinsics' size, non-zero where
the scene shows through the tool's bore (one frame of the empty tool against a bright
ground, thresholded, is such a calibration; ``measure_opening`` measures one from frames
of different views, as ``eif-exec adapt`` does); "shipped" (the default) is the shipped tool's,
for frames of its size. ``blocked`` gives, for a frame of a size, the
pixels a knob's boundary there may be the tool's or the frame's edge instead of its own:
those within ``CUT_MARGIN_PX`` of the frame's border or of the tool. Without an opening
mask only the frame's border is blocked.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import cv2
import numpy as np

from eif_exec.core.errors import PerceptionError
from perception.camera import SHIPPED_OPENING, CameraConfig
from perception.segment.base import Mask

SHIPPED_FILE = Path(__file__).resolve().parent / "models" / "opening-640x480.png"
SHIPPED_SIZE = (640, 480)
"""The shipped tool's opening (``CameraConfig.opening_mask`` "shipped", the default): used
for frames of this size only; a camera of another size has no opening known. The file is
``sim.eif_render.simulated_opening(CameraConfig())`` written as a PNG (0 / 255); a test holds
the two equal, so a change to the simulated tool writes it again:
``python -c "import cv2; from perception.camera import CameraConfig; from sim.eif_render
import simulated_opening; cv2.imwrite('perception/models/opening-640x480.png',
simulated_opening(CameraConfig()).astype('uint8') * 255)"``."""
TOOL_MARGIN_PX = 12
"""Where a mask's edge is read as the knob's own (``knob_fit.from_visible_edge``'s arc,
``perception.chords``), ``blocked`` grown by this much more: a segmenter's mask at the
tool's soft edge runs a few pixels off the calibrated opening, and where the knob shows
only as a sliver between the tool and its own rim, up to three of the model's input pixels
(4 frame px each at 640 px wide) short of it. (4 px kept the first; 8 px still let the
second through on the rendered sweep's corner jogs: docs/performance-history.md.)"""
CUT_MARGIN_PX = 2.0
"""A boundary pixel this near the frame's border or the tool may be theirs, not a knob's."""


def blocked(config: CameraConfig, shape: tuple[int, int]) -> Mask:
    """Pixels of an ``(h, w)`` frame within ``CUT_MARGIN_PX`` of its border or of the tool
    (``config.opening_mask``). Raises ``PerceptionError`` for an opening mask that cannot be
    read or whose size is not the frame's."""
    return _blocked(_opening_file(config, shape), shape)


def _opening_file(config: CameraConfig, shape: tuple[int, int]) -> str | None:
    """The opening mask file for frames of ``shape``: "shipped" is the shipped tool's only
    for the shipped camera's size and principal point (the simulated tool's bore is centred
    there)."""
    if config.opening_mask != SHIPPED_OPENING:
        return config.opening_mask
    h, w = shape
    shipped = (w, h) == SHIPPED_SIZE and config.intrinsics.centre == (w / 2, h / 2)
    return str(SHIPPED_FILE) if shipped else None


def has_opening(config: CameraConfig, shape: tuple[int, int]) -> bool:
    """Whether frames of ``shape`` have a tool opening mask (``config.opening_mask``)."""
    return _opening_file(config, shape) is not None


def blocked_within(config: CameraConfig, shape: tuple[int, int], margin_px: int) -> Mask:
    """``blocked`` grown by ``margin_px`` more (``TOOL_MARGIN_PX`` where a mask's edge is
    read): a segmenter's mask at the tool's soft edge may end a few pixels short of, or
    past, the calibrated opening, and that edge is the tool's, not the knob's."""
    return _grown(_opening_file(config, shape), shape, margin_px)


@functools.lru_cache(maxsize=8)
def _grown(path: str | None, shape: tuple[int, int], margin_px: int) -> Mask:
    base = _blocked(path, shape)
    if margin_px <= 0:
        return base
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin_px + 1,) * 2)
    out = cv2.dilate(base.view(np.uint8), kernel).astype(bool)
    out.setflags(write=False)
    return out


def border(shape: tuple[int, int]) -> Mask:
    """Pixels of an ``(h, w)`` frame within ``CUT_MARGIN_PX`` of its border."""
    return _blocked(None, shape)


@functools.lru_cache(maxsize=8)
def _blocked(path: str | None, shape: tuple[int, int]) -> Mask:
    h, w = shape
    margin = math.ceil(CUT_MARGIN_PX)
    out = np.ones((h, w), dtype=bool)
    out[margin : h - margin, margin : w - margin] = False
    if path is not None:
        opening = read_opening(path)
        if opening.shape != (h, w):
            raise PerceptionError(
                f"{path}: the tool's opening mask is {opening.shape[1]}x{opening.shape[0]} "
                f"px, the frame {w}x{h} px"
            )
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1,) * 2)
        tool = cv2.dilate((~opening).astype(np.uint8), kernel).astype(bool)
        out |= tool
    out.setflags(write=False)
    return out


def read_opening(path: str | Path) -> Mask:
    """The opening mask file as booleans (non-zero: seen through the tool)."""
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise PerceptionError(f"{path}: the tool's opening mask is missing or unreadable")
    return np.asarray(image > 0, dtype=bool)


STILL_SPREAD = 1e-3
"""Frames whose brightness (each over its median) varies less than this nowhere change."""
OPENING_MIN_FRAMES = 4
"""``measure_opening`` needs at least this many frames of different views."""


def measure_opening(images: list[np.ndarray]) -> Mask:
    """The tool's opening measured from frames of different views (the scene moves under
    the camera, the tool does not): the pixels whose brightness (each frame over its median
    first, so a change of exposure or LED level is not taken for the scene moving) changes
    across the frames more than Otsu's threshold of that change splits them at, closed,
    its largest component with its holes filled (the LED's reflection stays put in every
    frame). Where the scene is alike in every frame (the same brick colour at the bore's
    edge) it is measured short: a conservative opening. ``PerceptionError`` for fewer than
    ``OPENING_MIN_FRAMES`` frames, frames of different sizes, or frames that do not change."""
    if len(images) < OPENING_MIN_FRAMES:
        raise PerceptionError(
            f"measuring the tool's opening needs {OPENING_MIN_FRAMES} frames or more, "
            f"got {len(images)}"
        )
    shape = images[0].shape[:2]
    if any(i.shape[:2] != shape for i in images):
        raise PerceptionError("measuring the tool's opening needs frames of one size")
    grey = np.stack(
        [cv2.GaussianBlur(cv2.cvtColor(i, cv2.COLOR_BGR2GRAY), (0, 0), 2.0) for i in images]
    ).astype(np.float32)
    # each frame at one brightness: a change of exposure or LED level between frames
    # changes the tool's pixels too, and is not the scene moving
    grey /= np.maximum(np.median(grey, axis=(1, 2), keepdims=True), 1.0)
    spread = grey.std(axis=0)
    if float(spread.max()) < STILL_SPREAD:
        raise PerceptionError("nothing changes across the frames: no opening measured")
    scaled = np.asarray(np.clip(spread / max(float(spread.max()), 1e-6) * 255, 0, 255), np.uint8)
    _, moving = cv2.threshold(scaled, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))
    moving = cv2.morphologyEx(moving, cv2.MORPH_CLOSE, kernel)
    moving = cv2.morphologyEx(moving, cv2.MORPH_OPEN, kernel)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(moving)
    h, w = shape
    if count < 2:
        raise PerceptionError("nothing changes across the frames: no opening measured")
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    region = (labels == largest).astype(np.uint8)
    filled = region.copy()
    flood = np.zeros((h + 2, w + 2), np.uint8)
    cv2.floodFill(filled, flood, (0, 0), 1)
    holes = filled == 0
    return np.asarray(region.astype(bool) | holes, dtype=bool)
