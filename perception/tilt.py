"""Tilt from the LED ring's reflection on the flat brick top (the paper's Sec. III-C).

The LED ring is concentric with the camera, so on a brick top parallel to the image plane
its reflection (a ring of small bright blobs) is centred on the calibrated reference pixel;
a tilted top shifts it by ``d`` px, and ``theta = arctan(d / f)`` per image axis.

``find_reflection`` is classical: near-white pixels (bright, unsaturated), small
connected components whose surroundings are coloured (a reflection sits on the brick,
unlike the white tool interface), minus those inside given knob masks; then a circle is
fitted to the blob centres, dropping the worst outlier while the fit is poor. It returns
None rather than guessing when fewer than ``MIN_BLOBS`` blobs remain, when they do not
surround their centre (largest angular gap above ``MAX_ANGULAR_GAP_DEG``), or when the
ring is implausibly large or ragged.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

REFERENCE_WIDTH_PX = 640
"""Frame width the pixel sizes below refer to; they scale with ``width / 640``."""
MIN_VALUE = 210
MAX_SATURATION = 110
"""HSV thresholds (0-255) of a reflection pixel: near-white."""
MIN_BLOB_AREA_PX = 12.0
MAX_BLOB_AREA_PX = 1500.0
"""Area range of one LED's reflection, px at 640 px wide."""
MAX_RING_RADIUS_PX = 140.0
"""Largest plausible ring reflection radius, px at 640 px wide."""
SURROUND_MIN_SATURATION = 90
SURROUND_MIN_COLOURED_FRACTION = 0.4
SURROUND_BOX_PX = 41
"""A blob counts when this fraction of a box around it (px at 640 px wide) is coloured."""
MIN_BLOBS = 3
MAX_RELATIVE_RESIDUAL = 0.25
"""RMS distance of blob centres from the fitted circle, over its radius."""
MAX_ANGULAR_GAP_DEG = 180.0
"""The blobs must surround the centre: no empty sector wider than this."""


def _blob_centres(
    image: NDArray[np.uint8], knob_masks: Sequence[NDArray[np.bool_]] | None, scale: float
) -> NDArray[np.float64]:
    """(N, 2) (u, v) centres of the candidate reflection blobs."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    sat, val = hsv[:, :, 1], hsv[:, :, 2]
    white = ((val >= MIN_VALUE) & (sat <= MAX_SATURATION)).astype(np.uint8)
    count, labels, stats, centroids = cv2.connectedComponentsWithStats(white)
    area = stats[1:, cv2.CC_STAT_AREA]
    keep = (area >= MIN_BLOB_AREA_PX * scale**2) & (area <= MAX_BLOB_AREA_PX * scale**2)
    if knob_masks:
        on_knob = np.zeros(sat.shape, dtype=bool)
        for mask in knob_masks:
            on_knob |= mask
        inside = np.bincount(labels[on_knob], minlength=count)[1:]
        keep &= inside * 2 < area
    box = max(3, round(SURROUND_BOX_PX * scale) | 1)
    coloured = cv2.blur((sat > SURROUND_MIN_SATURATION).astype(np.float32), (box, box))
    centres = centroids[1:][keep]
    if centres.size == 0:
        return np.empty((0, 2))
    us = np.clip(np.round(centres[:, 0]).astype(int), 0, sat.shape[1] - 1)
    vs = np.clip(np.round(centres[:, 1]).astype(int), 0, sat.shape[0] - 1)
    result: NDArray[np.float64] = centres[coloured[vs, us] >= SURROUND_MIN_COLOURED_FRACTION]
    return result


def _fit_circle(points: NDArray[np.float64]) -> tuple[float, float, float]:
    """Least-squares (Kasa) circle (u, v, radius) through >= 3 points."""
    u, v = points[:, 0], points[:, 1]
    design = np.column_stack([u, v, np.ones_like(u)])
    (a, b, c), *_ = np.linalg.lstsq(design, u**2 + v**2, rcond=None)
    cu, cv = a / 2, b / 2
    return float(cu), float(cv), float(math.sqrt(max(c + cu**2 + cv**2, 0.0)))


def _largest_gap_deg(points: NDArray[np.float64], cu: float, cv: float) -> float:
    angles = np.sort(np.degrees(np.arctan2(points[:, 1] - cv, points[:, 0] - cu)))
    gaps = np.diff(np.concatenate([angles, angles[:1] + 360.0]))
    return float(gaps.max())


def find_reflection(
    image: NDArray[np.uint8],
    *,
    knob_masks: Sequence[NDArray[np.bool_]] | None = None,
    search_radius_px: float | None = None,
) -> tuple[float, float] | None:
    """The (u, v) px centre of the LED ring's reflection in a BGR frame, or None.

    ``knob_masks`` (H x W bool): blobs mostly inside any of them are ignored, as the tilt
    is read from the flat brick top, not the domed knob. ``search_radius_px``: only blobs
    within this distance of the image centre count. None means no credible ring (see
    the module docstring); the function does not raise on a frame without reflection.
    """
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected a BGR H x W x 3 frame, got shape {image.shape}")
    height, width = image.shape[:2]
    scale = width / REFERENCE_WIDTH_PX
    points = _blob_centres(image, knob_masks, scale)
    if search_radius_px is not None:
        offsets = points - np.array([width / 2, height / 2])
        points = points[np.hypot(offsets[:, 0], offsets[:, 1]) <= search_radius_px]
    while len(points) >= MIN_BLOBS:
        cu, cv, radius = _fit_circle(points)
        distances = np.hypot(points[:, 0] - cu, points[:, 1] - cv)
        residuals = np.abs(distances - radius)
        rms = float(np.sqrt(np.mean(residuals**2)))
        if radius > 0 and rms <= MAX_RELATIVE_RESIDUAL * radius:
            credible = (
                radius <= MAX_RING_RADIUS_PX * scale
                and _largest_gap_deg(points, cu, cv) <= MAX_ANGULAR_GAP_DEG
            )
            return (cu, cv) if credible else None
        points = np.delete(points, int(np.argmax(residuals)), axis=0)
    return None


def tilt_deg(
    reflection_px: tuple[float, float], reference_px: tuple[float, float], fx: float, fy: float
) -> tuple[float, float]:
    """The paper's ``theta = arctan(d / f)`` per axis, degrees.

    ``d = reflection - reference`` in px (u to the right, v down), ``fx``, ``fy`` the focal
    lengths in px. Sign convention: ``theta_x > 0`` when the reflection lies right of the
    reference (+u), ``theta_y > 0`` when it lies below it (+v); each angle is the tilt of
    the brick top's normal projected on that image axis. Which physical roll/pitch that is
    depends on the tool's mounting and is the caller's mapping.
    """
    if not fx > 0 or not fy > 0:
        raise ValueError(f"focal lengths must be positive, got fx={fx}, fy={fy}")
    dx = reflection_px[0] - reference_px[0]
    dy = reflection_px[1] - reference_px[1]
    return math.degrees(math.atan2(dx, fx)), math.degrees(math.atan2(dy, fy))
