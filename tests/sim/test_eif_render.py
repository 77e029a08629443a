"""The simulated EiF camera: ground truth geometry, reflections, masks, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.camera import CameraConfig
from sim.eif_render import RenderedFrame, render
from sim.eif_scene import BRICK_COLOURS, EifScene, SceneBrick, ToolView

CAMERA = CameraConfig()
FX = CAMERA.intrinsics.fx
CENTRE = CAMERA.intrinsics.centre


def peek(brick: SceneBrick, dx: float = 0.0, yaw_deg: float = 0.0, seed: int = 0) -> RenderedFrame:
    """The frame with the optical axis ``dx`` mm past the brick's knob pair 1."""
    x, y = brick.pair_midpoint_mm(1)
    view = ToolView(x + dx, y, yaw_deg=yaw_deg, seed=seed)
    return render(EifScene((brick,)), view, CAMERA)


def brick_knobs(frame: RenderedFrame) -> dict[tuple[int, int], tuple[float, float]]:
    return {k.stud: k.centre_px for k in frame.knobs if k.brick == 0}


@pytest.mark.parametrize(("rot", "angle"), [(0, 0.0), (90, 90.0)])
def test_pair_straight_under_the_camera(rot: int, angle: float) -> None:
    frame = peek(SceneBrick("2x4", 10, 10, rot=rot))
    assert frame.target is not None
    assert frame.target.midpoint_px == pytest.approx(CENTRE, abs=0.5)
    assert frame.target.angle_deg == pytest.approx(angle, abs=1e-6)
    for i in frame.target.knobs:
        assert frame.knobs[i].radius_px == pytest.approx(CAMERA.knob_radius_px(25.0), rel=0.02)


def test_view_shift_moves_knobs_along_minus_u() -> None:
    brick = SceneBrick("2x4", 10, 10, rot=90)
    before, after = brick_knobs(peek(brick)), brick_knobs(peek(brick, dx=0.5))
    shift = 0.5 * FX / 25.0
    for stud in before.keys() & after.keys():
        assert after[stud][0] == pytest.approx(before[stud][0] - shift, abs=0.1)
        assert after[stud][1] == pytest.approx(before[stud][1], abs=0.1)


def test_yaw_turns_the_pair_angle_the_other_way() -> None:
    brick = SceneBrick("2x4", 10, 10, rot=90)
    straight, turned = peek(brick).target, peek(brick, yaw_deg=2.0).target
    assert straight is not None
    assert turned is not None
    assert turned.angle_deg == pytest.approx(straight.angle_deg - 2.0, abs=1e-6)


def test_pitch_moves_the_reflection_along_minus_u() -> None:
    frame = peek(SceneBrick("2x4", 10, 10, rot=90, pitch_deg=4.0))
    assert frame.reflection is not None
    assert frame.reflection.brick == 0
    u, v = frame.reflection.centre_px
    assert u == pytest.approx(CENTRE[0] - FX * math.tan(math.radians(4.0)), abs=1.0)
    assert v == pytest.approx(CENTRE[1], abs=1.0)


def test_roll_moves_the_reflection_along_minus_v() -> None:
    frame = peek(SceneBrick("2x4", 10, 10, rot=0, roll_deg=3.0))
    assert frame.reflection is not None
    u, v = frame.reflection.centre_px
    assert u == pytest.approx(CENTRE[0], abs=1.0)
    assert v == pytest.approx(CENTRE[1] - FX * math.tan(math.radians(3.0)), abs=1.0)


def test_no_reflection_beyond_the_view_or_on_a_knob() -> None:
    assert peek(SceneBrick("2x4", 10, 10, rot=90, pitch_deg=25.0)).reflection is None
    brick = SceneBrick("2x4", 10, 10, rot=90)
    on_knob = ToolView(11.5 * 8, 10.5 * 8)
    assert render(EifScene((brick,)), on_knob, CAMERA).reflection is None


def test_masks_are_disjoint_inside_the_opening_and_centred() -> None:
    frame = peek(SceneBrick("2x4", 10, 10, rot=90, dx_mm=0.8, dyaw_deg=3.0))
    total = np.zeros(frame.opening.shape, int)
    for knob in frame.knobs:
        total += knob.mask
        assert not np.any(knob.mask & ~frame.opening)
        if knob.visible_fraction > 0.99:
            v, u = np.nonzero(knob.mask)
            assert (u.mean(), v.mean()) == pytest.approx(knob.centre_px, abs=1.0)
    assert total.max() == 1
    assert any(k.visible_fraction > 0.99 for k in frame.knobs)


def test_noise_is_seeded() -> None:
    brick = SceneBrick("2x4", 10, 10, rot=90)
    a, b, c = (peek(brick, seed=s).image for s in (3, 3, 4))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("colour", ["black", "dark_grey", "white"])
def test_image_and_knobs_distinguishable(colour: str) -> None:
    frame = peek(SceneBrick("2x4", 10, 10, rot=90, colour=BRICK_COLOURS[colour]))
    h, w = CAMERA.intrinsics.height, CAMERA.intrinsics.width
    assert frame.image.shape == (h, w, 3)
    assert frame.image.dtype == np.uint8
    gray = frame.image.astype(float).mean(axis=2)
    knob = frame.knobs[frame.target.knobs[0]] if frame.target else frame.knobs[0]
    v, u = np.mgrid[0:h, 0:w]
    dist = np.hypot(u - knob.centre_px[0], v - knob.centre_px[1])
    inner = knob.mask & (dist < knob.radius_px - 8)
    ring = (dist > knob.radius_px - 3) & (dist < knob.radius_px + 6) & frame.opening
    assert abs(gray[inner].mean() - gray[ring].mean()) > 3.0
