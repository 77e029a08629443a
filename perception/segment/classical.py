"""A model-free knob segmenter: OpenCV only, a dependency-light fallback for the ONNX model.

Pipeline (on a frame downscaled ``downscale`` times, for speed):

1. *Brick*: the saturated pixels (the tool interface is grey/white, low saturation), the
   largest connected region, closed and with its holes filled, so the LED reflections
   (small near-white blobs) and the white LEGO lettering count as brick.
2. *Rim evidence*: a knob top's rim shows as a thin dark line on the brick (the brick top
   around a knob has the knob's colour, so colour alone cannot separate them). The value
   channel is opened (removes small bright specks) and black-hatted (keeps thin dark
   lines); the result is kept only well inside the brick (its border with the tool is a
   strong edge too) and away from near-white reflections.
3. *Knob centres*: the rim evidence is correlated with an elliptical ring of the expected
   knob radius; peaks are taken greedily, each suppressing a 1.6-radius neighbourhood,
   while they reach ``min_relative_score`` of the best one (at most ``max_knobs``).
4. *Masks*: the filled ellipse of the expected radius at each centre, intersected with
   the brick region at full resolution (so a knob cut off by the tool is clipped).

Measured on the 65 real frames of ``legoscope-studs`` (``benchmarks/bench_classical.py``):
see the report in that script's docstring. It is a fallback: a knob whose rim is washed
out, or the LED reflection flower between two knobs, can give a missed or displaced knob.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from perception.camera import CameraConfig
from perception.segment.base import Image, Mask

REFERENCE_WIDTH_PX = 640
"""Frame width the default camera's knob radius refers to (``Intrinsics.width``)."""
BRICK_MIN_SATURATION = 90
"""HSV saturation (0-255) above which a pixel is coloured brick rather than the grey tool."""
REFLECTION_MAX_SATURATION = 90
REFLECTION_MIN_VALUE = 150
"""Near-white pixels (low saturation, bright) inside the brick: LED reflections, lettering."""
MIN_BRICK_AREA_FRACTION = 0.5
"""The brick region must cover at least this fraction of one expected knob's area."""
NMS_RADIUS_FACTOR = 1.6
"""Peaks closer than this many knob radii to a stronger one are the same knob."""
# Structuring-element sizes and the ring's half-width, as fractions of the knob radius
# at the working resolution (about 20 px at 640 px wide and the default 4x downscale).
CLOSE_FRACTION = 0.35
INTERIOR_EROSION_FRACTION = 0.25
LINE_FRACTION = 0.15
REFLECTION_DILATION_FRACTION = 0.15
RING_HALF_WIDTH_FRACTION = 0.05
MIN_KERNEL_PX = 3


def _u8(array: object) -> NDArray[np.uint8]:
    """An OpenCV result as a typed uint8 array (no copy when it already is one)."""
    return np.asarray(array, dtype=np.uint8)


def _odd_kernel(radius_small: float, fraction: float) -> NDArray[np.uint8]:
    size = max(MIN_KERNEL_PX, round(radius_small * fraction) | 1)
    return _u8(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))


def _ring_kernel(rx: float, ry: float, half_width: float) -> NDArray[np.float32]:
    """A normalised elliptical annulus (radii rx, ry px; half-width along x in px)."""
    hx, hy = math.ceil(rx + 2 * half_width + 1), math.ceil(ry + 2 * half_width + 1)
    y, x = np.mgrid[-hy : hy + 1, -hx : hx + 1].astype(np.float32)
    # Distance from the centre in units of rx along the ray: the ellipse sits at rx.
    radial = np.sqrt((x / rx) ** 2 + (y / ry) ** 2) * rx
    ring = (np.abs(radial - rx) <= max(half_width, 0.5)).astype(np.float32)
    kernel: NDArray[np.float32] = ring / ring.sum()
    return kernel


def _fill_holes(region: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """``region`` (0/1) with every hole not connected to the frame border filled."""
    padded = np.pad(region, 1)
    outside = padded.copy()
    cv2.floodFill(outside, None, (0, 0), 1)
    filled: NDArray[np.uint8] = (padded | (1 - outside))[1:-1, 1:-1]
    return filled


class ClassicalSegmenter:
    """Knob-top instance masks from colour, rim lines and the known knob size.

    ``radius_px`` is the knob top's horizontal radius in the frame's pixels; by default
    ``CameraConfig().knob_radius_px()`` (about 80 px) scaled by ``frame width / 640``.
    ``aspect`` is the vertical over horizontal radius: 1 for square pixels; frames resized
    to a different aspect ratio (the ``legoscope-studs`` frames, 640x480 stretched to
    640x640, measure about 1.2) need it. ``downscale`` is the working-resolution divisor.
    Returns no masks when no coloured brick of at least half a knob's area is in view.
    """

    def __init__(
        self,
        radius_px: float | None = None,
        *,
        aspect: float = 1.0,
        downscale: int = 4,
        max_knobs: int = 4,
        min_relative_score: float = 0.3,
    ) -> None:
        if radius_px is not None and not radius_px > 0:
            raise ValueError(f"radius_px must be positive, got {radius_px}")
        if not aspect > 0 or downscale < 1 or max_knobs < 1 or not 0 < min_relative_score <= 1:
            raise ValueError("aspect > 0, downscale >= 1, max_knobs >= 1, 0 < score <= 1")
        self.radius_px = radius_px
        self.aspect = aspect
        self.downscale = downscale
        self.max_knobs = max_knobs
        self.min_relative_score = min_relative_score
        self._default_radius_px = CameraConfig().knob_radius_px()
        self._ring_cache: dict[tuple[float, float], NDArray[np.float32]] = {}

    def radius_for(self, width: int) -> float:
        """The horizontal knob radius (px) used for a frame ``width`` px wide."""
        if self.radius_px is not None:
            return self.radius_px
        return self._default_radius_px * width / REFERENCE_WIDTH_PX

    def _ring(self, rx: float, ry: float) -> NDArray[np.float32]:
        key = (rx, ry)
        if key not in self._ring_cache:
            self._ring_cache[key] = _ring_kernel(rx, ry, rx * RING_HALF_WIDTH_FRACTION)
        return self._ring_cache[key]

    def segment(self, image: Image) -> list[Mask]:
        """Instance masks (H x W bool) of the knob tops in a BGR frame, strongest first."""
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"expected a BGR H x W x 3 frame, got shape {image.shape}")
        height, width = image.shape[:2]
        rx_full = self.radius_for(width)
        ry_full = rx_full * self.aspect
        rx, ry = rx_full / self.downscale, ry_full / self.downscale
        small_size = (max(1, width // self.downscale), max(1, height // self.downscale))
        small = cv2.resize(image, small_size, interpolation=cv2.INTER_AREA)
        hsv = _u8(cv2.cvtColor(small, cv2.COLOR_BGR2HSV))
        sat, val = hsv[:, :, 1], hsv[:, :, 2]

        brick = self._brick_region(sat, rx)
        if brick is None or brick.sum() < MIN_BRICK_AREA_FRACTION * math.pi * rx * ry:
            return []
        evidence = self._rim_evidence(sat, val, brick, rx)
        score = np.asarray(cv2.filter2D(evidence, cv2.CV_32F, self._ring(rx, ry)), np.float32)
        centres = self._peaks(score, rx, ry)
        if not centres:
            return []

        brick_full = _u8(cv2.resize(brick * 255, (width, height), interpolation=cv2.INTER_LINEAR))
        masks: list[Mask] = []
        axes = (round(rx_full), round(ry_full))
        for u, v in centres:
            disc = np.zeros((height, width), dtype=np.uint8)
            centre = (
                round((u + 0.5) * width / small_size[0]),
                round((v + 0.5) * height / small_size[1]),
            )
            cv2.ellipse(disc, centre, axes, 0, 0, 360, 255, -1)
            mask = (disc & brick_full) >= 128
            if mask.any():
                masks.append(mask)
        return masks

    @staticmethod
    def _brick_region(sat: NDArray[np.uint8], rx: float) -> NDArray[np.uint8] | None:
        """The largest saturated region (0/1), closed and hole-filled; None if there is none."""
        coloured = (sat > BRICK_MIN_SATURATION).astype(np.uint8)
        coloured = _u8(cv2.morphologyEx(coloured, cv2.MORPH_CLOSE, _odd_kernel(rx, CLOSE_FRACTION)))
        count, labels, stats, _ = cv2.connectedComponentsWithStats(coloured)
        if count < 2:
            return None
        largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        return _fill_holes((labels == largest).astype(np.uint8))

    @staticmethod
    def _rim_evidence(
        sat: NDArray[np.uint8], val: NDArray[np.uint8], brick: NDArray[np.uint8], rx: float
    ) -> NDArray[np.float32]:
        """Thin-dark-line strength inside the brick, away from its border and reflections."""
        line_kernel = _odd_kernel(rx, LINE_FRACTION)
        opened = cv2.morphologyEx(val, cv2.MORPH_OPEN, line_kernel)
        lines = cv2.morphologyEx(opened, cv2.MORPH_BLACKHAT, line_kernel)
        interior = _u8(cv2.erode(brick, _odd_kernel(rx, INTERIOR_EROSION_FRACTION)))
        reflections = ((sat < REFLECTION_MAX_SATURATION) & (val > REFLECTION_MIN_VALUE)).astype(
            np.uint8
        )
        reflections = _u8(cv2.dilate(reflections, _odd_kernel(rx, REFLECTION_DILATION_FRACTION)))
        keep = interior & (1 - reflections)
        evidence = np.asarray(cv2.GaussianBlur(lines, (3, 3), 0), dtype=np.float32)
        weighted: NDArray[np.float32] = evidence * keep
        return weighted

    def _peaks(self, score: NDArray[np.float32], rx: float, ry: float) -> list[tuple[int, int]]:
        """Greedy non-maximum suppression: (u, v) peaks at the working resolution."""
        work = score.copy()
        _, best, _, _ = cv2.minMaxLoc(work)
        if best <= 0:
            return []
        suppress = (round(NMS_RADIUS_FACTOR * rx), round(NMS_RADIUS_FACTOR * ry))
        peaks: list[tuple[int, int]] = []
        while len(peaks) < self.max_knobs:
            _, value, _, (u, v) = cv2.minMaxLoc(work)
            if value <= 0 or value < self.min_relative_score * best:
                break
            peaks.append((int(u), int(v)))
            cv2.ellipse(work, (int(u), int(v)), suppress, 0, 0, 360, 0.0, -1)
        return peaks
