"""How far a pair reading can be trusted: the confidence every measurement carries.

Three signs of a bad reading, each from what the fit already has:

- **residual**: the share of each knob's mask outside its fitted circle (the first term
  of Algorithm 1's cost). A mask that is not a knob top, two knobs merged into one mask, or
  glare eating into it leave much of it outside.
- **completeness**: the share of the fitted circle the mask covers. Low when a knob is
  cut by the frame or the tool's bore, or half lost to glare: the fit then rests on fewer
  edges.
- **radius agreement**: the fitted radius against the radius the pair's measured height
  gives (``pair.pair_height_mm``): knobs one stud apart at height z are ``fx * 2.4 / z``
  px in radius. A pair whose knobs are not the size their spacing says (a knob of the
  brick with one of the plate beyond it, a fragment) disagrees.

``confidence`` folds them into one number in [0, 1]: the product of the worst knob's
inside share, a completeness term that only counts below ``COMPLETE_ENOUGH`` and the radius
agreement's term that falls to 0 at ``RADIUS_DISAGREEMENT``. The servo moves only on a
reading at or above its ``min_confidence``.

**Accepted or refused**: a reading is accepted at or above the camera config's threshold
(``Segmentation.min_confidence``; unset: the model's calibrated one, ``MIN_CONFIDENCE_KEY``
in its ONNX metadata, else ``DEFAULT_MIN_CONFIDENCE``). ``calibrated_threshold`` calibrates
it against error: on labelled frames, the lowest threshold at which no reading more than
``max_error_px`` off is accepted (``eif-exec adapt`` writes it into the model it makes).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from eif_exec.core.geometry import KNOB_DIAMETER_MM
from perception.camera import CameraConfig
from perception.knob_fit import Knob
from perception.pair import PairPose
from perception.segment.base import Mask

DEFAULT_MIN_CONFIDENCE = 0.15
"""The threshold of a model without a calibrated one (the shipped model: on its own look,
every labelled legoscope-studs frame it reads at or above it is within 8 px,
tests/perception/test_accepted.py)."""
MIN_CONFIDENCE_KEY = "eif.min_confidence"
"""The ONNX metadata key of a model's calibrated threshold."""
MAX_ACCEPTED_ERROR_PX = 8.0
"""The contract of an accepted reading on labelled frames: at most this far off (px at 640
px wide; about 0.24 mm at the 25 mm peek height)."""
CALIBRATION_MARGIN = 0.02
"""``calibrated_threshold`` puts the threshold this far above the most confident reading
that was too far off."""

COMPLETE_ENOUGH = 0.6
"""A circle covered this much by its mask or more costs no confidence."""
RADIUS_DISAGREEMENT = 0.2
"""A fitted radius this fraction off the measured height's radius gives confidence 0."""


@dataclass(frozen=True, slots=True)
class Quality:
    residual: float
    """The largest share of a pair knob's mask outside its circle."""
    completeness: float
    """The smallest share of a pair knob's circle its mask covers."""
    radius_error: float
    """The largest relative difference of a pair knob's fitted radius from the measured
    height's."""
    confidence: float

    def parts(self) -> dict[str, float]:
        """The confidence's parts, rounded for display."""
        return {
            "residual": round(self.residual, 4),
            "completeness": round(self.completeness, 4),
            "radius_error": round(self.radius_error, 4),
        }


def pair_quality(pair: PairPose, masks: Sequence[Mask], config: CameraConfig) -> Quality:
    """The quality of ``pair`` as fitted from ``masks`` (see the module)."""
    r_height = config.intrinsics.fx * (KNOB_DIAMETER_MM / 2) / pair.height_mm
    residual, completeness, radius_error = 0.0, 1.0, 0.0
    for k in pair.knobs:
        inside, area, covered = _overlap(k, masks)
        if area > 0:
            residual = max(residual, 1 - inside / area)
        completeness = min(completeness, covered)
        if math.isfinite(r_height) and r_height > 0:
            radius_error = max(radius_error, abs(k.r - r_height) / r_height)
    confidence = (
        (1 - residual)
        * min(1.0, completeness / COMPLETE_ENOUGH)
        * max(0.0, 1 - radius_error / RADIUS_DISAGREEMENT)
    )
    return Quality(residual, completeness, radius_error, confidence)


def _overlap(k: Knob, masks: Sequence[Mask]) -> tuple[int, int, float]:
    """Mask pixels inside the knob's circle, the mask's pixels, the share of the circle
    (its part inside the frame) the mask covers; (0, 0, 0) for a knob without its mask."""
    if not 0 <= k.mask_index < len(masks):
        return 0, 0, 0.0
    mask = masks[k.mask_index]
    m8 = mask.view(np.uint8)
    h, w = m8.shape[:2]
    # the circle's box, clipped to the frame: the only place mask and circle can overlap
    x0, y0 = max(0, math.floor(k.u - k.r) - 1), max(0, math.floor(k.v - k.r) - 1)
    x1, y1 = min(w, math.ceil(k.u + k.r) + 2), min(h, math.ceil(k.v + k.r) + 2)
    n = cv2.countNonZero(m8)
    disc = math.pi * k.r * k.r
    if x1 <= x0 or y1 <= y0 or disc <= 0:
        return 0, n, 0.0
    circle = np.zeros((y1 - y0, x1 - x0), np.uint8)
    centre = (round((k.u - x0) * 16), round((k.v - y0) * 16))
    cv2.circle(circle, centre, round(k.r * 16), 1, -1, cv2.LINE_8, 4)
    inside = cv2.countNonZero(cv2.bitwise_and(m8[y0:y1, x0:x1], circle))
    return inside, n, min(1.0, inside / disc)


def model_threshold(metadata: dict[str, str], where: str = "model") -> float | None:
    """A model's calibrated threshold from its ONNX ``metadata`` (None: it has none);
    ``ValueError`` naming ``where`` for a value that is not a number in [0, 1]."""
    raw = metadata.get(MIN_CONFIDENCE_KEY)
    if raw is None:
        return None
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{where}: metadata {MIN_CONFIDENCE_KEY} must be in [0, 1], got {raw!r}")
    return value


def calibrated_threshold(
    readings: Sequence[tuple[float, float]],
    max_error_px: float = MAX_ACCEPTED_ERROR_PX,
    floor: float = DEFAULT_MIN_CONFIDENCE,
) -> float:
    """The lowest threshold (at least ``floor``) at which none of ``readings`` (confidence,
    error px against the labels) more than ``max_error_px`` off is accepted: the most
    confident such reading's confidence plus ``CALIBRATION_MARGIN`` (at most 1)."""
    bad = [c for c, e in readings if not e <= max_error_px]
    if not bad:
        return floor
    return min(1.0, max(floor, max(bad) + CALIBRATION_MARGIN))
