"""The servo moves only on confident readings; inspect measures how high a brick sits
(cells of fake devices on a simulated world, as ``test_job_unit.py``)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from types import SimpleNamespace
from typing import Any

import pytest

from eif_exec.core.geometry import Pose
from eif_exec.events import DefectFound, EventBus, LogLine, ServoIteration, StepFinished
from eif_exec.executor.config import DefectConfig, ExecutorConfig, ServoConfig
from eif_exec.executor.servo import (
    UNKNOWN_LOOK,
    Servo,
    ServoError,
    UnknownLookError,
    bracketed_yaw,
)
from perception.camera import CameraConfig
from perception.pipeline import Measurement
from perception.segment.base import Image
from sim.world import World
from sim.world_view import capture_view, render_view
from tests.eif_exec.executor import fakes
from tests.eif_exec.executor.bench import Bench, bench
from tests.eif_exec.executor.conftest import TWO, misplaced_bricks


def test_no_confident_reading_pauses_the_job_after_the_configured_frames() -> None:
    """Without cautious moves (``cautious_moves`` 0): every frame from the first pose."""
    strict = ExecutorConfig(
        servo=ServoConfig(min_confidence=0.999, confident_frames=3, cautious_moves=0)
    )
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


def test_refused_readings_move_the_tool_a_little_towards_them_and_never_press() -> None:
    """Every reading refused: the tool moves part of the way towards each (half, at most
    ``cautious_step_mm``) at the peek's height, looks again, and after ``cautious_moves``
    moves and ``confident_frames`` frames from the last pose the job pauses as before,
    nothing picked or pressed."""
    strict = ExecutorConfig(servo=ServoConfig(min_confidence=0.999))
    cfg = strict.servo
    b = bench(error_mm=1.0, seed=2, executor=strict)
    result = b.job(pause_on_pause_policy=False).run()
    assert result.state == "paused"
    assert result.error is not None
    assert UNKNOWN_LOOK in result.error
    assert "in 6 frames from 4 views" in result.error
    assert result.cursor == 0
    assert b.world.events == []  # nothing picked or pressed
    assert b.camera.frames == cfg.cautious_moves + cfg.confident_frames
    moves = [m.message for m in b.of(LogLine) if "towards it to look again" in m.message]
    assert len(moves) == cfg.cautious_moves
    start = b.arm.moves[1]  # over the peek's target (after the travel above it)
    servo = b.arm.moves[1 : 2 + cfg.cautious_moves]
    assert {round(p.z_mm, 6) for p in servo} == {round(start.z_mm, 6)}  # none lower: no press
    steps = [math.dist((a.x_mm, a.y_mm), (c.x_mm, c.y_mm)) for a, c in itertools.pairwise(servo)]
    assert steps[0] == pytest.approx(0.5, abs=0.05)  # half of the 1 mm reading
    assert all(0 < s <= cfg.cautious_step_mm for s in steps)
    assert b.arm.moves[-1].z_mm > start.z_mm  # lifted clear


def _refusing_far(b: Bench, beyond_mm: float, confidence: float) -> None:
    """The cell's perception reads every pair more than ``beyond_mm`` off the centre at
    ``confidence`` (as the adapted model reads the other-cell look: 0.3-0.6 at 2.4 mm,
    0.85 within 0.4 mm), its readings otherwise unchanged."""
    measure = b.cell.perception.measure

    def refusing(*args: Any, **kwargs: Any) -> Measurement:
        m = measure(*args, **kwargs)
        far = m.pair is not None and math.hypot(*m.pair.offset_mm) > beyond_mm
        if far and m.quality is not None:
            m.quality = dataclasses.replace(m.quality, confidence=confidence)
        return m

    b.cell.perception.measure = refusing  # type: ignore[method-assign]


def test_a_model_that_refuses_far_readings_still_places_by_looking_again_nearer() -> None:
    """Readings refused more than 1 mm off the centre (the servo starts 2.4 mm off): with
    cautious moves the brick is picked and placed where the plan says, every press on a
    confident reading; without them the job pauses before any press."""
    cautious = bench(error_mm=2.4, seed=3)
    _refusing_far(cautious, 1.0, 0.05)
    assert cautious.job().run().state == "completed"
    assert misplaced_bricks(cautious.plan, cautious.world) == []
    assert any("towards it to look again" in m.message for m in cautious.of(LogLine))
    iterations = [e for e in cautious.of(ServoIteration) if e.step_id.endswith("/peek")]
    assert iterations[0].x_mm ** 2 + iterations[0].y_mm ** 2 <= 1.0  # moved on a confident one
    without = ExecutorConfig(servo=ServoConfig(cautious_moves=0))
    b = bench(error_mm=2.4, seed=3, executor=without)
    _refusing_far(b, 1.0, 0.05)
    result = b.job(pause_on_pause_policy=False).run()
    assert result.state == "paused"
    assert b.world.events == []


class _Scripted(Servo):
    """A servo on fakes whose every look reads the target ``offset(pose)`` mm off (the
    tool at ``pose``) at confidence 0.3, below the cell's threshold 0.5; ``nearer``: the
    pair only ever read too near (no target, a ``nearer_pair``)."""

    def __init__(
        self, offset: Any, config: ServoConfig | None = None, *, nearer: bool = False
    ) -> None:
        self.at = Pose()
        motion = SimpleNamespace(move=lambda pose: setattr(self, "at", pose))
        cell = SimpleNamespace(perception=SimpleNamespace(min_confidence=0.5))
        super().__init__(cell, motion, EventBus(), config or ServoConfig(), "job")  # type: ignore[arg-type]
        self.offset, self.nearer, self.frames = offset, nearer, 0

    def look(self, step_id: str | None, **kwargs: Any) -> Any:
        self.frames += 1
        pair = SimpleNamespace(offset_mm=self.offset(self.at), yaw_deg=0.0)
        q = SimpleNamespace(confidence=0.3, parts=dict)
        m = SimpleNamespace(
            quality=None if self.nearer else q, error="no knob pair in view: too near",
            nearest_height_mm=15.0, nearer_pair=pair if self.nearer else None,
        )  # fmt: skip
        return SimpleNamespace(target=None if self.nearer else pair, measurement=m)


def test_cautious_moves_stay_within_the_error_budget_and_never_follow_a_far_reading() -> None:
    cfg = ServoConfig()
    # a reading that always says 3.5 mm further along u (a wrong one: it moves with the tool)
    away = _Scripted(lambda pose: (3.5, 0.0))
    with pytest.raises(UnknownLookError, match="from 4 views"):
        away.run("s/peek", Pose())
    assert math.hypot(away.at.x_mm, away.at.y_mm) == pytest.approx(cfg.max_step_mm)
    assert away.frames == cfg.cautious_moves + cfg.confident_frames
    # a reading beyond max_step_mm (not the pair the program means) is never moved on
    far = _Scripted(lambda pose: (cfg.max_step_mm + 0.5, 0.0))
    with pytest.raises(UnknownLookError, match="in 6 frames:"):
        far.run("s/peek", Pose())
    assert far.at == Pose()
    # a pair only ever read too near: the moves towards it, then the error as without them
    near = _Scripted(lambda pose: (2.0 - pose.x_mm, 0.0), nearer=True)
    with pytest.raises(ServoError, match="too near") as exc:
        near.run("s/peek", Pose())
    assert not isinstance(exc.value, UnknownLookError)
    assert 0 < math.hypot(near.at.x_mm, near.at.y_mm) <= cfg.max_step_mm
    assert near.frames == cfg.cautious_moves + 1  # the last pose's reading: no move left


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

    def accepted_look(self, step_id: str, at: Pose | None, *args: Any, **kwargs: Any) -> Any:
        yaw = self.motion.at.yaw_deg  # type: ignore[attr-defined]
        target = SimpleNamespace(offset_mm=(0.0, 0.0), yaw_deg=2.0 * (yaw - self.TRUE_YAW))
        return SimpleNamespace(target=target, frame=SimpleNamespace(t_ns=0)), at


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
