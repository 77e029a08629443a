"""What the camera sees at a peek: the frame and the tool's bore on the knob tops, and
which pairs of knobs fit in it."""

from __future__ import annotations

import pytest

from eif_exec.core.view import SHIPPED_VIEW, TOOL_BORE_RADII, PeekView
from perception.camera import CameraConfig, Intrinsics
from sim import eif_render


def wide(fx: float) -> PeekView:
    return PeekView.of_camera((640, 480), (fx, fx), (320.0, 240.0), 25.0)


def test_the_shipped_view_is_the_shipped_camera_and_the_renderer_bore() -> None:
    assert CameraConfig().peek_view() == SHIPPED_VIEW
    assert TOOL_BORE_RADII == eif_render.BORE_RADII  # the simulator draws the same bore
    # 19.3 x 14.5 mm at 25 mm; the bore 0.4 and 0.46 of the height
    (left, right), (top, bottom) = SHIPPED_VIEW.frame_u_mm, SHIPPED_VIEW.frame_v_mm
    assert (left + right, top + bottom) == pytest.approx((19.28, 14.46), abs=0.01)
    assert SHIPPED_VIEW.bore_mm == pytest.approx((0.4 * 480 * 25 / 830, 0.46 * 480 * 25 / 830))


def test_a_pair_fits_when_both_knob_rims_are_inside_with_margin() -> None:
    # adjacent knobs' rims are 6.4 mm out, the bore 6.65 mm: in, but not with 2 mm to spare
    assert SHIPPED_VIEW.fits_pair(1, margin_mm=0.0)
    assert not SHIPPED_VIEW.fits_pair(1)
    assert not SHIPPED_VIEW.fits_pair(2, margin_mm=0.0)  # rims 10.4 mm out
    # twice the field of view: the bore 13.3 mm, two studs apart fit, three do not
    assert wide(415.0).fits_pair(2)
    assert not wide(415.0).fits_pair(3)
    assert not wide(460.0).fits_pair(2)  # 12.0 mm: less than 2 mm to spare
    assert wide(300.0).fits_pair(3)


def test_the_frame_cuts_the_view_where_it_is_narrower_than_the_bore() -> None:
    # a principal point near the top edge: the frame, not the bore, limits v there
    off = PeekView.of_camera((640, 480), (415.0, 415.0), (320.0, 100.0), 25.0)
    assert off.frame_v_mm[0] == pytest.approx(100 * 25 / 415)
    assert not off.fits_pair(2)
    assert off.sees(0.0, 5.0)
    assert not off.sees(0.0, -7.0)


def test_a_camera_config_gives_its_view() -> None:
    config = CameraConfig(intrinsics=Intrinsics(fx=415.0, fy=415.0), peek_height_mm=25.0)
    assert config.peek_view() == wide(415.0)
    narrow = config.model_copy(
        update={"calibration": config.calibration.model_copy(update={"bore_radii": (0.3, 0.3)})}
    )
    assert not narrow.peek_view().fits_pair(2)
