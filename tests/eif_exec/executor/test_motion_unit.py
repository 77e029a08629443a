"""The press on a cell of fake devices: it stops at the configured force, whatever it
presses on, and goes its whole way when there is nothing to press on."""

from __future__ import annotations

from dataclasses import replace

import pytest

from eif_exec.core.geometry import KNOB_HEIGHT_MM
from eif_exec.events import StepFinished
from eif_exec.executor.config import ExecutorConfig, MotionConfig
from eif_exec.executor.motion import PRESS_START_MM, Motion, target_pose
from eif_exec.executor.runner import safe_height_mm
from eif_exec.program import RobotPose
from tests.eif_exec.executor.bench import Bench, bench


def press_over(b: Bench, target: RobotPose, force_n: float, dx_mm: float = 0.0) -> Motion:
    motion = Motion(b.cell, MotionConfig(press_force_n=force_n), safe_height_mm(b.program, 25.0))
    over = target_pose(target, b.cell.perception.config.peek_height_mm)
    motion.travel_to(over.model_copy(update={"x_mm": over.x_mm + dx_mm}))
    return motion


def overshoot_n(b: Bench) -> float:
    """How far past the press force one poll of the fake arm can take the load cell."""
    return b.world.physics.stiffness_n_per_mm * b.arm.poll_step_mm + 1e-9


@pytest.mark.parametrize("force_n", [8.0, 15.0, 30.0])
def test_a_press_on_a_brick_stops_at_the_configured_force(force_n: float) -> None:
    b = bench()
    pick = b.program.steps[1]
    assert pick.kind == "pick"
    target = pick.target.robot
    motion = press_over(b, target, force_n)
    over = b.arm.tcp_pose()
    result = motion.press(over, target)
    assert result.contact
    assert force_n <= result.force_n < force_n + overshoot_n(b)
    # the arm stopped there: still pressing with that force, short of the overshoot
    assert b.world.force_n() == result.force_n
    assert b.arm.tcp_pose().z_mm == result.z_mm
    assert result.z_mm > result.seated_z_mm - motion.config.press_overshoot_mm
    assert result.seated_z_mm == pytest.approx(target.z_mm - KNOB_HEIGHT_MM)
    # captured: seated on the brick (past it only by the load cell's stiffness)
    stiffness = b.world.physics.stiffness_n_per_mm
    assert result.high_mm == pytest.approx(
        -(result.force_n - b.world.physics.insertion_force_n) / stiffness
    )


def test_a_press_standing_on_the_knobs_stops_at_the_force_above_them() -> None:
    """2.5 mm off the chamfer cannot capture: the tool stands on the knobs, where the force
    rises at once, and the press ends at the press force, far below the arm's limit."""
    b = bench()
    target = b.program.steps[1].target.robot
    motion = press_over(b, target, 15.0, dx_mm=2.5)
    result = motion.press(b.arm.tcp_pose(), target)
    assert result.contact
    assert 15.0 <= result.force_n < 15.0 + overshoot_n(b)
    assert result.high_mm == pytest.approx(
        KNOB_HEIGHT_MM - result.force_n / b.world.physics.stiffness_n_per_mm
    )
    assert not b.arm.protective_stopped


def test_a_press_over_the_table_goes_its_whole_way() -> None:
    """Nothing under the tool (off both plates): no force, down to the overshoot."""
    b = bench()
    target = b.program.steps[1].target.robot
    nothing = replace(target, x_mm=-100.0, y_mm=100.0)
    assert b.world.plate_under(target_pose(nothing, 0.0)) is None
    motion = press_over(b, nothing, 15.0)
    result = motion.press(b.arm.tcp_pose(), nothing)
    assert not result.contact
    assert result.force_n == 0.0
    assert result.z_mm == pytest.approx(result.seated_z_mm - motion.config.press_overshoot_mm)
    # the last move is to the press start; the press itself is the controller's program
    assert b.arm.moves[-1].z_mm == pytest.approx(result.seated_z_mm + PRESS_START_MM)


def test_a_job_presses_with_the_configured_force() -> None:
    b = bench()
    config = ExecutorConfig(motion=MotionConfig(press_force_n=25.0))
    assert b.job(config).run().state == "completed"
    presses = {e.step_id: e.measured for e in b.of(StepFinished) if "press_force_n" in e.measured}
    assert set(presses) == {"base/pick", "base/place"}
    for measured in presses.values():
        assert 25.0 <= measured["press_force_n"] < 25.0 + overshoot_n(b)
