"""Algorithm 1: the fast fit finds the reference's minimum; sub-pixel bounding lines."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import pytest

from eif_exec.core.errors import PerceptionError
from perception import knob_fit
from perception.camera import CameraConfig
from perception.knob_fit import RADIUS_STEP_PX, Knob, fit_knob, fit_knobs, refine_lines
from perception.segment.base import Mask
from tests.perception.knob_reference import fit_knob_reference, knob_cost, trusted_corner

H, W = 480, 640
CONFIG = CameraConfig()
AREA = CONFIG.expected_knob_area_px()
R = CONFIG.knob_radius_px()


def disc(u0: float, v0: float, r: float, *, cut: tuple[str, float] | None = None) -> Mask:
    """A rasterised disc (pixel centres inside), optionally cut off beyond a line."""
    vv, uu = np.mgrid[0:H, 0:W]
    m: Mask = np.asarray((uu - u0) ** 2 + (vv - v0) ** 2 <= r * r, dtype=np.bool_)
    if cut is not None:
        side, at = cut
        m &= {"u>": uu <= at, "u<": uu >= at, "v>": vv <= at, "v<": vv >= at}[side]
    return m


@pytest.mark.parametrize(
    ("u0", "v0", "cut"),
    [
        (200.3, 150.7, None),
        (450.6, 330.2, None),
        (190.2, 140.9, ("u<", 150.0)),  # the far side (from the centre) occluded
        (470.8, 345.1, ("v>", 390.0)),
    ],
)
def test_fit_recovers_the_centre_of_partly_occluded_knobs(
    u0: float, v0: float, cut: tuple[str, float] | None
) -> None:
    knob = fit_knob(disc(u0, v0, R, cut=cut), (W / 2, H / 2), AREA)
    assert math.hypot(knob.u - u0, knob.v - v0) < 0.8
    assert knob.r == pytest.approx(R, abs=1.0)


def test_the_trusted_lines_are_those_nearer_the_tool_centre() -> None:
    corner, dx, dy = trusted_corner(disc(500, 100, 40), (W / 2, H / 2))
    # right of and above the centre: its left edge and its bottom edge are trusted
    assert (corner.su, corner.sv) == (1, -1)
    assert corner.u_line == pytest.approx(500 - 40 - 0.5, abs=1.0)
    assert corner.v_line == pytest.approx(100 + 40 + 0.5, abs=1.0)
    assert dx.min() >= 0
    assert dy.min() >= 0


@pytest.mark.parametrize("seed", range(8))
def test_fast_fit_matches_the_reference_optimiser(seed: int) -> None:
    rng = np.random.default_rng(seed)
    u0, v0 = rng.uniform(150, 490), rng.uniform(120, 360)
    r = R * rng.uniform(0.8, 1.2)  # the camera height is not exactly known
    mask = disc(u0, v0, r)
    mask &= rng.random(mask.shape) > 0.05  # noisy segmentation
    mask = disc(u0 + rng.normal(0, 3), v0, r * 0.9) | mask  # and a bulge
    fast = fit_knob(mask, (W / 2, H / 2), AREA)
    ref = fit_knob_reference(mask, (W / 2, H / 2), AREA)
    _, dx, dy = trusted_corner(mask, (W / 2, H / 2))
    c_fast = knob_cost(fast.r, dx, dy, AREA, 3.5e4, 1.0)
    c_ref = knob_cost(ref.r, dx, dy, AREA, 3.5e4, 1.0)
    # the fast fit is on a grid: at most one grid step's worth of area cost more
    assert c_fast <= c_ref + 2 * math.pi * R * RADIUS_STEP_PX + 1e-6
    # the cost's count term is a step function: near-equal minima may lie a little apart
    assert abs(fast.r - ref.r) < 0.5
    assert math.hypot(fast.u - ref.u, fast.v - ref.v) < 0.75


def test_fast_fit_is_the_global_minimum_on_its_grid() -> None:
    rng = np.random.default_rng(11)
    mask = disc(300.4, 120.6, R * 1.1, cut=("v<", 70.0)) & (rng.random((H, W)) > 0.1)
    fast = fit_knob(mask, (W / 2, H / 2), AREA)
    _, dx, dy = trusted_corner(mask, (W / 2, H / 2))
    grid = np.arange(0.5 * R, 1.5 * R, RADIUS_STEP_PX)
    costs = [knob_cost(float(r), dx, dy, AREA, 3.5e4, 1.0) for r in grid]
    assert knob_cost(fast.r, dx, dy, AREA, 3.5e4, 1.0) <= min(costs) + 1e-6


@pytest.mark.parametrize("spur", [False, True])
def test_the_cost_histogram_counts_exactly_like_the_direct_cost(spur: bool) -> None:
    """C(r) from the cached depth grids equals counting the pixels for every radius of the
    window, also for a box larger than the window's square (a spur far from the knob)."""
    rng = np.random.default_rng(5)
    mask = disc(300.3, 200.7, R) & (rng.random((H, W)) > 0.05)
    if spur:
        mask[150:160, 300:620] = True  # reaches 2.5 radii past the trusted corner
    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    corner, dx, dy = trusted_corner(mask, (W / 2, H / 2))
    crop = np.ascontiguousarray(
        mask.view(np.uint8)[y : y + h, x : x + w][:: corner.sv, :: corner.su]
    )
    radii, cost = knob_fit._costs(crop, int(mask.sum()), AREA, 3.5e4, 1.0, 0.9 * R, 1.1 * R)
    direct = [knob_cost(float(r), dx, dy, AREA, 3.5e4, 1.0) for r in radii[::7]]
    np.testing.assert_allclose(cost[::7], direct, rtol=0, atol=1e-6)


def test_tiny_masks_are_refused() -> None:
    with pytest.raises(PerceptionError, match="too small"):
        fit_knob(disc(100, 100, 1.5), (W / 2, H / 2), AREA)
    assert fit_knobs([disc(100, 100, 1.5)], CONFIG) == []


@pytest.mark.parametrize("scale", [1.25, 1.45])
def test_a_knob_much_larger_than_expected_widens_the_search(
    scale: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the camera is much closer than configured: the first window (+-20%) cannot prove its
    # minimum global, so the search widens, and still finds the reference's minimum
    windows: list[tuple[float, float]] = []
    costs = knob_fit._costs

    def spy(*args: Any) -> Any:
        windows.append((args[-2], args[-1]))
        return costs(*args)

    monkeypatch.setattr(knob_fit, "_costs", spy)
    mask = disc(200.2, 140.6, scale * R)
    fast = fit_knob(mask, (W / 2, H / 2), AREA)
    ref = fit_knob_reference(mask, (W / 2, H / 2), AREA)
    assert len(windows) == 2
    assert windows[1][1] > windows[0][1]
    _, dx, dy = trusted_corner(mask, (W / 2, H / 2))
    c_fast = knob_cost(fast.r, dx, dy, AREA, 3.5e4, 1.0)
    assert c_fast <= knob_cost(ref.r, dx, dy, AREA, 3.5e4, 1.0) + 2 * math.pi * R * RADIUS_STEP_PX


def test_subpixel_lines_remove_the_quantisation_of_algorithm_1() -> None:
    rng = np.random.default_rng(1)
    raw, refined = [], []
    for _ in range(40):
        u0, v0 = rng.uniform(150, 490), rng.uniform(120, 360)
        mask = disc(u0, v0, R)
        knob = fit_knob(mask, (W / 2, H / 2), AREA)
        better = refine_lines(mask, knob, (W / 2, H / 2))
        assert better.r == knob.r
        raw.append(knob.u - u0)
        refined.append(better.u - u0)
    assert float(np.std(raw)) > 0.2  # whole-pixel lines: about 1/sqrt(12) px
    assert float(np.std(refined)) < 0.12


def test_subpixel_lines_ignore_an_occluded_boundary() -> None:
    # the trusted (left) side is bitten into near the centre row: those rows are not used
    mask = disc(420.3, 300.7, R)
    mask[290:312, :380] = False
    knob = fit_knob(mask, (W / 2, H / 2), AREA)
    better = refine_lines(mask, knob, (W / 2, H / 2))
    assert abs(better.u - knob.u) <= 0.5


def test_subpixel_lines_keep_the_line_when_the_circle_lies_off_the_mask() -> None:
    # a centre far below the mask (a bad fit): no row of the mask is near it, so the
    # vertical line stays on the extreme pixel's edge (right edge 330.5, the mask being
    # left of the tool centre) and u = 330.5 - r
    mask = disc(300.0, 200.0, 30.0)
    refined = refine_lines(mask, Knob(300.0, 600.0, 30.0), (W / 2, H / 2))
    assert refined.u == pytest.approx(330.5 - 30.0)


def test_a_knob_made_by_hand_keeps_its_centre() -> None:
    assert Knob(100.0, 200.0, 80.0).with_radius(70.0) == Knob(100.0, 200.0, 80.0)


def test_a_window_cut_from_its_rounded_one_is_the_window_itself() -> None:
    """``_depth_grid`` cuts a radius window from the grid of the window rounded out to
    ``WINDOW_QUANTUM`` bins: every pixel's bins the same as the window's own grid gives."""
    for h, w, first, n_bins in ((150, 170, 3125, 1600), (90, 200, 2999, 257), (60, 60, 256, 256)):
        got = knob_fit._depth_grid(h, w, first, n_bins)
        own = knob_fit._window_grid(first, n_bins)  # the window's grid, not rounded
        keep = (own.rows < h) & (own.cols < w)
        always = np.zeros((h, w), np.uint8)
        hh, ww = min(h, own.always.shape[0]), min(w, own.always.shape[1])
        always[:hh, :ww] = own.always[:hh, :ww]
        np.testing.assert_array_equal(got.always, always)
        np.testing.assert_array_equal(got.crossing, own.rows[keep] * w + own.cols[keep])
        np.testing.assert_array_equal(got.enter, own.enter[keep])
        np.testing.assert_array_equal(got.leave, own.leave[keep])
    assert 3125 % knob_fit.WINDOW_QUANTUM  # the first window is not on a quantum
