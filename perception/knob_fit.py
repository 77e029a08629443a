"""Knob centres from partly occluded masks: the paper's Algorithm 1.

For each knob mask, the horizontal and vertical bounding lines on the side nearer the tool
centre are trusted (segmentation is best near the image centre, where shadows and the
tool's occlusion are least). The knob is a circle tangent to both lines, on the mask's
side; its radius minimises

    C(r) = alpha * (1 - |M n C(r)| / |M|) + beta * |E_area - pi r^2|

(the share of the mask outside the circle, and the gap to the area a knob top should have
at the camera height; the paper uses alpha = 3.5e4, beta = 1). The centre of that circle is
the knob centre. ``refine_lines`` then moves the two lines to sub-pixel positions.

``fit_knob`` finds the global minimum without a general-purpose optimiser: a mask pixel at
depth (dx, dy) into the corner formed by the two lines lies inside the tangent circle of
radius r exactly for r in [s - q, s + q] with s = dx + dy and q = sqrt(2 dx dy), so the
inside count over all r is a difference of two cumulative histograms, and C is evaluated
for every radius on a fine grid at once. The tests hold a reference that minimises the
same cost the straightforward way (``tests/perception/knob_reference.py``: direct pixel
counting inside a scipy optimiser); they check the two agree and
``benchmarks/bench_knobs.py`` measures the speed-up.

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
from perception import opening
from perception.camera import CameraConfig
from perception.segment.base import Mask

RADIUS_STEP_PX = 0.02
"""Radius resolution of the fast fit (0.0006 mm at the knob tops; the tests' reference fit
refines continuously)."""
FIRST_WINDOW = 0.1
"""The fast fit first searches radii within this fraction of the expected radius."""
MIN_MASK_PX = 20
"""Masks smaller than this are noise, not knobs."""
REFINE_SPAN = 0.6
"""Rows (columns) within this fraction of the radius from the centre refine a line."""
REFINE_MIN_ROWS = 8
ARC_SPAN = 0.95
"""Rows within this fraction of the radius from the centre row read the visible arc."""
ARC_DISAGREE = 0.08
"""A cut knob's circle whose visible edge lies farther from it than this fraction of its
radius (the median over the edge) is not that knob's circle: ``from_visible_edge`` fits
it to the edge instead. (Segmentation noise and a radius a little off the height's leave
a real knob's edge 3-5 px off at 80 px on the legoscope-studs frames; a sliver at the
bore placed by the bore's lines, 9-17 px at 95 px on the simulated other cell.)"""
ARC_AGREE_PX = 1.5
"""The circle fitted to a cut knob's visible edge is taken only if the edge lies within
this of it (the median), and the knob's mask inside it."""
ARC_MIN_POINTS = 20
"""A visible edge of fewer boundary pixels than this fixes no circle."""
ARC_INSIDE = 0.95
"""The share of the mask the edge's circle must hold (a circle of the radius through the
arc lies on either side of it: the knob's is the one around its mask)."""


Box = tuple[int, int, int, int]
"""A mask's bounding box as ``cv2.boundingRect`` gives it: x, y, width, height (px)."""


@dataclass(frozen=True, slots=True)
class Knob:
    """A fitted knob top: centre (u, v) and radius r, in px.

    ``su``, ``sv``: which way the centre lies from the trusted bounding lines (+1: at larger
    u / v), as Algorithm 1 placed it (``u = u_line + su r``); 0 when not known (a knob made
    by hand). ``mask_index``: the mask it was fitted from (-1: not known).
    ``perception.pair.pair_pose`` uses them to fit both knobs of a pair from the same sides
    with one radius.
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
    corner = box_corner(x, y, w, h, tool_centre, sides)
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


def box_corner(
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


WINDOW_QUANTUM = 1024
"""Radius bins (20.48 px) to which the windows whose grids are computed are rounded out: a
window is cut from its rounded one, exactly (``_depth_grid``), so frames fitted at
slightly different heights (a refit at each one's measured height) share one grid."""


@functools.lru_cache(maxsize=64)
def _depth_grid(h: int, w: int, first: int, n_bins: int) -> _DepthGrid:
    """The grid of an h x w box, cut from the grid of the window rounded out to
    ``WINDOW_QUANTUM`` bins (``_window_grid``).

    The masks' boxes change size from frame to frame, so this cache misses often; cutting
    the window's grid costs a fraction of computing every box's depths. A pixel's bins in
    the rounded window, shifted by the windows' offset and clipped to this one, are its bins
    here: inside for every radius of the rounded window is inside for every one of this."""
    start = first // WINDOW_QUANTUM * WINDOW_QUANTUM
    end = -(-(first + n_bins) // WINDOW_QUANTUM) * WINDOW_QUANTUM
    window = _window_grid(start, end - start)
    hh, ww = min(h, window.always.shape[0]), min(w, window.always.shape[1])
    always = np.zeros((h, w), dtype=np.uint8)
    always[:hh, :ww] = window.always[:hh, :ww]
    keep = (window.rows < h) & (window.cols < w)
    rows, cols = window.rows[keep], window.cols[keep]
    offset = first - start
    enter = np.clip(window.enter[keep] - offset, 0, n_bins)
    leave = np.clip(window.leave[keep] - offset, 0, n_bins)
    full = (enter == 0) & (leave == n_bins)
    always[rows[full], cols[full]] = 1
    crossing = ~full & (enter < leave)
    flat = rows[crossing] * w + cols[crossing]
    return _DepthGrid(always, flat, enter[crossing], leave[crossing])


@dataclass(frozen=True)
class _WindowGrid:
    """``_DepthGrid`` of a square box large enough for every box: ``always``, and the
    crossing pixels by row and column (in row-major order) instead of flat indices."""

    always: NDArray[np.uint8]
    rows: NDArray[np.intp]
    cols: NDArray[np.intp]
    enter: NDArray[np.intp]
    leave: NDArray[np.intp]


@functools.lru_cache(maxsize=16)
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
    corner = box_corner(x, y, w, h, tool_centre, sides)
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
    if masks:
        opening.blocked(config, masks[0].shape)  # a bad opening mask is an error, not noise
    for i, m in enumerate(masks):
        try:
            out.append(fit_mask(m, i, config, height_mm))
        except PerceptionError:
            continue  # too small to be a knob
    return out


def fit_mask(
    mask: Mask, index: int, config: CameraConfig, height_mm: float | None,
    sides: tuple[int, int] | None = None,
) -> Knob:  # fmt: skip
    """One mask's knob as ``fit_knobs`` fits it: ``fit_knob`` with the config's weights
    (``knob_fit``), the knob-top area at ``height_mm`` (None: the peek height) and the
    calibrated pair reference as the tool centre, then ``refine_lines``; ``index`` becomes
    the knob's ``mask_index``, ``sides`` forces the trusted lines as in ``fit_knob``.
    Raises ``PerceptionError`` for a mask too small to fit."""
    area = config.expected_knob_area_px(height_mm)
    centre = config.pair_reference_px
    fit = config.knob_fit
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    box = (x, y, w, h)
    knob = fit_knob(mask, centre, area, alpha=fit.alpha, beta=fit.beta, box=box, sides=sides)
    knob = refine_lines(mask, replace(knob, mask_index=index), centre, box)
    blocked = opening.blocked_within(config, mask.shape, opening.TOOL_MARGIN_PX)
    return from_visible_edge(mask, knob, blocked)


def from_visible_edge(mask: Mask, knob: Knob, blocked: Mask | None = None) -> Knob:
    """``knob`` with a trusted line that the frame edge or the tool cut away replaced by its
    visible edge.

    A bounding line is the circle's tangent only where the circle reaches it: for the
    vertical line, at the centre's row. When that tangent point is ``blocked`` (default:
    within ``opening.CUT_MARGIN_PX`` of the frame's border or beyond it; ``opening.blocked``
    adds the tool), the mask's extreme column is a chord's end, short of the tangent, and
    the centre would follow it. Then each row of the mask's trusted side whose boundary
    pixel is not blocked (within ``ARC_SPAN`` r of the centre row) says where the centre
    is, ``u = u_edge + su * sqrt(r^2 - (v - v_c)^2)`` with the other centre coordinate and
    the radius kept, and their median replaces it; likewise for the horizontal line and
    columns. Knobs without known sides, or with too few such rows, are returned as they are.
    """
    if not (knob.su and knob.sv):
        return knob
    h, w = mask.shape
    if blocked is None:
        blocked = opening.border((h, w))
    u, v = knob.u, knob.v
    cut_u = _is_blocked(blocked, knob.u - knob.su * knob.r, knob.v)
    cut_v = _is_blocked(blocked, knob.u, knob.v - knob.sv * knob.r)
    if cut_u:
        u = _centre_from_arc(mask, blocked, v, knob.r, knob.su, u)
    if cut_v:
        v = _centre_from_arc(mask.T, blocked.T, knob.u, knob.r, knob.sv, v)
    if cut_u or cut_v:
        u, v = _circle_of_edge(mask, blocked, (u, v), knob.r)
    if (u, v) == (knob.u, knob.v):
        return knob
    return replace(knob, u=u, v=v)


def _circle_of_edge(
    mask: Mask, blocked: Mask, centre: tuple[float, float], r: float
) -> tuple[float, float]:
    """``centre``, or where a circle of radius ``r`` lies on the mask's visible edge when
    the circle at ``centre`` does not (a sliver of a knob at the tool's bore: its trusted
    lines, and the rows or columns of their arcs, are the bore's, and the centre follows
    them by up to a radius; the knob's own arc, facing away from the trusted corner, fixes
    it).

    The visible edge: the mask's outer boundary pixels that are not ``blocked``. When their
    median distance from the circle at ``centre`` exceeds ``ARC_DISAGREE`` r, a circle of
    the same radius (the camera's, at the height the knob was fitted at) is fitted to them
    (least squares from ``centre``, the pixels more than three times the median off left
    out after three rounds) and taken if they lie within ``ARC_AGREE_PX`` of it (median)
    and it holds ``ARC_INSIDE`` of the mask; else ``centre`` stands."""
    m8 = mask.view(np.uint8)
    pts = visible_edge(mask, blocked)
    if len(pts) < ARC_MIN_POINTS:
        return centre
    edge_r = r - 0.5  # boundary pixels' centres lie half a pixel inside the edge
    c = np.array(centre, dtype=np.float64)
    if _edge_residual(pts, c, edge_r) <= ARC_DISAGREE * r:
        return centre
    keep = np.ones(len(pts), dtype=bool)
    for i in range(20):
        d = pts[keep] - c
        dist = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        jac = -d / dist[:, None]
        step = np.linalg.lstsq(jac, -(dist - edge_r), rcond=None)[0]
        c = c + step
        if i >= 2:
            res = np.abs(np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1]) - edge_r)
            keep = res <= max(1.0, 3 * float(np.median(res)))
            if np.count_nonzero(keep) < ARC_MIN_POINTS:
                return centre
        if math.hypot(step[0], step[1]) < 1e-3:
            break
    if not np.all(np.isfinite(c)) or _edge_residual(pts, c, edge_r) > ARC_AGREE_PX:
        return centre
    ys, xs = np.nonzero(m8)
    inside = np.count_nonzero(np.hypot(xs - c[0], ys - c[1]) <= r + 0.5)
    if inside < ARC_INSIDE * len(xs):
        return centre
    return (float(c[0]), float(c[1]))


def _edge_residual(pts: NDArray[np.float64], c: NDArray[np.float64], r: float) -> float:
    return float(np.median(np.abs(np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1]) - r)))


def visible_edge(mask: Mask, blocked: Mask) -> NDArray[np.float64]:
    """The (u, v) px of the mask's outer boundary pixels that are not ``blocked`` (the
    knob's own edge, not the frame's or the tool's); (0, 2) for an empty mask."""
    contours, _ = cv2.findContours(mask.view(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2), dtype=np.float64)
    pts = np.vstack([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    return pts[~blocked[pts[:, 1].astype(np.intp), pts[:, 0].astype(np.intp)]]


def edge_residual_px(mask: Mask, knob: Knob, blocked: Mask) -> float | None:
    """How far the knob's visible edge (``visible_edge``) lies from its circle: the median
    distance, px; None when fewer than ``ARC_MIN_POINTS`` of it are visible. A mask that
    runs past the knob (into a shadow, the bore's edge) and a centre read off it leave
    its edge off the circle, whatever the share of the mask inside it."""
    pts = visible_edge(mask, blocked)
    if len(pts) < ARC_MIN_POINTS:
        return None
    return _edge_residual(pts, np.array((knob.u, knob.v)), knob.r - 0.5)


def _is_blocked(blocked: Mask, u: float, v: float) -> bool:
    """Whether the point (u, v) px is blocked or outside the frame."""
    h, w = blocked.shape
    iu, iv = round(u), round(v)
    return not (0 <= iu < w and 0 <= iv < h) or bool(blocked[iv, iu])


def _centre_from_arc(
    mask: Mask, blocked: Mask, centre_row: float, r: float, side: int, fallback: float
) -> float:
    """The centre's column from the boundary on ``side`` (+1: the low-column side) of each
    row near ``centre_row`` whose boundary pixel is not ``blocked``."""
    h = mask.shape[0]
    first = max(0, math.ceil(centre_row - ARC_SPAN * r))
    last = min(h, math.floor(centre_row + ARC_SPAN * r) + 1)
    if last - first < REFINE_MIN_ROWS:
        return fallback
    band = mask[first:last]
    rows = np.arange(first, last)
    filled = band.any(axis=1)
    if side > 0:
        col = band.argmax(axis=1)
        edge = col - 0.5  # the outer edge of the boundary pixel
    else:
        col = band.shape[1] - 1 - band[:, ::-1].argmax(axis=1)
        edge = col + 0.5
    keep = filled & ~blocked[rows, col]
    if np.count_nonzero(keep) < REFINE_MIN_ROWS:
        return fallback
    dv = rows[keep].astype(np.float64) - centre_row
    half = np.sqrt(np.maximum(r * r - dv**2, 0.0))
    return float(np.median(edge[keep] + side * half))
