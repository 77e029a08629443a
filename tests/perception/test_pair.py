"""The knob pair: which two knobs one stud apart (or n, a spanning pair), the same-side
refit, the pose geometry."""

from __future__ import annotations

import math

import pytest

from eif_exec.core.errors import PerceptionError
from eif_exec.core.geometry import BRICK_HEIGHT_MM, wrap_deg
from eif_exec.executor.config import ServoConfig
from perception.camera import CameraConfig, Intrinsics, ToolCalibration
from perception.knob_fit import Knob, fit_knobs
from perception.knob_pose import knob_pose, knob_reference_px
from perception.pair import pair_height_mm, pair_pose
from perception.pipeline import Perception
from sim.eif_render import render
from sim.eif_scene import EifScene, SceneBrick, ToolView
from tests.perception.test_knob_fit import CONFIG, R, disc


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
    # (the near side across the pair: a chord's middle would take half the spill)
    sides = CONFIG.knob_fit.model_copy(update={"across": "near_side"})
    config = CONFIG.model_copy(update={"knob_fit": sides})
    paper = sides.model_copy(update={"same_side_pairs": False})
    assert pair_pose(knobs, CONFIG.model_copy(update={"knob_fit": paper}), masks=masks) == plain
    pose = pair_pose(knobs, config, masks=masks)
    assert {k.su for k in pose.knobs} == {1}
    assert abs(pose.yaw_deg - truth) < 0.05 < abs(plain.yaw_deg - truth)
    # the spill still enlarges the shared radius a little (by half its own share)
    assert pose.midpoint_px[0] == pytest.approx((top[0] + low[0]) / 2, abs=0.3)


def test_a_single_knob_is_seen_in_the_tools_cavity_with_the_yaw_of_its_neighbours() -> None:
    spacing = CONFIG.intrinsics.fx * 8.0 / CONFIG.peek_height_mm
    ref = knob_reference_px(CONFIG)
    cu, cv = CONFIG.pair_reference_px
    # the +x cavity appears half a stud up the image from the pair reference (yaw 90)
    assert ref == pytest.approx((cu, cv - spacing / 2))
    target = Knob(ref[0] + 5.0, ref[1] - 3.0, R)
    lower = Knob(ref[0] + 0.7 * spacing, ref[1] + 0.7 * spacing, 0.72 * R)  # a layer lower
    alone = knob_pose([lower, target], CONFIG, spacing_tolerance=0.12)
    assert alone.knob.u == pytest.approx(target.u)
    assert alone.yaw_deg is None  # no knob at its height in view: the calibrated yaw stands
    assert alone.neighbours == ()
    mm = 25.0 / 830.0
    assert alone.offset_mm == pytest.approx((5 * mm, -3 * mm))
    # a neighbour one stud along the grid, turned 3 degrees, gives the yaw
    a = math.radians(90.0 + 3.0)
    beside = Knob(target.u + spacing * math.cos(a), target.v + spacing * math.sin(a), R)
    turned = knob_pose([target, beside, lower], CONFIG, spacing_tolerance=0.12)
    assert turned.yaw_deg == pytest.approx(3.0)
    assert turned.neighbours == (beside,)
    with pytest.raises(PerceptionError, match="no knob in view"):
        knob_pose([lower], CONFIG, spacing_tolerance=0.12)


WIDE = CameraConfig(intrinsics=Intrinsics(fx=415.0, fy=415.0))
"""Twice the shipped field of view: two knobs two studs apart are in view."""


@pytest.mark.parametrize(
    ("dx", "dy", "yaw"), [(0.0, 0.0, 90.0), (1.0, -0.7, 90.0), (1.5, 0.0, 92.0), (-1.2, 1.2, -90.0)]
)
def test_a_spanning_pair_on_a_rendered_frame(dx: float, dy: float, yaw: float) -> None:
    # two 1x1 pillars two studs apart, the camera 25 mm above their knob tops over the
    # stud between them, up to 1.7 mm off: the plate's knobs between them are in view,
    # 9.6 mm lower, and must not pair up at about the spanning pitch
    scene = EifScene((SceneBrick("1x1", 10, 10), SceneBrick("1x1", 12, 10)))
    z = 25.0 + BRICK_HEIGHT_MM
    frame = render(scene, ToolView(11.5 * 8 + dx, 10.5 * 8 + dy, yaw_deg=yaw, height_mm=z), WIDE)
    truth = [k.centre_px for k in frame.knobs if k.brick is not None]
    mid = ((truth[0][0] + truth[1][0]) / 2, (truth[0][1] + truth[1][1]) / 2)
    servo = ServoConfig()
    m = Perception(WIDE).measure(
        frame.image,
        spacing=2,
        max_yaw_deg=servo.max_pair_yaw_deg,
        spacing_tolerance=servo.pair_spacing_tolerance,
        pitch_range=servo.pitch_range,
        refit_beyond=servo.refit_beyond,
    )
    assert m.pair is not None, m.error
    assert m.pair.spacing == 2
    assert math.dist(m.pair.midpoint_px, mid) < 1.2  # 0.07 mm on the knob tops
    assert m.pair.height_mm == pytest.approx(25.0, rel=0.03)  # from the 16 mm pitch
    assert m.pair.yaw_deg == pytest.approx(wrap_deg(yaw - 90.0, 180.0), abs=0.5)
    # the same frame searched for an adjacent pair finds the plate's knobs, not this one
    adjacent = Perception(WIDE).measure(frame.image, spacing_tolerance=0.12, pitch_range=0.0)
    assert adjacent.pair is None or math.dist(adjacent.pair.midpoint_px, mid) > 20


def test_a_spanning_pairs_height_takes_its_pitch() -> None:
    fx = CONFIG.intrinsics.fx
    a, b = Knob(320.0, 100.0, R), Knob(320.0, 100.0 + fx * 16 / 20, R)  # 16 mm at 20 mm
    assert pair_height_mm(a, b, CONFIG, spacing=2) == pytest.approx(20.0)
    assert pair_height_mm(a, b, CONFIG) == pytest.approx(10.0)  # read as one stud apart
    with pytest.raises(PerceptionError, match="2 studs"):
        pair_pose([Knob(320, 240, R), Knob(320, 240 + fx * 8 / 25, R)], CONFIG, spacing=2)
