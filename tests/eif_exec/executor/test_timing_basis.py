"""The timing basis a run keeps in its job's options, and the bound read back from it."""

from __future__ import annotations

import logging

import pytest

from eif_exec.events import StepFinished
from eif_exec.executor.config import MotionConfig
from eif_exec.executor.estimate import estimate
from eif_exec.executor.timing_basis import OPTION, TimingBasis, timing_with_bound
from eif_exec.program import Program

from .test_estimate_unit import _program as tower_program


def finished(program: Program, seconds: float) -> list[StepFinished]:
    """Every step finished in ``seconds`` (the step's kind and brick as the program's)."""
    return [
        StepFinished(
            job_id="j",
            step_id=s.id,
            index=i,
            step_kind=s.kind,
            brick=s.brick or "",
            ok=True,
            duration_s=seconds,
            cursor=i + 1,
        )
        for i, s in enumerate(program.steps)
    ]


def test_the_basis_goes_through_the_options_whole() -> None:
    slow = MotionConfig(travel_speed_mm_s=300.0, accel_mm_s2=800.0)
    basis = TimingBasis(slow, 42.5, 25.0)
    assert TimingBasis.from_options({OPTION: basis.to_option()}) == basis
    assert TimingBasis.from_options({}) is None  # a job not run yet


def test_an_unreadable_basis_is_none_and_logged(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        assert TimingBasis.from_options({OPTION: '{"motion": {"speed_mm_s": -1}}'}) is None
        assert TimingBasis.from_options({OPTION: "not json"}) is None
    assert [
        r.getMessage().startswith(f"a job's {OPTION} cannot be read") for r in caplog.records
    ] == [True, True]


def test_the_bound_is_the_cells_and_its_ratio_only_at_the_real_speed() -> None:
    program = tower_program()
    steps = finished(program, 2.0)
    default = timing_with_bound(steps, program, TimingBasis(MotionConfig(), 40.0))
    bound = estimate(program, MotionConfig(), 40.0).bound_seconds
    assert default["bound_seconds"] == pytest.approx(bound, abs=1e-3)
    assert default["ratio"] == pytest.approx(default["elapsed_s"] / bound, abs=1e-3)
    assert "time_scale" not in default
    slow = timing_with_bound(
        steps, program, TimingBasis(MotionConfig(travel_speed_mm_s=250.0), 40.0)
    )
    assert slow["bound_seconds"] > default["bound_seconds"]  # the cell's own limits
    scaled = timing_with_bound(steps, program, TimingBasis(MotionConfig(), 40.0, 25.0))
    assert (scaled["ratio"], scaled["time_scale"]) == (None, 25.0)
    assert scaled["bound_seconds"] == default["bound_seconds"]
