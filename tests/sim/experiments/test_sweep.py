"""The rendered measurement sweep: a reduced oracle sweep, and the tilt conversion."""

from __future__ import annotations

import pytest

from perception.camera import CameraConfig
from perception.evaluate import AXES
from sim.experiments.sweep import OracleSegmenter, brick_tilt_deg, rendered_sweep


def testbrick_tilt_deg_signs() -> None:
    # A brick pitched by +p puts the reflection at -u (theta_u < 0); rolled by +r at -v.
    assert brick_tilt_deg((-2.0, 0.0)) == pytest.approx((2.0, 0.0))
    assert brick_tilt_deg((0.0, 3.0)) == pytest.approx((0.0, -3.0))


def test_reduced_oracle_sweep_is_accurate() -> None:
    report = rendered_sweep(
        OracleSegmenter(), CameraConfig(), seed=7, xy_steps=1, yaw_steps=1, tilt_steps=1
    )
    assert report.segmenter == "oracle"
    assert tuple(report.axes) == AXES
    counts = {a: r.commanded for a, r in report.axes.items()}
    assert counts == {"x": 9, "y": 9, "yaw": 3, "pitch": 9, "roll": 9}
    assert all(r.failed == 0 for r in report.axes.values())
    limits = {"x": 0.05, "y": 0.05, "yaw": 0.2, "pitch": 0.15, "roll": 0.15}
    for axis, limit in limits.items():
        r = report.axes[axis]
        assert r.std is not None
        assert r.max_abs is not None
        assert r.max_abs < limit, axis
    assert "errors" not in report.as_json()["axes"]["x"]
    assert len(report.as_json(errors=True)["axes"]["x"]["errors"]) == 9
