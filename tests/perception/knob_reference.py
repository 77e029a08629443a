"""The reference knob fit: Algorithm 1's cost minimised the straightforward way.

``perception.knob_fit.fit_knob`` minimises C(r) exactly on a radius grid from two
histograms; this counts the mask pixels inside the circle directly at every evaluation and
lets scipy's bounded scalar minimiser find the radius, so the tests can check the fast fit
finds the same minimum and ``benchmarks/bench_knobs.py`` can time the two. scipy is a
development dependency only: the product never imports this module.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from eif_exec.core.errors import PerceptionError
from perception.knob_fit import MIN_MASK_PX, Corner, Knob, box_corner
from perception.segment.base import Mask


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
    corner = box_corner(u0, v0, int(cols[-1]) - u0 + 1, int(rows[-1]) - v0 + 1, tool_centre)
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
