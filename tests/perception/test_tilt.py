"""LED-ring reflection finding (synthetic and real frames) and the tilt equation."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from perception.labels import list_labelled, load_yolo_polygons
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


REAL_FLOWERS = {
    "WIN_20250115_01_02_58_Pro_mp4-0001_jpg.rf.": (228.0, 370.0),
    "WIN_20250115_01_02_58_Pro_mp4-0011_jpg.rf.": (232.0, 382.0),
}
"""Hand-marked centres (u, v) px of the LED reflection flower in real labelled frames."""


@pytest.mark.parametrize("prefix", sorted(REAL_FLOWERS))
def test_real_frames_washed_out_reflection(datasets: Path, prefix: str) -> None:
    root = datasets / "legoscope-studs"
    frame = next(f for f in list_labelled(root) if f.image.name.startswith(prefix))
    image = np.asarray(cv2.imread(str(frame.image)), dtype=np.uint8)
    knobs = load_yolo_polygons(frame.label, image.shape[1], image.shape[0])
    found = find_reflection(image, knob_masks=knobs)
    assert found is not None
    u, v = REAL_FLOWERS[prefix]
    assert math.hypot(found[0] - u, found[1] - v) < 25.0


def test_exposure_change_keeps_the_ring() -> None:
    for gain in (0.45, 1.0):
        image = draw_ring(brick_frame(), (330.0, 250.0))
        dimmed = np.asarray(np.clip(image.astype(np.float32) * gain, 0, 255), dtype=np.uint8)
        found = find_reflection(dimmed)
        assert found is not None
        assert found == pytest.approx((330.0, 250.0), abs=1.0)


def test_washed_out_patch_is_found() -> None:
    image = brick_frame()
    cv2.circle(image, (300, 260), 30, (250, 250, 252), -1, cv2.LINE_AA)
    found = find_reflection(image)
    assert found == pytest.approx((300.0, 260.0), abs=1.5)
    grey = np.full((480, 640, 3), 120, dtype=np.uint8)
    cv2.circle(grey, (300, 260), 30, (250, 250, 252), -1, cv2.LINE_AA)
    assert find_reflection(grey) is None


def test_a_patch_with_no_weight_on_it_has_its_plain_centroid() -> None:
    """A component whose weight is zero everywhere (a washed-out flat: no whiteness left to
    weigh it by) is placed at its pixels' centroid; it divided by zero before (found on the
    training frames under a changed exposure)."""
    from perception.tilt import _components

    mask = np.zeros((60, 80), dtype=bool)
    mask[10:20, 30:50] = True
    centres, area, _ = _components(mask, np.zeros((60, 80), np.float32), None, (1.0, 1e4))
    assert centres.tolist() == [[39.5, 14.5]]
    assert area.tolist() == [200.0]
