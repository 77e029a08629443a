from __future__ import annotations

import math

import pytest

from eif_exec.core.geometry import (
    BRICK_HEIGHT_MM,
    KNOB_HEIGHT_MM,
    STUD_PITCH_MM,
    Pose,
    knob_top_mm,
    rotation_rpy,
    stud_centre_mm,
    wrap_deg,
)


def test_lego_dimensions() -> None:
    assert (STUD_PITCH_MM, BRICK_HEIGHT_MM, KNOB_HEIGHT_MM) == (8.0, 9.6, 1.7)
    assert stud_centre_mm(0, 0) == (4.0, 4.0)
    assert stud_centre_mm(2.5, 1) == (24.0, 12.0)
    assert knob_top_mm(0) == pytest.approx(1.7)
    assert knob_top_mm(2) == pytest.approx(20.9)


def test_pose_yaw_rotates_about_z_counter_clockwise() -> None:
    pose = Pose(x_mm=100.0, y_mm=50.0, z_mm=10.0, yaw_deg=90.0)
    x, y, z = pose.apply((8.0, 0.0, 0.0))
    assert (x, y, z) == pytest.approx((100.0, 58.0, 10.0))


def test_rotation_matches_z_y_x_composition() -> None:
    r = rotation_rpy(10.0, 20.0, 30.0)
    for row in r:  # orthonormal rows
        assert math.fsum(v * v for v in row) == pytest.approx(1.0)
    # pitch alone tips +x down towards -z
    rp = rotation_rpy(0.0, 90.0, 0.0)
    assert [rp[i][0] for i in range(3)] == pytest.approx([0.0, 0.0, -1.0])


@pytest.mark.parametrize(
    ("angle", "folded"), [(0.0, 0.0), (180.0, 180.0), (-180.0, 180.0), (270.0, -90.0), (720.5, 0.5)]
)
def test_wrap_deg(angle: float, folded: float) -> None:
    assert wrap_deg(angle) == pytest.approx(folded)


def test_wrap_deg_with_a_period_of_180_folds_axis_directions() -> None:
    assert wrap_deg(92.0 - 180.0 - 90.0, 180.0) == pytest.approx(2.0)
    assert wrap_deg(90.0, 180.0) == pytest.approx(90.0)
    assert wrap_deg(-90.0, 180.0) == pytest.approx(90.0)
