"""Algorithm 1: the fast fit finds the reference's minimum; pair pose geometry."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import pytest

from eif_exec.core.errors import PerceptionError
from perception import knobs
from perception.camera import CameraConfig, ToolCalibration
from perception.knobs import (
    RADIUS_STEP_PX,
    Knob,
    fit_knob,
    fit_knob_reference,
    fit_knobs,
    knob_cost,
    pair_pose,
    refine_lines,
    trusted_corner,
)
from perception.segment.base import Mask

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
    radii, cost = knobs._costs(crop, int(mask.sum()), AREA, 3.5e4, 1.0, 0.9 * R, 1.1 * R)
    direct = [knob_cost(float(r), dx, dy, AREA, 3.5e4, 1.0) for r in radii[::7]]
    np.testing.assert_allclose(cost[::7], direct, rtol=0, atol=1e-6)


def test_tiny_masks_are_refused() -> None:
    with pytest.raises(PerceptionError, match="too small"):
        fit_knob(disc(100, 100, 1.5), (W / 2, H / 2), AREA)
    assert fit_knobs([disc(100, 100, 1.5)], CONFIG) == []


def pair(mid: tuple[float, float], angle_deg: float, spacing: float) -> list[Knob]:
    du = math.cos(math.radians(angle_deg)) * spacing / 2
    dv = math.sin(math.radians(angle_deg)) * spacing / 2
    return [Knob(mid[0] - du, mid[1] - dv, R), Knob(mid[0] + du, mid[1] + dv, R)]


def test_pair_pose_midpoint_yaw_and_offset_in_mm() -> None:
    spacing = CONFIG.intrinsics.fx * 8.0 / CONFIG.peek_height_mm
    far = Knob(600, 50, R)
    pose = pair_pose([far, *pair((330.0, 236.0), 92.0, spacing)], CONFIG)
    assert pose.midpoint_px == pytest.approx((330.0, 236.0))
    assert pose.yaw_deg == pytest.approx(2.0)
    mm = 25.0 / 830.0
    assert pose.offset_mm == pytest.approx((10 * mm, -4 * mm))
    # the reference comes from the calibration
    calibrated = CameraConfig(calibration=ToolCalibration(pair_midpoint_px=(330, 236), yaw_deg=92))
    pose = pair_pose(pair((330.0, 236.0), 92.0, spacing), calibrated)
    assert pose.offset_mm == pytest.approx((0.0, 0.0))
    assert pose.yaw_deg == pytest.approx(0.0)
    # the pair's direction does not matter: a pair is symmetric
    flipped = pair_pose(list(reversed(pair((330.0, 236.0), 92.0 + 180, spacing))), calibrated)
    assert flipped.yaw_deg == pytest.approx(0.0)


def test_no_pair_is_an_error_not_a_guess() -> None:
    with pytest.raises(PerceptionError, match="1 knob"):
        pair_pose([Knob(320, 240, R)], CONFIG)
    with pytest.raises(PerceptionError, match="one stud"):
        pair_pose([Knob(320, 240, R), Knob(330, 250, R)], CONFIG)


def test_a_stray_knob_without_a_partner_does_not_make_a_pair() -> None:
    spacing = CONFIG.intrinsics.fx * 8.0 / CONFIG.peek_height_mm
    stray = Knob(320, 240, R)  # nearest the centre, but nothing one stud from it
    pose = pair_pose([stray, *pair((320.0, 300.0), 0.0, spacing)], CONFIG)
    assert pose.midpoint_px == pytest.approx((320.0, 300.0))


def test_max_yaw_skips_the_pairs_across_the_expected_one() -> None:
    """On a grid the pair across (horizontal here) can be nearest the centre; a servo that
    expects a vertical pair (the reference yaw, 90) must get the vertical one."""
    s = CONFIG.intrinsics.fx * 8.0 / CONFIG.peek_height_mm
    cu, cv = 320.0 - 0.4 * s, 240.0 - 0.1 * s  # grid corner knob near the centre
    grid = [Knob(cu + i * s, cv + j * s, R) for i in range(2) for j in range(2)]
    assert abs(pair_pose(grid, CONFIG).yaw_deg) == pytest.approx(90.0)
    vertical = pair_pose(grid, CONFIG, max_yaw_deg=40.0)
    assert vertical.yaw_deg == pytest.approx(0.0)
    assert vertical.midpoint_px == pytest.approx((cu, cv + s / 2))
    with pytest.raises(PerceptionError, match="within 40 deg"):
        pair_pose(grid[::2], CONFIG, max_yaw_deg=40.0)


@pytest.mark.parametrize("scale", [1.25, 1.45])
def test_a_knob_much_larger_than_expected_widens_the_search(
    scale: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the camera is much closer than configured: the first window (+-20%) cannot prove its
    # minimum global, so the search widens, and still finds the reference's minimum
    windows: list[tuple[float, float]] = []
    costs = knobs._costs

    def spy(*args: Any) -> Any:
        windows.append((args[-2], args[-1]))
        return costs(*args)

    monkeypatch.setattr(knobs, "_costs", spy)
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


def test_a_strict_spacing_refuses_a_knob_paired_with_a_lower_one() -> None:
    """A knob of the brick and the plate's knob beyond it, 9.6 mm lower, look ~22 % less
    than a stud apart: a servo that knows its height rejects that pair."""
    s = CONFIG.intrinsics.fx * 8.0 / CONFIG.peek_height_mm
    mixed = [Knob(320.0, 240.0 - 0.39 * s, R), Knob(320.0, 240.0 + 0.39 * s, R)]
    assert pair_pose(mixed, CONFIG).midpoint_px == pytest.approx((320.0, 240.0))
    with pytest.raises(PerceptionError, match="one stud"):
        pair_pose(mixed, CONFIG, spacing_tolerance=0.12)
    exact = [Knob(320.0, 240.0 - 0.5 * s, R), Knob(320.0, 240.0 + 0.5 * s, R)]
    assert pair_pose(exact, CONFIG, spacing_tolerance=0.12).offset_mm == pytest.approx((0, 0))


def test_a_mask_fragment_near_the_centre_is_not_a_partner() -> None:
    """A few pixels the segmenter took for a knob, next to the tool centre and one stud from
    a real knob, fit a small circle; the pair of whole knobs further out is the one."""
    s = CONFIG.intrinsics.fx * 8.0 / CONFIG.peek_height_mm
    real = pair((320.0 - 0.35 * s, 240.0), 90.0, s)
    fragment = Knob(real[0].u + 0.6 * s, real[0].v + 0.8 * s, 0.4 * R)
    # one stud from the upper knob and nearer the centre than the lower one: it would win
    assert math.hypot(fragment.u - real[0].u, fragment.v - real[0].v) == pytest.approx(s)
    assert math.hypot(fragment.u - 320.0, fragment.v - 240.0) < math.hypot(
        real[1].u - 320.0, real[1].v - 240.0
    )
    pose = pair_pose([fragment, *real], CONFIG)
    assert pose.midpoint_px == pytest.approx((320.0 - 0.35 * s, 240.0))
    # a knob a little smaller than expected (within the spacing tolerance) still counts
    smaller = [k.with_radius(0.9 * R) for k in real]
    assert pair_pose(smaller, CONFIG, spacing_tolerance=0.12).yaw_deg == pytest.approx(0.0)
    with pytest.raises(PerceptionError, match="1 fitted smaller than"):
        pair_pose([fragment, real[0]], CONFIG)


def test_both_knobs_of_a_pair_take_one_radius() -> None:
    """A vertical pair whose lower knob's mask spills over its far side (the side away from
    the tool centre, which Algorithm 1 does not trust): the fit gives that knob a larger
    radius, which alone would move its centre along the pair; with the mean radius the
    trusted lines place both knobs."""
    spacing = CONFIG.intrinsics.fx * 8.0 / CONFIG.peek_height_mm
    cu, cv = CONFIG.pair_reference_px
    top = (cu + 12.3, cv - spacing / 2 + 0.4)
    low = (cu + 12.3, cv + spacing / 2 + 0.4)
    spilt = disc(*low, R) | disc(low[0] + 3, low[1] + 3, R)
    a, b = sorted(fit_knobs([disc(*top, R), spilt], CONFIG), key=lambda k: k.v)
    assert b.r - a.r > 0.8  # the spill made the fitted radius larger
    alone = ((a.v + b.v) / 2) - (top[1] + low[1]) / 2
    pose = pair_pose([a, b], CONFIG)
    pa, pb = sorted(pose.knobs, key=lambda k: k.v)
    assert pa.r == pb.r == pytest.approx((a.r + b.r) / 2)
    # each keeps its trusted lines (the sides facing the tool centre)
    assert pa.u - pa.r == pytest.approx(a.u - a.r)
    assert pa.v + pa.r == pytest.approx(a.v + a.r)  # the top knob's lower edge
    assert pb.v - pb.r == pytest.approx(b.v - b.r)  # the lower knob's upper edge
    error = pose.midpoint_px[1] - (top[1] + low[1]) / 2
    assert abs(error) < 0.1 < abs(alone)


def test_a_knob_made_by_hand_keeps_its_centre() -> None:
    assert Knob(100.0, 200.0, 80.0).with_radius(70.0) == Knob(100.0, 200.0, 80.0)


def test_a_pair_straddling_the_centre_is_fitted_from_one_side() -> None:
    """A vertical pair across the tool centre's column: the paper's rule takes the upper
    knob's left edge and the lower knob's right edge, so a spill on that right edge turns
    the pair. With ``knob_fit.same_side_pairs`` (the default) and the masks, both knobs are
    refitted from the side facing the centre from the pair's midpoint (here both left
    edges), and the yaw is right."""
    spacing = CONFIG.intrinsics.fx * 8.0 / CONFIG.peek_height_mm
    cu, cv = CONFIG.pair_reference_px
    top = (cu + 3.6, cv - spacing / 2)
    low = (cu - 2.6, cv + spacing / 2)
    spilt = disc(*low, R) | disc(low[0] + 3, low[1], R)  # its right edge spills 3 px
    masks = [disc(*top, R), spilt]
    knobs = fit_knobs(masks, CONFIG)
    assert sorted(k.su for k in knobs) == [-1, 1]  # opposite sides across the pair
    truth = math.degrees(math.atan2(low[1] - top[1], low[0] - top[0])) - 90.0
    plain = pair_pose(knobs, CONFIG)  # without the masks: the paper's rule
    paper = CONFIG.knob_fit.model_copy(update={"same_side_pairs": False})
    assert pair_pose(knobs, CONFIG.model_copy(update={"knob_fit": paper}), masks=masks) == plain
    pose = pair_pose(knobs, CONFIG, masks=masks)
    assert {k.su for k in pose.knobs} == {1}
    assert abs(pose.yaw_deg - truth) < 0.05 < abs(plain.yaw_deg - truth)
    # the spill still enlarges the shared radius a little (by half its own share)
    assert pose.midpoint_px[0] == pytest.approx((top[0] + low[0]) / 2, abs=0.3)
