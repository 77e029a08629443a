"""LED-ring reflection finding (synthetic frames) and the tilt equation."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from perception.tilt import find_reflection, tilt_deg

BRICK_BGR = (40, 80, 200)
"""An orange-red brick top."""
RING_RADIUS_PX = 40.0
DOT_RADIUS_PX = 6
N_DOTS = 8


def brick_frame(width: int = 640, height: int = 480) -> NDArray[np.uint8]:
    return np.full((height, width, 3), BRICK_BGR, dtype=np.uint8)


def draw_ring(
    image: NDArray[np.uint8], centre: tuple[float, float], phase_deg: float = 0.0
) -> NDArray[np.uint8]:
    """Eight white dots on a circle, drawn at 1/16 px precision."""
    shift = 4
    for k in range(N_DOTS):
        angle = math.radians(phase_deg + 360 * k / N_DOTS)
        u = centre[0] + RING_RADIUS_PX * math.cos(angle)
        v = centre[1] + RING_RADIUS_PX * math.sin(angle)
        point = (round(u * 2**shift), round(v * 2**shift))
        cv2.circle(image, point, DOT_RADIUS_PX * 2**shift, (255, 255, 255), -1, cv2.LINE_AA, shift)
    return image


@pytest.mark.parametrize(
    ("centre", "phase"),
    [((320.0, 240.0), 0.0), ((351.3, 201.7), 17.0), ((250.5, 300.25), 33.0)],
)
def test_ring_centre_found_within_a_pixel(centre: tuple[float, float], phase: float) -> None:
    found = find_reflection(draw_ring(brick_frame(), centre, phase))
    assert found is not None
    assert math.hypot(found[0] - centre[0], found[1] - centre[1]) < 1.0


def test_plain_frame_and_one_or_two_dots_give_none() -> None:
    assert find_reflection(brick_frame()) is None
    rng = np.random.default_rng(0)
    for n in (1, 2):
        image = brick_frame()
        for _ in range(n):
            u, v = (int(x) for x in rng.integers((50, 50), (590, 430)))
            cv2.circle(image, (u, v), DOT_RADIUS_PX, (255, 255, 255), -1)
        assert find_reflection(image) is None


def test_dots_on_one_side_are_not_a_ring() -> None:
    image = brick_frame()
    for u in (200, 260, 320, 380):
        cv2.circle(image, (u, 240), DOT_RADIUS_PX, (255, 255, 255), -1)
    assert find_reflection(image) is None


def test_white_tool_background_is_not_a_reflection() -> None:
    grey = np.full((480, 640, 3), 120, dtype=np.uint8)
    assert find_reflection(draw_ring(grey, (320.0, 240.0))) is None


def test_knob_masks_and_search_radius_reject_blobs() -> None:
    image = draw_ring(brick_frame(), (320.0, 240.0))
    knob = np.zeros(image.shape[:2], dtype=bool)
    knob[150:330, 230:410] = True
    assert find_reflection(image, knob_masks=[knob]) is None
    assert find_reflection(image, search_radius_px=20.0) is None
    found = find_reflection(image, knob_masks=[~knob], search_radius_px=100.0)
    assert found == pytest.approx((320.0, 240.0), abs=1.0)


def test_tilt_equation() -> None:
    d = 830 * math.tan(math.radians(2.0))
    assert tilt_deg((320 + d, 240.0), (320.0, 240.0), 830.0, 830.0) == pytest.approx((2.0, 0.0))
    assert tilt_deg((320.0, 240 - d), (320.0, 240.0), 830.0, 830.0) == pytest.approx((0.0, -2.0))
    # The paper's 0.07 deg per pixel near 0 with f = 830 px.
    assert tilt_deg((321.0, 240.0), (320.0, 240.0), 830.0, 830.0)[0] == pytest.approx(
        0.069, abs=1e-3
    )
    with pytest.raises(ValueError, match="focal"):
        tilt_deg((0.0, 0.0), (0.0, 0.0), 0.0, 830.0)
