"""Tilt from the LED ring's reflection on the flat brick top (the paper's Sec. III-C).

The LED ring is concentric with the camera, so on a brick top parallel to the image plane
its reflection (a ring of small bright blobs) is centred on the calibrated reference pixel;
a tilted top shifts it by ``d`` px, and ``theta = arctan(d / f)`` per image axis.

``find_reflection`` is classical and adapts to exposure:

1. *Brick*: the coloured pixels (HSV saturation above ``SURROUND_MIN_SATURATION``), closed
   and with their holes filled. The grey-white tool around the brick is not brick; a
   reflection is (a washed-out one is a hole in the colour, enclosed by the brick).
2. *Dots*: local contrast of the whiteness (the smallest of B, G, R: a white highlight
   raises it far above any brick colour's, even on a yellow brick whose lightness is near
   the top already), a difference of Gaussians (an LED dot's scale minus the brick's).
   Pixels above a threshold adapted to the frame's exposure (a floor, a multiple of the
   contrast's robust spread over the brick, and a fraction of its peak) form blobs; blobs
   of one LED's size, on the brick and mostly outside the given knob masks, are the
   candidate dots, each centred on its contrast-weighted centroid.
3. *Ring*: every triple of dots proposes a circle; the one most dots lie on wins and is
   refitted to them (a consensus fit: stray highlights on the knob rims or the tool are
   outvoted). It must be small enough, centred on the brick top (not on the tool, where
   it would be a chance alignment of highlights, nor inside a knob mask, where the knob
   hides and clips the dots), and its dots must surround the centre.
4. *Patch*: where the dots merged into a saturated patch (common on the real frames), the
   largest bright hole in the brick's colour of plausible size and roundness is the
   reflection, centred on its centroid. A ring whose centre lies inside that patch still
   wins (it is the patch's own dots, and more precise).

It returns None rather than guessing when neither a credible ring nor a credible patch is
found.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

REFERENCE_WIDTH_PX = 640
"""Frame width the pixel sizes below refer to; they scale with ``width / 640``."""
SURROUND_MIN_SATURATION = 90
"""HSV saturation (0-255) above which a pixel is coloured brick, not the grey tool."""
CLOSE_PX = 7
"""Closing of the coloured region before its holes are filled, px at 640 px wide."""
SURROUND_BOX_PX = 41
SURROUND_MIN_BRICK_FRACTION = 0.4
"""A blob counts when this fraction of a box around it (px at 640 px wide) is brick."""
DOT_SIGMA_PX = 2.5
BACKGROUND_SIGMA_PX = 10.0
"""Scales (px at 640 px wide) of the difference of Gaussians on the whiteness: one LED
dot, and the brick top around it."""
MIN_CONTRAST = 6.0
NOISE_FACTOR = 3.0
PEAK_FRACTION = 0.3
"""A pixel is bright when its contrast (whiteness units, 0-255) exceeds all of ``MIN_CONTRAST``, the
median plus ``NOISE_FACTOR`` robust standard deviations of the contrast over the brick,
and ``PEAK_FRACTION`` of its largest value there."""
THRESHOLD_SUBSAMPLE = 7
"""Every this many brick pixels enter the threshold's statistics (they vary smoothly)."""
MIN_BLOB_AREA_PX = 12.0
MAX_BLOB_AREA_PX = 1500.0
"""Area range of one LED's reflection, px at 640 px wide."""
MIN_DOT_FILL = 0.4
"""A dot is compact: it fills at least this share of its enclosing circle (thin highlights
along edges do not)."""
MAX_DOT_AREA_RATIO = 3.0
"""The LEDs are alike: a ring's dots lie within this factor of their median area."""
MIN_BLOBS = 3
MAX_CANDIDATES = 24
"""At most this many dots (the nearest their mean) propose rings."""
MAX_RESIDUAL_PX = 2.0
MAX_RELATIVE_RESIDUAL = 0.08
"""A dot is on a ring when its distance from the circle is within the larger of
``MAX_RESIDUAL_PX`` (px at 640 px wide) and this fraction of the radius."""
MAX_RING_RADIUS_PX = 90.0
"""Largest plausible ring reflection radius, px at 640 px wide."""
MAX_ANGULAR_GAP_DEG = 180.0
MAX_ANGULAR_GAP_4_DEG = 230.0
"""The dots must surround the centre: no empty sector wider than this (three dots), or
than the second limit (four or more: a ring partly hidden by a knob or the tool)."""
MIN_PATCH_AREA_PX = 600.0
MAX_PATCH_AREA_PX = 30000.0
MIN_PATCH_FILL = 0.5
MIN_PATCH_WHITENESS = 160.0
"""A washed-out reflection: a hole in the brick's colour of this area range (px at 640 px
wide), filling at least this share of its enclosing circle, with at least this whiteness
min(B, G, R) (0-255) at its centroid."""

Blobs = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
"""(N, 2) weighted (u, v) centres in px, areas in px, fill ratios (area over the area of
the circle around the bounding box's longer side)."""


def _brick(image: NDArray[np.uint8], scale: float) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """The brick region (coloured, closed, holes filled) and its holes."""
    coloured = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)[:, :, 1] > SURROUND_MIN_SATURATION
    size = max(3, round(CLOSE_PX * scale) | 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    closed = cv2.morphologyEx(coloured.astype(np.uint8), cv2.MORPH_CLOSE, kernel)
    count, found = cv2.connectedComponents(1 - closed)
    labels = np.asarray(found, dtype=np.intp)
    is_hole = np.ones(count, dtype=bool)
    is_hole[0] = False
    is_hole[np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])] = False
    holes = np.asarray(is_hole[labels])
    return np.asarray((closed > 0) | holes), holes


def _whiteness(image: NDArray[np.uint8]) -> NDArray[np.float32]:
    """min(B, G, R) per pixel (0-255): high only where a pixel is white, whatever the brick."""
    b, g, r = cv2.split(image)
    return np.asarray(cv2.min(cv2.min(b, g), r), np.float32)


def _contrast(whiteness: NDArray[np.float32], scale: float) -> NDArray[np.float32]:
    """Local contrast of the whiteness: a Gaussian at a dot's scale minus the background (a
    twice-applied box filter of the same variance as a Gaussian of ``BACKGROUND_SIGMA_PX``:
    far cheaper at that width)."""
    near = cv2.GaussianBlur(whiteness, (0, 0), DOT_SIGMA_PX * scale)
    width = max(3, round(math.sqrt(6 * (BACKGROUND_SIGMA_PX * scale) ** 2 + 1)) | 1)
    background = cv2.blur(cv2.blur(whiteness, (width, width)), (width, width))
    return np.asarray(near - background, np.float32)


def _threshold(contrast: NDArray[np.float32], brick: NDArray[np.bool_]) -> float:
    """The exposure-adaptive contrast threshold over the brick (see ``NOISE_FACTOR``)."""
    values = (contrast[brick] if brick.any() else contrast.ravel())[::THRESHOLD_SUBSAMPLE]
    median = float(np.median(values))
    spread = 1.4826 * float(np.median(np.abs(values - median)))
    return max(MIN_CONTRAST, median + NOISE_FACTOR * spread, PEAK_FRACTION * float(values.max()))


def _components(
    mask: NDArray[np.bool_],
    weight: NDArray[np.float32],
    knob_masks: Sequence[NDArray[np.bool_]] | None,
    area_range: tuple[float, float],
) -> Blobs:
    """Connected components of ``mask`` in the area range and mostly off the knobs."""
    count, found, stats, plain = cv2.connectedComponentsWithStats(mask.astype(np.uint8))
    labels = np.asarray(found, dtype=np.intp)
    area = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
    keep = (area >= area_range[0]) & (area <= area_range[1])
    keep[0] = False
    if knob_masks:
        on_knob = np.zeros(mask.shape, dtype=bool)
        for knob in knob_masks:
            on_knob |= knob
        keep &= np.bincount(labels[on_knob], minlength=count) * 2 < area
    index = np.flatnonzero(keep)
    centres = np.empty((index.size, 2))
    for row, k in enumerate(index):
        x, y, w, h = (int(c) for c in stats[k, :4])
        roi = np.where(labels[y : y + h, x : x + w] == k, weight[y : y + h, x : x + w], 0)
        m = cv2.moments(np.asarray(roi, np.float32))
        if m["m00"] > 0:
            centres[row] = (x + m["m10"] / m["m00"], y + m["m01"] / m["m00"])
        else:  # no weight on it (saturated flat, say): its plain centroid
            centres[row] = plain[k]
    extent = np.maximum(stats[index, cv2.CC_STAT_WIDTH], stats[index, cv2.CC_STAT_HEIGHT])
    return centres, area[index], area[index] / (math.pi * (extent / 2.0) ** 2)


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


def _circles(triples: NDArray[np.float64]) -> NDArray[np.float64]:
    """(M, 3) circles (u, v, radius) through (M, 3, 2) point triples; radius inf if collinear."""
    a, b, c = triples[:, 0], triples[:, 1], triples[:, 2]
    d = 2 * (
        a[:, 0] * (b[:, 1] - c[:, 1])
        + b[:, 0] * (c[:, 1] - a[:, 1])
        + c[:, 0] * (a[:, 1] - b[:, 1])
    )
    sa, sb, sc = (np.sum(p**2, axis=1) for p in (a, b, c))
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (sa * (b[:, 1] - c[:, 1]) + sb * (c[:, 1] - a[:, 1]) + sc * (a[:, 1] - b[:, 1])) / d
        v = (sa * (c[:, 0] - b[:, 0]) + sb * (a[:, 0] - c[:, 0]) + sc * (b[:, 0] - a[:, 0])) / d
    radius = np.hypot(a[:, 0] - u, a[:, 1] - v)
    return np.column_stack([u, v, np.where(np.isfinite(radius), radius, np.inf)])


def _ring_centre(dots: Blobs, scale: float) -> tuple[float, float] | None:
    """The centre of the best-supported credible ring through the dots, or None.

    Only compact dots (``MIN_DOT_FILL``) count. Every triple of dot centres proposes a
    circle no larger than ``MAX_RING_RADIUS_PX``; the one with most centres on it (then the
    smallest radius) wins, dots of unlike size are dropped (``MAX_DOT_AREA_RATIO``) and the
    circle is refitted to the rest."""
    compact = dots[2] >= MIN_DOT_FILL
    points, areas = dots[0][compact], dots[1][compact]
    if len(points) > MAX_CANDIDATES:
        centre = points.mean(axis=0)
        order = np.argsort(np.hypot(*(points - centre).T))
        points, areas = points[order[:MAX_CANDIDATES]], areas[order[:MAX_CANDIDATES]]
    if len(points) < MIN_BLOBS:
        return None
    max_radius = MAX_RING_RADIUS_PX * scale
    triples = np.array(list(itertools.combinations(range(len(points)), 3)))
    circles = _circles(points[triples])
    circles = circles[circles[:, 2] <= max_radius]
    if circles.size == 0:
        return None
    distances = np.hypot(
        points[None, :, 0] - circles[:, 0, None], points[None, :, 1] - circles[:, 1, None]
    )
    tolerance = np.maximum(MAX_RESIDUAL_PX * scale, MAX_RELATIVE_RESIDUAL * circles[:, 2])
    on = np.abs(distances - circles[:, 2, None]) <= tolerance[:, None]
    best = np.lexsort((circles[:, 2], -np.count_nonzero(on, axis=1)))[0]  # most dots, smallest
    ring_areas = areas[on[best]]
    median = float(np.median(ring_areas))
    alike = (ring_areas <= MAX_DOT_AREA_RATIO * median) & (
        ring_areas * MAX_DOT_AREA_RATIO >= median
    )
    on_ring = points[on[best]][alike]
    if len(on_ring) < MIN_BLOBS:
        return None
    cu, cv, radius = _fit_circle(on_ring)
    gap_limit = MAX_ANGULAR_GAP_DEG if len(on_ring) == MIN_BLOBS else MAX_ANGULAR_GAP_4_DEG
    credible = 0 < radius <= max_radius and _largest_gap_deg(on_ring, cu, cv) <= gap_limit
    return (cu, cv) if credible else None


def find_reflection(
    image: NDArray[np.uint8],
    *,
    knob_masks: Sequence[NDArray[np.bool_]] | None = None,
    search_radius_px: float | None = None,
) -> tuple[float, float] | None:
    """The (u, v) px centre of the LED ring's reflection in a BGR frame, or None.

    ``knob_masks`` (H x W bool): dots and patches mostly inside any of them are ignored, as
    the tilt is read from the flat brick top, not the domed knob. ``search_radius_px``:
    only dots and patches centred within this distance of the image centre count. None
    means no credible ring or patch (see the module docstring); a frame without
    reflection does not raise.
    """
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected a BGR H x W x 3 frame, got shape {image.shape}")
    height, width = image.shape[:2]
    scale = width / REFERENCE_WIDTH_PX
    brick, holes = _brick(image, scale)
    box = max(3, round(SURROUND_BOX_PX * scale) | 1)
    near_brick = cv2.blur(brick.astype(np.float32), (box, box)) >= SURROUND_MIN_BRICK_FRACTION
    whiteness = _whiteness(image)
    contrast = _contrast(whiteness, scale)
    bright = (contrast > _threshold(contrast, brick)) & near_brick
    dots = _components(
        bright, contrast, knob_masks, (MIN_BLOB_AREA_PX * scale**2, MAX_BLOB_AREA_PX * scale**2)
    )
    patches = _components(
        holes, whiteness, knob_masks, (MIN_PATCH_AREA_PX * scale**2, MAX_PATCH_AREA_PX * scale**2)
    )
    if search_radius_px is not None:
        dots, patches = (
            _near_centre(b, (width / 2, height / 2), search_radius_px) for b in (dots, patches)
        )
    ring = _ring_centre(dots, scale)
    on_knob = any(_inside(mask, ring) for mask in knob_masks or ()) if ring is not None else False
    if ring is not None and (on_knob or not _inside(brick, ring)):
        ring = None  # centred on the tool: chance highlights; on a knob: dots cut by its rim
    patch = _patch(patches, whiteness)
    if patch is None:
        return ring
    centre, radius = patch
    if ring is not None and math.hypot(ring[0] - centre[0], ring[1] - centre[1]) <= radius:
        return ring
    return centre


def _inside(region: NDArray[np.bool_], point: tuple[float, float]) -> bool:
    u, v = round(point[0]), round(point[1])
    return 0 <= v < region.shape[0] and 0 <= u < region.shape[1] and bool(region[v, u])


def _near_centre(blobs: Blobs, centre: tuple[float, float], radius: float) -> Blobs:
    centres, areas, fills = blobs
    near = np.hypot(centres[:, 0] - centre[0], centres[:, 1] - centre[1]) <= radius
    return centres[near], areas[near], fills[near]


def _patch(
    patches: Blobs, whiteness: NDArray[np.float32]
) -> tuple[tuple[float, float], float] | None:
    """The largest credible washed-out patch: its centre (u, v) and equivalent radius, px."""
    centres, areas, fills = patches
    best: tuple[tuple[float, float], float] | None = None
    for (u, v), area, fill in zip(centres, areas, fills, strict=True):
        r = math.sqrt(area / math.pi)
        lit = float(whiteness[round(v), round(u)]) >= MIN_PATCH_WHITENESS
        if fill >= MIN_PATCH_FILL and lit and (best is None or r > best[1]):
            best = ((float(u), float(v)), r)
    return best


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
