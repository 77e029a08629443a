"""The knob pair the servo measures, and its pose: which two fitted knobs one stud apart
form the pair (the paper's rule: those nearest the tool centre), a same-side refit of a
pair straddling the centre, one shared radius, and the pair's midpoint, yaw and offset.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from eif_exec.core.errors import PerceptionError
from eif_exec.core.geometry import STUD_PITCH_MM, wrap_deg
from perception.camera import CameraConfig
from perception.knob_fit import Knob, fit_mask
from perception.segment.base import Mask

PAIR_SPACING_TOLERANCE = 0.25
"""A pair's centres must be one stud apart, within this fraction."""


@dataclass(frozen=True, slots=True)
class PairPose:
    """The target knob pair and where it is relative to the calibrated reference."""

    knobs: tuple[Knob, Knob]
    midpoint_px: tuple[float, float]
    yaw_deg: float
    """Rotation of the pair from the reference yaw, folded into (-90, 90]; positive is
    clockwise in the image (from +u towards +v, v pointing down)."""
    offset_mm: tuple[float, float]
    """Midpoint minus the reference, in image axes (u right, v down), in mm at the knob tops."""


def pair_pose(
    knobs: Sequence[Knob],
    config: CameraConfig,
    height_mm: float | None = None,
    *,
    max_yaw_deg: float | None = None,
    spacing_tolerance: float = PAIR_SPACING_TOLERANCE,
    masks: Sequence[Mask] | None = None,
) -> PairPose:
    """The knob pair nearest the tool centre, its midpoint, yaw and offset.

    Of the knobs one stud apart, the two closest to the tool centre (the paper's rule; a
    stray detection that has no partner one stud away cannot win). ``max_yaw_deg`` keeps
    only pairs turned less than that from the reference: on a grid of knobs (a plate, a
    2-wide brick) the pairs across the expected one are one stud apart too, and a servo
    that knows roughly how the tool is turned must not take one of them.
    ``spacing_tolerance`` (a fraction of one stud at the height) bounds how far two knobs
    may be from one stud apart: a servo that knows its height can be strict, which keeps a
    knob of the brick and a lower knob beyond it (a stud short in perspective) from
    passing for a pair. A knob fitted smaller than a knob top at the height by more than
    that fraction is not a partner either: a lower knob looks smaller as well, and a mask
    fragment (a few dark pixels the segmenter took for a knob) gets a small circle, and
    near the tool centre it would otherwise win. With ``masks`` (those ``fit_knobs`` fitted
    ``knobs`` from) and ``config.knob_fit.same_side_pairs`` both knobs of the pair are
    refitted from the same side across it (``_same_sides``); then both take one radius,
    their mean. Raises ``PerceptionError`` when no pair qualifies.
    """
    if len(knobs) < 2:
        raise PerceptionError(f"no knob pair in view: {len(knobs)} knob(s) found")
    cu, cv = config.pair_reference_px
    z = config.peek_height_mm if height_mm is None else height_mm
    spacing_px = config.intrinsics.fx * STUD_PITCH_MM / z
    ref_yaw = config.calibration.yaw_deg
    min_r = (1 - spacing_tolerance) * config.knob_radius_px(height_mm)
    whole = [k for k in knobs if k.r >= min_r]
    best: tuple[float, Knob, Knob] | None = None
    for i, a in enumerate(whole):
        for b in whole[i + 1 :]:
            gap = math.hypot(a.u - b.u, a.v - b.v)
            if abs(gap - spacing_px) > spacing_tolerance * spacing_px:
                continue
            if max_yaw_deg is not None:
                angle = math.degrees(math.atan2(b.v - a.v, b.u - a.u))
                if abs(wrap_deg(angle - ref_yaw, 180.0)) > max_yaw_deg:
                    continue
            score = math.hypot(a.u - cu, a.v - cv) + math.hypot(b.u - cu, b.v - cv)
            if best is None or score < best[0]:
                best = (score, a, b)
    if best is None:
        within = "" if max_yaw_deg is None else f" within {max_yaw_deg:g} deg of the reference"
        small = len(knobs) - len(whole)
        smaller = f" ({small} fitted smaller than {min_r:.0f} px)" if small else ""
        raise PerceptionError(
            f"no knob pair in view: no two of the {len(knobs)} knobs{smaller} are one stud "
            f"({spacing_px:.0f} px) apart{within}"
        )
    _, a, b = best
    if masks is not None and config.knob_fit.same_side_pairs:
        a, b = _same_sides(a, b, masks, config, height_mm)
    # the two knobs are the same size: one radius (their mean) for both, so a difference
    # between their fitted radii does not move the midpoint or turn the pair
    shared = (a.r + b.r) / 2
    a, b = a.with_radius(shared), b.with_radius(shared)
    mid = ((a.u + b.u) / 2, (a.v + b.v) / 2)
    angle = math.degrees(math.atan2(b.v - a.v, b.u - a.u))
    yaw = wrap_deg(angle - ref_yaw, 180.0)
    mm_u, mm_v = config.mm_per_px(height_mm)
    offset = ((mid[0] - cu) * mm_u, (mid[1] - cv) * mm_v)
    return PairPose((a, b), mid, yaw, offset)


def _same_sides(
    a: Knob, b: Knob, masks: Sequence[Mask], config: CameraConfig, height_mm: float | None
) -> tuple[Knob, Knob]:
    """The pair refitted so that both knobs use the same bounding line across the pair
    (the masks are ``fit_knobs``'s, indexed by ``Knob.mask_index``).

    Along the pair the trusted lines face each other; across it (u for a pair stacked in
    v) the rule "the side nearer the tool centre" can pick the left edge of one knob and
    the right edge of the other when the pair straddles the centre, and then the
    difference of their centres holds twice the radius, whose error turns the pair. Both
    then take the side facing the tool centre from the pair's midpoint. Knobs without a
    known mask are returned as they are.
    """
    along_v = abs(b.v - a.v) >= abs(b.u - a.u)
    agree = a.su == b.su if along_v else a.sv == b.sv
    if agree or not all(0 <= k.mask_index < len(masks) for k in (a, b)):
        return a, b
    cu, cv = config.pair_reference_px
    if along_v:
        su = 1 if (a.u + b.u) / 2 >= cu else -1
        sides_a, sides_b = (su, a.sv), (su, b.sv)
    else:
        sv = 1 if (a.v + b.v) / 2 >= cv else -1
        sides_a, sides_b = (a.su, sv), (b.su, sv)
    return (
        fit_mask(masks[a.mask_index], a.mask_index, config, height_mm, sides_a),
        fit_mask(masks[b.mask_index], b.mask_index, config, height_mm, sides_b),
    )
