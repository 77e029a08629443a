"""The online plate estimate: recovers a known pose error, its uncertainty shrinks as the
sites spread, an outlier is left out and a moved plate restarts it."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Literal

import numpy as np
import pytest

from eif_exec.events import CalibrationUpdated, StepFinished
from eif_exec.executor.calibration import PlateEstimator, Sample, job_calibration
from eif_exec.executor.config import CalibrationConfig

ORIGIN = (250.0, 100.0)


def truth_offset(x: float, y: float, dx: float, dy: float, yaw_deg: float) -> tuple[float, float]:
    """Where a plate turned ``yaw_deg`` about ``ORIGIN`` and shifted (dx, dy) moves (x, y)."""
    t = math.radians(yaw_deg)
    vx, vy = x - ORIGIN[0], y - ORIGIN[1]
    rx = math.cos(t) * vx - math.sin(t) * vy
    ry = math.sin(t) * vx + math.cos(t) * vy
    return dx + rx - vx, dy + ry - vy


def samples(
    n: int, dx: float, dy: float, yaw: float, noise_mm: float = 0.0, seed: int = 0
) -> list[Sample]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        x, y = ORIGIN[0] + rng.uniform(0, 96), ORIGIN[1] + rng.uniform(0, 64)
        ox, oy = truth_offset(x, y, dx, dy, yaw)
        out.append(Sample(
            step_id=f"b{i}/peek", x_mm=x, y_mm=y, dx_mm=ox + rng.normal(0, noise_mm + 1e-12),
            dy_mm=oy + rng.normal(0, noise_mm + 1e-12), yaw_deg=yaw + rng.normal(0, 0.3),
        ))  # fmt: skip
    return out


def test_recovers_shift_and_yaw_exactly_without_noise() -> None:
    est = PlateEstimator("board", ORIGIN, CalibrationConfig())
    for s in samples(6, -1.96, -2.27, 0.5):
        assert est.add(s)[0] == "accepted"
    e = est.estimate
    assert e is not None
    assert e.peeks == 6
    assert e.dx_mm == pytest.approx(-1.96, abs=1e-3)
    assert e.dy_mm == pytest.approx(-2.27, abs=1e-3)
    # the yaw comes from the positions (noise-free) more than from the noisy yaw readings
    assert e.yaw_deg == pytest.approx(0.5, abs=0.01)


def test_uncertainty_shrinks_and_covers_the_error() -> None:
    est = PlateEstimator("board", ORIGIN, CalibrationConfig())
    sds = []
    for s in samples(12, 1.2, 2.5, -0.7, noise_mm=0.03, seed=3):
        est.add(s)
        e = est.estimate
        assert e is not None
        sds.append(e.sd_yaw_deg)
    assert sds[-1] < sds[0] / 3
    e = est.estimate
    assert e is not None
    assert abs(e.dx_mm - 1.2) < 4 * e.sd_x_mm
    assert abs(e.yaw_deg + 0.7) < 4 * e.sd_yaw_deg


def test_prediction_moves_a_site_to_the_truth() -> None:
    est = PlateEstimator("board", ORIGIN, CalibrationConfig())
    for s in samples(5, 3.0, 0.0, 0.5):
        est.add(s)
    o = est.offset_at(ORIGIN[0] + 80, ORIGIN[1] + 40)
    assert o is not None
    tx, ty = truth_offset(ORIGIN[0] + 80, ORIGIN[1] + 40, 3.0, 0.0, 0.5)
    assert o.x_mm == pytest.approx(tx, abs=1e-3)
    assert o.y_mm == pytest.approx(ty, abs=1e-3)
    assert o.yaw_deg == pytest.approx(0.5, abs=0.01)
    assert PlateEstimator("board", ORIGIN, CalibrationConfig()).offset_at(0, 0) is None


def test_an_outlier_is_left_out_and_reported() -> None:
    est = PlateEstimator("board", ORIGIN, CalibrationConfig())
    good = samples(6, 1.0, 1.0, 0.2, noise_mm=0.02)
    for s in good[:4]:
        est.add(s)
    before = est.estimate
    wrong = Sample("x/peek", ORIGIN[0] + 20, ORIGIN[1] + 20, 1.0 + 8.0, 1.0)  # a pitch off
    verdict, miss = est.add(wrong)
    assert verdict == "outlier"
    assert miss == pytest.approx(8.0, abs=0.2)
    assert before is not None
    assert est.estimate == replace(before, outliers=1)
    assert est.add(good[4])[0] == "accepted"  # the next agrees: the outlier stays out
    e = est.estimate
    assert e is not None
    assert e.peeks == 5
    assert e.outliers == 1
    assert e.restarts == 0
    assert e.dx_mm == pytest.approx(1.0, abs=0.05)


def test_a_bumped_plate_restarts_the_estimate() -> None:
    est = PlateEstimator("board", ORIGIN, CalibrationConfig())
    for s in samples(5, 1.0, 1.0, 0.0, noise_mm=0.02):
        est.add(s)
    bumped = samples(4, 2.5, -0.5, 0.0, noise_mm=0.02, seed=7)
    assert est.add(bumped[0])[0] == "outlier"
    assert est.add(bumped[1])[0] == "restarted"
    for s in bumped[2:]:
        assert est.add(s)[0] == "accepted"
    e = est.estimate
    assert e is not None
    assert e.restarts == 1
    assert e.peeks == 4
    assert e.dx_mm == pytest.approx(2.5, abs=0.05)
    assert e.dy_mm == pytest.approx(-0.5, abs=0.05)


def test_job_calibration_reports_each_plates_last_estimate() -> None:
    def update(plate: Literal["board", "stock"], dx: float, peeks: int) -> CalibrationUpdated:
        return CalibrationUpdated(
            job_id="j", plate=plate, step_id="s", verdict="accepted", dx_mm=dx, dy_mm=0.0,
            yaw_deg=0.0, sd_x_mm=0.1, sd_y_mm=0.1, sd_yaw_deg=0.1, peeks=peeks,
        )  # fmt: skip

    finished = StepFinished(
        job_id="j", step_id="s", index=0, step_kind="peek", brick="b", ok=True, cursor=1
    )
    got = job_calibration([update("board", 1.0, 1), finished, update("board", 1.5, 2)])
    assert list(got) == ["board"]
    assert got["board"]["dx_mm"] == 1.5
    assert got["board"]["peeks"] == 2
