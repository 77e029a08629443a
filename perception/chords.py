"""A knob's centre across its pair from its chords, which do not depend on its radius.

Algorithm 1 places a centre at its trusted bounding line plus the fitted radius, and the
radius is the one the fit's area term expects at the height the knob was fitted at. Along
a pair that cancels (the two trusted lines face each other and the pair shares one radius);
across it, the centre moves by the radius's whole error: a pair 2 mm off the peek height
measured at the peek height's radius was 4-6 px off, and refitting at one frame's measured
height moves a real frame's pair by that height's noise.

Every chord of a circle has its middle on the diameter perpendicular to it: for a pair
stacked in v, the middle of each row's two boundary pixels is the centre's column, whatever
the radius. ``across_from_chords`` takes the rows within ``CHORD_SPAN`` r of the knob's
centre row whose two ends are the knob's own edge:
- neither end within ``opening.TOOL_MARGIN_PX`` of the ``blocked`` pixels, those near the
  frame's border or the tool (the opening mask; the default is the shipped tool's),
- the row's half chord within ``CHORD_TOLERANCE`` r of one circle fitted to the rows' chords
  (``half^2 + v^2 = 2 v_c v + c``, least squares, three rounds dropping the rows off it: a
  far side the tool, a shadow or a spill cut short or lengthened).
When at least ``CHORD_MIN`` of the unblocked rows (and ``CHORD_MIN_ROWS``) fit, the
trimmed mean of their middles replaces the coordinate; else the knob keeps Algorithm 1's.
The settings were chosen on the training split of ``legoscope-studs`` under
``bench_robust``'s conditions, the held-out split kept for the figures
(docs/performance-history.md).

With no opening mask (``opening_mask: null``, or a camera of another size than the shipped
tool's) only the frame's border is known, and a far side that the tool's parts cut over
many rows passes for the knob's: the sweep's corner jogs do that on the simulated tool
(``bench_sweep.py --no-opening``, docs/performance-history.md). Calibrate the opening of a tool.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from perception.knob_fit import Knob
from perception.segment.base import Mask

CHORD_SPAN = 0.6
"""Rows within this fraction of the radius from the centre row (their chords are long)."""
CHORD_TOLERANCE = 0.06
"""A row's half chord this fraction of the radius off the fitted circle is not the knob's."""
CHORD_MIN = 0.5
"""At least this share of the unblocked rows must fit the circle."""
CHORD_MIN_ROWS = 8
CHORD_REACH = 1.6
"""Columns within this many radii of the centre's hold the knob's chords (its radius may be
25 % off the fitted one)."""


def across_from_chords(mask: Mask, knob: Knob, blocked: Mask, along_v: bool) -> Knob:
    """``knob`` with its coordinate across the pair (u for a pair along v, else v) from the
    middles of its uncut chords (see the module); as it is when too few rows qualify."""
    if along_v:
        u = _chord_middle(mask, blocked, (knob.v, knob.u), knob.r)
        return knob if u is None else replace(knob, u=u)
    v = _chord_middle(mask.T, blocked.T, (knob.u, knob.v), knob.r)
    return knob if v is None else replace(knob, v=v)


def _chord_middle(mask: Mask, blocked: Mask, centre: tuple[float, float], r: float) -> float | None:
    """The trimmed mean of the middles of the rows' chords that fit one circle; ``centre``
    (row, column) and ``r`` say where to look: rows within ``CHORD_SPAN`` r of the row,
    columns within ``CHORD_REACH`` r of the column (a chord reaching that far is not used)."""
    row, col = centre
    first = max(0, math.ceil(row - CHORD_SPAN * r))
    last = min(mask.shape[0], math.floor(row + CHORD_SPAN * r) + 1)
    left = max(0, math.floor(col - CHORD_REACH * r))
    right = min(mask.shape[1], math.ceil(col + CHORD_REACH * r) + 1)
    if last - first < CHORD_MIN_ROWS or right - left < 3:
        return None
    band = np.ascontiguousarray(mask[first:last, left:right])
    n = last - first
    lo = band.argmax(axis=1)
    hi = band.shape[1] - 1 - band[:, ::-1].argmax(axis=1)
    cut = blocked[first:last, left:right]
    index = np.arange(n)
    ok = band.any(axis=1) & ~cut[index, lo] & ~cut[index, hi]
    ok &= (lo > 0) | (left == 0)  # a chord the window cuts: not known whole
    ok &= (hi < band.shape[1] - 1) | (right == mask.shape[1])
    if np.count_nonzero(ok) < CHORD_MIN_ROWS:
        return None
    v = np.arange(first, last, dtype=np.float64)
    half = (hi - lo + 1) / 2
    # a circle's chords: half^2 + v^2 = 2 v_c v + c, a straight line in v (least squares);
    # rows whose chord the tool, a shadow or a spill made shorter or longer are dropped
    y = half**2 + v**2
    keep = ok
    for _ in range(3):
        if np.count_nonzero(keep) < CHORD_MIN_ROWS:
            return None
        vk, yk = v[keep], y[keep]
        dv = vk - vk.mean()
        slope = float(np.dot(dv, yk - yk.mean()) / np.dot(dv, dv))
        fitted = np.sqrt(np.maximum(yk.mean() + slope * (v - vk.mean()) - v**2, 0.0))
        keep = ok & (np.abs(half - fitted) <= CHORD_TOLERANCE * r)
    if np.count_nonzero(keep) < max(CHORD_MIN_ROWS, CHORD_MIN * np.count_nonzero(ok)):
        return None
    middles = np.sort((lo + hi)[keep] / 2 + left)
    trim = middles.size // 5
    return float(middles[trim : middles.size - trim].mean())
