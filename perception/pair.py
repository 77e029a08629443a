"""The knob pair the servo measures, and its pose: which two fitted knobs one stud apart
form the pair (the paper's rule: those nearest the tool centre), a same-side refit of a
pair straddling the centre, one shared radius, and the pair's midpoint, yaw and offset.
A spanning pair (``spacing`` studs apart, the compiler's ``spanning_pair`` peek) is found
and measured the same way, its pitch that many studs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from eif_exec.core.errors import PerceptionError
from eif_exec.core.geometry import KNOB_DIAMETER_MM, STUD_PITCH_MM, wrap_deg
from perception import opening
from perception.camera import CameraConfig
from perception.chords import across_from_chords
from perception.knob_fit import Knob, fit_knobs, fit_mask
from perception.segment.base import Mask

PAIR_SPACING_TOLERANCE = 0.25
"""A pair's centres must be one stud apart, within this fraction."""
REFIT_BEYOND = 0.15
"""``locate_pair`` keeps the peek height's fit of a pair measured within this fraction of
the peek height, and fits the knobs again at the measured height beyond it."""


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
    height_mm: float
    """The camera's height above the knob tops, measured from the pair (``pair_height_mm``)."""
    fit_height_mm: float
    """The height the knobs were fitted at and the offset converted to mm with."""
    spacing: int = 1
    """How many studs apart the pair's knobs are (1: adjacent)."""


def pair_pose(
    knobs: Sequence[Knob],
    config: CameraConfig,
    height_mm: float | None = None,
    *,
    max_yaw_deg: float | None = None,
    spacing_tolerance: float = PAIR_SPACING_TOLERANCE,
    masks: Sequence[Mask] | None = None,
    heights_mm: tuple[float, float] | None = None,
    spacing: int = 1,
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
    their mean, and (``config.knob_fit.across`` chords) their coordinate across the pair
    from their chords where these are whole (``perception.chords``). ``heights_mm``
    (near, far) accepts a pair one stud apart at any height between (the knobs fitted at
    ``height_mm``; ``locate_pair`` then fits them again at the pair's measured height).
    ``spacing``: the pair's knobs are that many studs apart (a spanning pair; "one stud"
    above reads "``spacing`` studs", and the tolerance is a fraction of that pitch).
    Raises ``PerceptionError`` when no pair qualifies.
    """
    if spacing < 1:
        raise ValueError(f"a pair's spacing is a whole number of studs, not {spacing}")
    if len(knobs) < 2:
        raise PerceptionError(f"no knob pair in view: {len(knobs)} knob(s) found")
    cu, cv = config.pair_reference_px
    z = config.peek_height_mm if height_mm is None else height_mm
    near, far = (z, z) if heights_mm is None else heights_mm
    pitch_mm = spacing * STUD_PITCH_MM
    spacing_px = config.intrinsics.fx * pitch_mm / z
    lo = (1 - spacing_tolerance) * config.intrinsics.fx * pitch_mm / far
    hi = (1 + spacing_tolerance) * config.intrinsics.fx * pitch_mm / near
    ref_yaw = config.calibration.yaw_deg
    min_r = (1 - spacing_tolerance) * config.knob_radius_px(height_mm)
    whole = [k for k in knobs if k.r >= min_r]
    if spacing > 1 and masks is not None:
        whole = _whole_masks(whole, masks, (1 - spacing_tolerance) * config.knob_radius_px(far))
    best: tuple[float, Knob, Knob] | None = None
    for i, a in enumerate(whole):
        for b in whole[i + 1 :]:
            gap = math.hypot(a.u - b.u, a.v - b.v)
            if not lo <= gap <= hi:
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
        apart = f"{spacing_px:.0f} px" if heights_mm is None else f"{lo:.0f}-{hi:.0f} px"
        studs = "one stud" if spacing == 1 else f"{spacing} studs"
        raise PerceptionError(
            f"no knob pair in view: no two of the {len(knobs)} knobs{smaller} are {studs} "
            f"({apart}) apart{within}"
        )
    _, a, b = best
    if masks is not None and config.knob_fit.same_side_pairs:
        a, b = _same_sides(a, b, masks, config, height_mm)
    # the two knobs are the same size: one radius (their mean) for both, so a difference
    # between their fitted radii does not move the midpoint or turn the pair
    shared = (a.r + b.r) / 2
    a, b = a.with_radius(shared), b.with_radius(shared)
    height = pair_height_mm(a, b, config, spacing)  # from the trusted lines
    if masks is not None and config.knob_fit.across == "chords":
        a, b = _across_from_chords(a, b, masks, config)
    mid = ((a.u + b.u) / 2, (a.v + b.v) / 2)
    angle = math.degrees(math.atan2(b.v - a.v, b.u - a.u))
    yaw = wrap_deg(angle - ref_yaw, 180.0)
    mm_u, mm_v = config.mm_per_px(height_mm)
    offset = ((mid[0] - cu) * mm_u, (mid[1] - cv) * mm_v)
    return PairPose((a, b), mid, yaw, offset, height, z, spacing)


def _across_from_chords(
    a: Knob, b: Knob, masks: Sequence[Mask], config: CameraConfig
) -> tuple[Knob, Knob]:
    """Both knobs' coordinates across the pair from their chords (``perception.chords``);
    knobs without a known mask are returned as they are."""
    if not all(0 <= k.mask_index < len(masks) for k in (a, b)):
        return a, b
    along_v = abs(b.v - a.v) >= abs(b.u - a.u)
    blocked = opening.blocked_within(config, masks[a.mask_index].shape, opening.TOOL_MARGIN_PX)
    return (
        across_from_chords(masks[a.mask_index], a, blocked, along_v),
        across_from_chords(masks[b.mask_index], b, blocked, along_v),
    )


def _whole_masks(knobs: Sequence[Knob], masks: Sequence[Mask], min_r: float) -> list[Knob]:
    """The knobs whose masks are a whole knob top at least ``min_r`` in radius (by area).

    A spanning pair is peeked only where both its knobs are whole in view (the compiler's
    ``PeekView.fits_pair``), and the knobs it is likely to be confused with are not: the
    plate's between two supports, a brick lower, look ~28 % smaller but are fitted near the
    radius expected at the peek height, and two of them (a stud across and two along, or
    three along) are about the spanning pitch apart. Their masks' area tells them apart.
    Knobs without a known mask are kept."""
    min_area = math.pi * min_r * min_r
    return [
        k
        for k in knobs
        if not 0 <= k.mask_index < len(masks) or np.count_nonzero(masks[k.mask_index]) >= min_area
    ]


def pair_height_mm(a: Knob, b: Knob, config: CameraConfig, spacing: int = 1) -> float:
    """The camera's height above the knob tops from two knobs one stud (``spacing``
    studs) apart.

    Each knob's trusted bounding lines (``Knob``: ``line = centre - side r``) are where the
    segmentation is best, and they do not depend on the fitted radius (which the fit's area
    term pulls towards the one expected at the assumed height). The knobs' true radius r
    is the one that puts their centres ``line + side r`` one stud apart, ``STUD_PITCH_MM /
    (KNOB_DIAMETER_MM / 2)`` radii; with L the lines' difference and d the sides'
    difference, ``|L + r d| = k r``, a quadratic in r with one positive root. The height
    follows as ``fx * (KNOB_DIAMETER_MM / 2) / r``. Knobs without known sides (made by
    hand) give the height from their centres' spacing instead. Pixels are made square
    (v scaled by fx / fy) first. Knobs ``spacing`` studs apart: that many pitches.
    """
    fx, fy = config.intrinsics.fx, config.intrinsics.fy
    pitch_mm = spacing * STUD_PITCH_MM
    if not (a.su and a.sv and b.su and b.sv):
        gap = math.hypot(b.u - a.u, (b.v - a.v) * fx / fy)
        return fx * pitch_mm / gap if gap > 0 else math.inf
    lu = (b.u - b.su * b.r) - (a.u - a.su * a.r)
    lv = ((b.v - b.sv * b.r) - (a.v - a.sv * a.r)) * fx / fy
    du, dv = b.su - a.su, b.sv - a.sv
    k = pitch_mm / (KNOB_DIAMETER_MM / 2)
    qa = k * k - (du * du + dv * dv)
    qb = -2.0 * (lu * du + lv * dv)
    qc = -(lu * lu + lv * lv)
    r = (-qb + math.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa)
    return fx * (KNOB_DIAMETER_MM / 2) / r if r > 0 else math.inf


def locate_pair(
    masks: Sequence[Mask],
    knobs: Sequence[Knob],
    config: CameraConfig,
    *,
    max_yaw_deg: float | None = None,
    spacing_tolerance: float = PAIR_SPACING_TOLERANCE,
    pitch_range: float | None = None,
    refit_beyond: float = REFIT_BEYOND,
    spacing: int = 1,
) -> tuple[PairPose, list[Knob]]:
    """The pair and the knobs it was chosen from, at whatever height the camera is.

    ``knobs`` are ``masks`` fitted at the peek height. A pair one stud apart at that height
    (``pair_pose`` with ``spacing_tolerance``) whose measured height (``PairPose.height_mm``)
    is within ``refit_beyond`` of the peek height is taken as it is: refitting at a single
    frame's measured height moves a real frame's midpoint by its height's noise (on the
    ``legoscope-studs`` frames, refitting every pair 4 % off or more took the median
    agreement with the labelled masks from 2.68 to 3.66 px). Else a pair at any height
    whose stud pitch in px lies within ``pitch_range`` (default ``config.pitch_range``) of
    the peek height's; then every mask is fitted again at that pair's measured height (the
    fit's area term expects the knob size of that height: fitted at the peek height, the
    radius stays near the peek height's, which biases the centres across the pair, and the
    offset would be converted at the wrong scale) and the pair chosen again, strictly.
    ``pitch_range`` 0: the peek height's fit only. ``spacing``: a pair that many studs
    apart (``pair_pose``). Raises ``PerceptionError`` when no pair qualifies.
    """
    z0 = config.peek_height_mm
    pitch_range = config.pitch_range if pitch_range is None else pitch_range

    def choose(
        fitted: Sequence[Knob], z: float | None, heights: tuple[float, float] | None = None
    ) -> PairPose:
        return pair_pose(
            fitted,
            config,
            z,
            max_yaw_deg=max_yaw_deg,
            spacing_tolerance=spacing_tolerance,
            masks=masks,
            heights_mm=heights,
            spacing=spacing,
        )

    heights = (z0 / (1 + pitch_range), z0 / (1 - pitch_range)) if pitch_range > 0 else None
    try:
        pair = choose(knobs, None)
    except PerceptionError:
        if heights is None:
            raise
        pair = choose(knobs, None, heights)
        _within(pair, heights)
        return _refitted(pair, heights, masks, config, choose)
    if heights is None or abs(pair.height_mm / z0 - 1) <= refit_beyond:
        return pair, list(knobs)
    _within(pair, heights)
    try:
        return _refitted(pair, heights, masks, config, choose)
    except PerceptionError:
        return pair, list(knobs)  # no pair at the measured height: the peek height's stands


def _refitted(
    pair: PairPose,
    heights: tuple[float, float],
    masks: Sequence[Mask],
    config: CameraConfig,
    choose: Callable[[Sequence[Knob], float | None], PairPose],
) -> tuple[PairPose, list[Knob]]:
    """Every mask fitted again at ``pair``'s measured height, and the pair chosen there."""
    refitted = fit_knobs(masks, config, pair.height_mm)
    again = choose(refitted, pair.height_mm)
    _within(again, heights)
    return again, refitted


class PairOutOfRangeError(PerceptionError):
    """A knob pair in view, but at a height outside the range searched: ``height_mm`` is
    how far above its knob tops it puts the camera (an empty stock slot shows the knobs
    under it, a brick's height farther than the brick's own). ``pair``: that pair as it
    was measured (where it is in view: what the servo may move a little towards)."""

    def __init__(
        self, height_mm: float, heights: tuple[float, float], pair: PairPose | None = None
    ) -> None:
        near, far = heights
        super().__init__(
            f"no knob pair in view: the nearest pair puts the camera {height_mm:.1f} mm "
            f"above its knob tops, outside {near:.1f}-{far:.1f} mm (pitch_range)"
        )
        self.height_mm = height_mm
        self.heights = heights
        self.pair = pair


def _within(pair: PairPose, heights: tuple[float, float]) -> None:
    """``PairOutOfRangeError`` for a pair measured outside the height range searched."""
    near, far = heights
    if not near <= pair.height_mm <= far:
        raise PairOutOfRangeError(pair.height_mm, heights, pair)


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
