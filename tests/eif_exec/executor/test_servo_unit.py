"""The servo moves only on confident readings; inspect measures how high a brick sits
(cells of fake devices on a simulated world, as ``test_job_unit.py``)."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace
from typing import Any

import pytest

from eif_exec.core.geometry import Pose
from eif_exec.events import DefectFound, EventBus, StepFinished
from eif_exec.executor.config import DefectConfig, ExecutorConfig, ServoConfig
from eif_exec.executor.servo import UNKNOWN_LOOK, Servo, bracketed_yaw
from perception.camera import CameraConfig
from perception.segment.base import Image
from sim.world import World
from sim.world_view import capture_view, render_view
from tests.eif_exec.executor import fakes
from tests.eif_exec.executor.bench import bench
from tests.eif_exec.executor.conftest import TWO, misplaced_bricks


def test_no_confident_reading_pauses_the_job_after_the_configured_frames() -> None:
    strict = ExecutorConfig(servo=ServoConfig(min_confidence=0.999, confident_frames=3))
    b = bench(error_mm=1.0, seed=2, executor=strict)
    result = b.job(pause_on_pause_policy=False).run()
    assert result.state == "paused"
    assert result.error is not None
    assert UNKNOWN_LOOK in result.error
    assert "no confident reading of the knob pair in 3 frames" in result.error
    assert result.cursor == 0  # the first step runs again on resume
    assert b.camera.frames == 3  # three looks at the first peek, no move between them
    assert b.world.events == []  # nothing picked or pressed
    ok = bench(error_mm=1.0, seed=2).job().run()
    assert ok.state == "completed"


def test_the_camera_configs_threshold_refuses_readings_as_perceive_reports_them() -> None:
    """The camera config's ``min_confidence`` (what ``accepted`` says) is the servo's too:
    above every reading's confidence, the job pauses before any press."""
    camera = CameraConfig()
    camera = camera.model_copy(
        update={"segmentation": camera.segmentation.model_copy(update={"min_confidence": 0.999})}
    )
    b = bench(error_mm=1.0, seed=2, camera_config=camera)
    assert b.cell.perception.min_confidence == 0.999
    result = b.job(pause_on_pause_policy=False).run()
    assert result.state == "paused"
    assert result.error is not None
    assert UNKNOWN_LOOK in result.error
    assert b.world.events == []
    (step,) = list(b.of(StepFinished))
    assert not step.ok


def test_a_brick_that_sits_high_is_measured_and_called_loose(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    lift_mm = 1.7  # a brick resting on the knobs instead of on them: one knob height

    def render_high(world: World, camera: CameraConfig, seq: int = 0) -> Image:
        v = capture_view(world, seq)
        if v.view is not None and any(e.kind == "placed" for e in world.events):
            v = dataclasses.replace(
                v, view=dataclasses.replace(v.view, height_mm=v.view.height_mm - lift_mm)
            )
        return render_view(v, camera, seq)

    config = ExecutorConfig(defects=DefectConfig(on_loose="fail"))
    seated = bench(executor=config)
    assert seated.job().run().state == "completed"
    monkeypatch.setattr(fakes, "render_world", render_high)
    b = bench(executor=config)
    result = b.job(pause_on_pause_policy=False).run()
    assert result.state == "failed"
    (defect,) = b.of(DefectFound)
    assert defect.defect_kind == "loose"
    assert "mm high: not seated" in defect.message
    assert defect.values["sits_high_mm"] == pytest.approx(lift_mm, abs=0.6)


@pytest.mark.parametrize("z_mm", [-1.5, 1.5])
def test_a_z_calibration_error_is_measured_and_neither_slows_the_servo_nor_unseats_a_brick(
    z_mm: float,
) -> None:
    b = bench(TWO, error_mm=1.5, seed=4, z_mm=z_mm)
    result = b.job().run()
    assert result.state == "completed"
    assert misplaced_bricks(b.plan, b.world) == []
    peeks = [e for e in b.of(StepFinished) if e.step_id.endswith("/peek")]
    # the camera nearer the knobs by z_mm (the height's bias aside: +1 to +3.3 % on these
    # frames, the shipped model's facing edges about half a pixel outwards)
    assert all(p.measured["height_mm"] == pytest.approx(25.0 - z_mm, abs=1.0) for p in peeks)
    assert max(p.iterations for p in peeks) <= 3
    inspects = [e for e in b.of(StepFinished) if e.step_id.endswith("/inspect")]
    assert all(abs(i.measured["sits_high_mm"]) < 0.5 for i in inspects)
    assert not [d for d in b.of(DefectFound) if "not seated" in d.message]


class _Overstating(Servo):
    """A servo whose pair reads twice the tool's true yaw error (``TRUE_YAW`` the right one)."""

    TRUE_YAW = 10.0

    def confident_look(self, step_id: str, *, knobs: int = 2, spacing: int = 1) -> Any:
        yaw = self.motion.at.yaw_deg  # type: ignore[attr-defined]
        target = SimpleNamespace(offset_mm=(0.0, 0.0), yaw_deg=2.0 * (yaw - self.TRUE_YAW))
        return SimpleNamespace(target=target, frame=SimpleNamespace(t_ns=0))


def test_a_reading_that_overstates_the_yaw_converges_instead_of_swinging() -> None:
    """Turned by the full reading, a pair read at twice its error swings the tool from
    +d to -d for ever (the house's right-2 peek did: +-0.67 deg for five iterations, and the
    place took the last swing, 0.8 deg off: left loose); between two readings of opposite
    sign the servo turns to where they cross zero."""
    motion = SimpleNamespace(at=None)
    motion.move = lambda pose: setattr(motion, "at", pose)
    servo = _Overstating(None, motion, EventBus(), ServoConfig(), "job")  # type: ignore[arg-type]
    result = servo.run("s/peek", Pose(yaw_deg=10.0 + 0.4))
    assert result.converged, result
    assert result.pose.yaw_deg == pytest.approx(10.0, abs=ServoConfig().yaw_threshold_deg / 2)
    assert result.iterations <= 3
    assert bracketed_yaw(None, (5.0, 1.0)) == 4.0  # no earlier reading: the full turn
    assert bracketed_yaw((5.0, 1.0), (4.0, 0.5)) == 3.5  # the same sign: the full turn
    assert bracketed_yaw((5.0, 1.0), (4.0, -1.0)) == pytest.approx(4.5)  # crossed: between
