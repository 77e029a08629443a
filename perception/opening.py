"""The tool's opening as a calibrated image mask: where the camera sees past the tool.

``CameraConfig.opening_mask`` names an image file at the intrinsics' size, non-zero where
the scene shows through the tool's bore (one frame of the empty tool against a bright
ground, thresholded, is such a calibration). ``blocked`` gives, for a frame of a size, the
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
from perception.camera import CameraConfig
from perception.segment.base import Mask

CUT_MARGIN_PX = 2.0
"""A boundary pixel this near the frame's border or the tool may be theirs, not a knob's."""


def blocked(config: CameraConfig, shape: tuple[int, int]) -> Mask:
    """Pixels of an ``(h, w)`` frame within ``CUT_MARGIN_PX`` of its border or of the tool
    (``config.opening_mask``). Raises ``PerceptionError`` for an opening mask that cannot be
    read or whose size is not the frame's."""
    return _blocked(config.opening_mask, shape)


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
