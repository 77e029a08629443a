"""Knob centres from partly occluded masks: the paper's Algorithm 1, and the knob pair pose.

For each knob mask, the horizontal and vertical bounding lines on the side nearer the tool
centre are trusted (segmentation is best near the image centre, where shadows and the
tool's occlusion are least). The knob is a circle tangent to both lines, on the mask's
side; its radius minimises

    C(r) = alpha * (1 - |M n C(r)| / |M|) + beta * |E_area - pi r^2|

(the share of the mask outside the circle, and the gap to the area a knob top should have
at the camera height; the paper uses alpha = 3.5e4, beta = 1). The centre of that circle is
the knob centre.

``fit_knob`` finds the global minimum without a general-purpose optimiser: a mask pixel at
depth (dx, dy) into the corner formed by the two lines lies inside the tangent circle of
radius r exactly for r in [s - q, s + q] with s = dx + dy and q = sqrt(2 dx dy), so the
inside count over all r is a difference of two cumulative histograms, and C is evaluated
for every radius on a fine grid at once. ``fit_knob_reference`` minimises the same cost the
straightforward way (direct pixel counting inside a scipy optimiser); tests check the two
agree and the benchmark measures the speed-up.

Pixel convention: pixel (u, v) is the unit square centred at (u, v); bounding lines lie on
the outer edges of the extreme pixels.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import NDArray

from eif_exec.core.errors import PerceptionError
from eif_exec.core.geometry import STUD_PITCH_MM, wrap_deg
from perception.camera import CameraConfig
from perception.segment.base import Mask

RADIUS_STEP_PX = 0.02
"""Radius resolution of the fast fit (0.0006 mm at the knob tops; the reference refines
continuously)."""
FIRST_WINDOW = 0.1
"""The fast fit first searches radii within this fraction of the expected radius."""
MIN_MASK_PX = 20
"""Masks smaller than this are noise, not knobs."""
REFINE_SPAN = 0.6
"""Rows (columns) within this fraction of the radius from the centre refine a line."""
REFINE_MIN_ROWS = 8
PAIR_SPACING_TOLERANCE = 0.25
"""A pair's centres must be one stud apart, within this fraction."""


Box = tuple[int, int, int, int]
"""A mask's bounding box as ``cv2.boundingRect`` gives it: x, y, width, height (px)."""


@dataclass(frozen=True, slots=True)
class Knob:
    """A fitted knob top: centre (u, v) and radius r, in px.

    ``su``, ``sv``: which way the centre lies from the trusted bounding lines (+1: at larger
    u / v), as Algorithm 1 placed it (``u = u_line + su r``); 0 when not known (a knob made
    by hand). ``mask_index``: the mask it was fitted from (-1: not known). ``pair_pose``
    uses them to fit both knobs of a pair from the same sides with one radius.
    """

    u: float
    v: float
    r: float
    su: int = 0
    sv: int = 0
    mask_index: int = -1

    def with_radius(self, r: float) -> Knob:
        """The same trusted lines with radius ``r`` (unchanged when the sides are unknown)."""
        if not (self.su and self.sv):
            return self
        return Knob(self.u + self.su * (r - self.r), self.v + self.sv * (r - self.r), r,
                    self.su, self.sv, self.mask_index)  # fmt: skip


@dataclass(frozen=True, slots=True)
class Corner:
    """The two trusted bounding lines of a mask and which way the mask lies from them."""

    u_line: float
    v_line: float
    su: int
    """+1: the mask lies at larger u than the vertical line (the line is its left edge)."""
    sv: int

    def centre(self, r: float) -> tuple[float, float]:
        return (self.u_line + self.su * r, self.v_line + self.sv * r)


def trusted_corner(
    mask: Mask, tool_centre: tuple[float, float]
) -> tuple[Corner, NDArray[np.float64], NDArray[np.float64]]:
    """The bounding lines nearer the tool centre, and the mask pixels' depths into them."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        raise PerceptionError("knob mask is empty")
    v0, u0 = int(rows[0]), int(cols[0])
    vs, us = np.nonzero(mask[v0 : int(rows[-1]) + 1, u0 : int(cols[-1]) + 1])
    if us.size < MIN_MASK_PX:
        raise PerceptionError(f"knob mask of {us.size} px is too small to fit")
    us = us + u0
    vs = vs + v0
    corner = _corner(u0, v0, int(cols[-1]) - u0 + 1, int(rows[-1]) - v0 + 1, tool_centre)
    dx = (us - corner.u_line) * corner.su
    dy = (vs - corner.v_line) * corner.sv
    return corner, dx.astype(np.float64), dy.astype(np.float64)


def knob_cost(
    r: float, dx: NDArray[np.float64], dy: NDArray[np.float64], expected_area: float,
    alpha: float, beta: float,
) -> float:  # fmt: skip
    """C(r) by direct counting: the cost both fits minimise."""
    inside = np.count_nonzero((dx - r) ** 2 + (dy - r) ** 2 <= r * r)
    return alpha * (1.0 - inside / dx.size) + beta * abs(expected_area - math.pi * r * r)


def fit_knob(
    mask: Mask,
    tool_centre: tuple[float, float],
    expected_area: float,
    *,
    alpha: float = 3.5e4,
    beta: float = 1.0,
    box: Box | None = None,
    sides: tuple[int, int] | None = None,
) -> Knob:
    """Algorithm 1 for one mask: the global minimum of C(r) on a 0.02 px radius grid.

    ``sides`` (su, sv) forces the trusted bounding lines (see ``Knob``) instead of the ones
    facing ``tool_centre``.

    C is first evaluated for radii within 20% of the expected one. Outside any window C(r)
    is at least its area term, so if the best cost found is below the area term at the
    window's edges it is the global minimum; otherwise the window grows to every radius
    that could still beat it. The per-pixel work is two histograms over the mask's
    bounding box (``box``: its ``cv2.boundingRect``, when the caller has it); the depth
    grids for a box size are computed once and reused.
    """
    m8 = mask.view(np.uint8)
    x, y, w, h = box if box is not None else cv2.boundingRect(m8)
    if w * h < MIN_MASK_PX:
        raise PerceptionError(f"knob mask of {w * h} px is too small to fit")
    corner = _corner(x, y, w, h, tool_centre, sides)
    # turn the box so the trusted corner is its top-left: depths are then the same for
    # every mask of this size
    crop = np.ascontiguousarray(m8[y : y + h, x : x + w][:: corner.sv, :: corner.su])
    n = cv2.countNonZero(crop)
    if n < MIN_MASK_PX:
        raise PerceptionError(f"knob mask of {n} px is too small to fit")
    r_exp = math.sqrt(expected_area / math.pi)
    lo, hi = (1 - FIRST_WINDOW) * r_exp, (1 + FIRST_WINDOW) * r_exp
    while True:
        radii, cost = _costs(crop, n, expected_area, alpha, beta, lo, hi)
        best = int(np.argmin(cost))
        floor = beta * min(
            abs(expected_area - math.pi * lo**2), abs(expected_area - math.pi * hi**2)
        )
        if cost[best] <= floor * (1 + 1e-9) or lo <= 0.0:  # (the widened window's edges
            # cost exactly the previous best, up to rounding)
            break
        bound = float(cost[best]) / beta
        lo = math.sqrt(max(expected_area - bound, 0.0) / math.pi)
        hi = math.sqrt((expected_area + bound) / math.pi)
    r = float(radii[best])
    u, v = corner.centre(r)
    return Knob(u, v, r, corner.su, corner.sv)


def _corner(
    x: int, y: int, w: int, h: int, tool_centre: tuple[float, float],
    sides: tuple[int, int] | None = None,
) -> Corner:  # fmt: skip
    """The trusted corner of a mask's bounding box: the sides facing the tool centre (or
    ``sides``, (su, sv) as in ``Corner``)."""
    cu, cv = tool_centre
    su = 1 if x + w / 2 >= cu else -1  # right of the centre: its left edge is trusted
    sv = 1 if y + h / 2 >= cv else -1
    if sides is not None:
        su, sv = sides
    return Corner(x - 0.5 if su > 0 else x + w - 0.5, y - 0.5 if sv > 0 else y + h - 0.5, su, sv)


def _costs(
    crop: NDArray[np.uint8], n: int, area: float, alpha: float, beta: float, lo: float, hi: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """C(r) on the radius grid from ``lo`` to ``hi`` for a mask with its corner top-left."""
    first = math.floor(lo / RADIUS_STEP_PX)
    n_bins = math.ceil(hi / RADIUS_STEP_PX) - first + 1
    grid = _depth_grid(crop.shape[0], crop.shape[1], first, n_bins)
    radii, area_cost = _radius_grid(first, n_bins, area, beta)
    always = cv2.countNonZero(cv2.bitwise_and(crop, grid.always))
    chosen = crop.ravel()[grid.crossing].view(np.bool_)
    net = np.bincount(grid.enter[chosen], minlength=n_bins + 1)
    net -= np.bincount(grid.leave[chosen], minlength=n_bins + 1)
    inside = np.cumsum(net[:n_bins]) + always
    return radii, (alpha - alpha / n * inside) + area_cost


@functools.lru_cache(maxsize=64)
def _radius_grid(
    first: int, n_bins: int, area: float, beta: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The window's radii and their area term beta |E - pi r^2| (the same every frame)."""
    radii = (np.arange(n_bins, dtype=np.float64) + first) * RADIUS_STEP_PX
    return radii, beta * np.abs(area - math.pi * radii**2)


@dataclass(frozen=True)
class _DepthGrid:
    """For a box with its corner top-left and one radius window: which pixels are inside the
    tangent circle for every radius of the window (``always``), and for the pixels whose
    interval crosses the window (``crossing``, flat indices) the grid bins where they enter
    and where they have left (clipped to the window plus one overflow bin)."""

    always: NDArray[np.uint8]
    crossing: NDArray[np.intp]
    enter: NDArray[np.intp]
    leave: NDArray[np.intp]


@functools.lru_cache(maxsize=64)
def _depth_grid(h: int, w: int, first: int, n_bins: int) -> _DepthGrid:
    """The grid of an h x w box, cut from the window's (``_window_grid``).

    The masks' boxes change size from frame to frame, so this cache misses often; cutting
    the window's grid costs a fraction of computing every box's depths."""
    window = _window_grid(first, n_bins)
    hh, ww = min(h, window.always.shape[0]), min(w, window.always.shape[1])
    always = np.zeros((h, w), dtype=np.uint8)
    always[:hh, :ww] = window.always[:hh, :ww]
    keep = (window.rows < h) & (window.cols < w)
    crossing = window.rows[keep] * w + window.cols[keep]
    return _DepthGrid(always, crossing, window.enter[keep], window.leave[keep])


@dataclass(frozen=True)
class _WindowGrid:
    """``_DepthGrid`` of a square box large enough for every box: ``always``, and the
    crossing pixels by row and column (in row-major order) instead of flat indices."""

    always: NDArray[np.uint8]
    rows: NDArray[np.intp]
    cols: NDArray[np.intp]
    enter: NDArray[np.intp]
    leave: NDArray[np.intp]


@functools.lru_cache(maxsize=8)
def _window_grid(first: int, n_bins: int) -> _WindowGrid:
    """A pixel at depth (dx, dy) is inside for r in [s - q, s + q], s = dx + dy,
    q = sqrt(2 dx dy): inside at grid radius g exactly when enter <= g < leave (clipped to
    the window's bins). The square's side is twice the window's largest radius (a circle
    tangent to both lines reaches no further), so beyond it no pixel is ever inside."""
    side = math.ceil(2 * (first + n_bins) * RADIUS_STEP_PX) + 2
    d = np.arange(side, dtype=np.float64) + 0.5
    s = d[:, None] + d[None, :]
    q = np.sqrt(2.0 * np.multiply.outer(d, d))
    enter = np.clip(np.ceil((s - q) / RADIUS_STEP_PX) - first, 0, n_bins).astype(np.intp)
    leave = np.clip(np.floor((s + q) / RADIUS_STEP_PX) + 1 - first, 0, n_bins).astype(np.intp)
    always = (enter == 0) & (leave == n_bins)
    rows, cols = np.nonzero(~always & (enter < leave))
    return _WindowGrid(always.astype(np.uint8), rows, cols, enter[rows, cols], leave[rows, cols])


def fit_knob_reference(
    mask: Mask,
    tool_centre: tuple[float, float],
    expected_area: float,
    *,
    alpha: float = 3.5e4,
    beta: float = 1.0,
) -> Knob:
    """The same fit the straightforward way: a coarse scan, then scipy's bounded scalar
    minimiser around the best scan point, counting pixels directly at every evaluation."""
    from scipy.optimize import minimize_scalar  # a test/benchmark dependency only

    corner, dx, dy = trusted_corner(mask, tool_centre)
    r_max = float((dx + dy).max()) + 1.0

    def cost(r: float) -> float:
        return knob_cost(r, dx, dy, expected_area, alpha, beta)

    scan = np.linspace(0.0, r_max, 64)
    best = int(np.argmin([cost(float(r)) for r in scan]))
    lo, hi = float(scan[max(best - 1, 0)]), float(scan[min(best + 1, scan.size - 1)])
    result = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
    r = float(result.x)
    u, v = corner.centre(r)
    return Knob(u, v, r, corner.su, corner.sv)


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


def refine_lines(
    mask: Mask, knob: Knob, tool_centre: tuple[float, float], box: Box | None = None
) -> Knob:
    """``knob`` with its trusted bounding lines moved to sub-pixel positions.

    Algorithm 1 places each bounding line on the outer edge of the extreme pixel, so the
    centre inherits up to half a pixel of quantisation, the same for both knobs of a pair.
    Along the trusted side the mask's boundary follows the fitted circle: each row (for the
    vertical line; each column for the horizontal one) within 0.6 r of the centre gives an
    estimate of the line as its boundary pixel's edge minus the circle's sagitta there, and
    their mean dithers the quantisation away. The radius is kept.
    """
    x, y, w, h = box if box is not None else cv2.boundingRect(mask.view(np.uint8))
    sides = (knob.su, knob.sv) if knob.su and knob.sv else None
    corner = _corner(x, y, w, h, tool_centre, sides)
    crop = mask[y : y + h, x : x + w]
    u_line = _subpixel_line(crop, x, knob.v - y, knob.r, corner.su, corner.u_line)
    v_line = _subpixel_line(crop.T, y, knob.u - x, knob.r, corner.sv, corner.v_line)
    return Knob(
        u_line + corner.su * knob.r, v_line + corner.sv * knob.r, knob.r, corner.su,
        corner.sv, knob.mask_index,
    )  # fmt: skip


def _subpixel_line(
    crop: NDArray[np.bool_], offset: int, centre_row: float, r: float, side: int, line: float
) -> float:
    """The line's position from the boundary pixel of each row near the circle's centre
    (``side`` +1: the line is the boundary at the rows' low end); ``line`` if too few rows.

    Only the rows within ``REFINE_SPAN * r`` of the centre, and only the columns within the
    circle's sagitta there (plus a pixel) of the line, can hold such a boundary pixel.
    """
    span = REFINE_SPAN * r
    first = max(0, math.ceil(centre_row - span))
    last = max(first, min(crop.shape[0], math.floor(centre_row + span) + 1))
    depth = min(crop.shape[1], math.ceil(r - math.sqrt(r * r - span * span)) + 2)
    band = crop[first:last, :depth] if side > 0 else crop[first:last, crop.shape[1] - depth :]
    if side < 0:
        band = band[:, ::-1]
    filled = band.any(axis=1)
    if np.count_nonzero(filled) < REFINE_MIN_ROWS:
        return line
    inward = band.argmax(axis=1)[filled]  # px from the line to the boundary pixel's centre
    rows = np.arange(first, last, dtype=np.float64)[filled]
    sagitta = r - np.sqrt(np.maximum(r * r - (rows - centre_row) ** 2, 0.0))
    # in line coordinates a row's boundary pixel edge is at inward px; the circle's there
    # at sagitta px: each row says the line is (inward - sagitta) px further in
    shift = inward - sagitta
    # the true line lies within half a pixel of the extreme pixel's edge: rows whose
    # boundary is far from the circle (occluded, noisy) say nothing about it
    shift = np.sort(shift[np.abs(shift) <= 1.0])
    if shift.size < REFINE_MIN_ROWS:
        return line
    trim = shift.size // 5
    refined = float(shift[trim : shift.size - trim].mean())
    return line + side * min(max(refined, -0.5), 0.5)


def fit_knobs(
    masks: Sequence[Mask], config: CameraConfig, height_mm: float | None = None
) -> list[Knob]:
    """Algorithm 1 over every mask, with sub-pixel bounding lines (``refine_lines``); masks
    too small to fit are skipped. Each knob's ``mask_index`` is its mask's place in
    ``masks``."""
    out: list[Knob] = []
    for i, m in enumerate(masks):
        try:
            out.append(_fit_one(m, i, config, height_mm))
        except PerceptionError:
            continue  # too small to be a knob
    return out


def _fit_one(
    mask: Mask, index: int, config: CameraConfig, height_mm: float | None,
    sides: tuple[int, int] | None = None,
) -> Knob:  # fmt: skip
    area = config.expected_knob_area_px(height_mm)
    centre = config.pair_reference_px
    fit = config.knob_fit
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    box = (x, y, w, h)
    knob = fit_knob(mask, centre, area, alpha=fit.alpha, beta=fit.beta, box=box, sides=sides)
    return refine_lines(mask, replace(knob, mask_index=index), centre, box)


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
        _fit_one(masks[a.mask_index], a.mask_index, config, height_mm, sides_a),
        _fit_one(masks[b.mask_index], b.mask_index, config, height_mm, sides_b),
    )
