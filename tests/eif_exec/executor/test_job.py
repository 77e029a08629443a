"""Jobs on the simulated cell through the real drivers: builds, defects, pause, resume."""

from __future__ import annotations

from collections import Counter

import pytest

from eif_exec.events import (
    DefectFound,
    Event,
    FrameEvent,
    JobStateChanged,
    StepFinished,
    StepStarted,
)
from eif_exec.executor.config import DefectConfig, ExecutorConfig
from eif_exec.executor.runner import Job, JobControl, safe_height_mm
from sim.physics import PhysicsConfig
from tests.eif_exec.executor.conftest import Rig, misplaced_bricks, rig


def seated_as_planned(r: Rig) -> list[str]:
    """Bricks not where the plan puts them (seated, level) in the true world."""
    return misplaced_bricks(r.plan, r.world)


def test_builds_with_calibration_error_through_the_drivers() -> None:
    with rig(error_mm=1.5, seed=3) as r:
        result = Job("j", r.program, r.cell, r.bus).run()
        assert result.state == "completed"
        assert seated_as_planned(r) == []
        finished = [e for e in r.events if isinstance(e, StepFinished)]
        assert [e.step_id for e in finished] == [s.id for s in r.program.steps]
        assert all(e.ok for e in finished)
        # the peek measured the plate's calibration error: 1.5 mm
        peek = finished[0]
        assert peek.site_offset is not None
        err = (peek.site_offset.x_mm**2 + peek.site_offset.y_mm**2) ** 0.5
        assert err == pytest.approx(1.5, abs=0.1)
        # the job ends clear of the structure
        assert r.world.tcp().z_mm >= safe_height_mm(r.program, 25.0) - 0.01
        states = [e.state for e in r.of(JobStateChanged)]
        assert states == ["running", "completed"]


def test_open_loop_at_two_mm_fails_the_pick_and_pauses() -> None:
    """A press onto misaligned knobs must end at the press force (15 N), not at the arm's
    150 N protective stop, 3.4 mm further at 40 N/mm: at time scale 50 the force poll has
    8 ms of wall time for that (a CI run once missed it), at 10 it has 42 ms."""
    config = ExecutorConfig(closed_loop=False)
    with rig(error_mm=2.0, seed=1, time_scale=10.0) as r:
        result = Job("j", r.program, r.cell, r.bus, config, pause_on_pause_policy=False).run()
        assert result.state == "paused"
        defects = r.of(DefectFound)
        assert [d.defect_kind for d in defects] == ["pick_failed"]
        assert r.world.held is None
        assert [e.kind for e in r.world.events] == ["pick_failed", "pick_failed"]


def test_a_loose_brick_is_flagged_and_pressed_again() -> None:
    physics = PhysicsConfig(loose_base=1.0, loose_edge=1.0, reseat=1.0)
    with rig(physics=physics, seed=2) as r:
        result = Job("j", r.program, r.cell, r.bus).run()
        assert result.state == "completed"
        defects = r.of(DefectFound)
        assert {d.brick for d in defects} == {"base", "top"}
        assert all(d.defect_kind == "loose" and d.action == "repress" for d in defects)
        assert all(d.values["tilt_deg"] >= 1.0 for d in defects)
        assert seated_as_planned(r) == []
        assert [e.kind for e in r.world.events].count("reseated") == 2


def test_a_loose_brick_that_stays_loose_pauses_the_job() -> None:
    physics = PhysicsConfig(loose_base=1.0, loose_edge=1.0, reseat=0.0)
    config = ExecutorConfig(defects=DefectConfig(max_represses=1))
    with rig(physics=physics) as r:
        result = Job("j", r.program, r.cell, r.bus, config, pause_on_pause_policy=False).run()
        assert result.state == "paused"
        actions = [d.action for d in r.of(DefectFound)]
        assert actions == ["repress", "pause"]
        assert result.cursor == 4  # after base's inspect: the next step is top's peek


def test_pause_resume_and_cancel_take_effect_between_steps() -> None:
    control = JobControl()
    seen: list[str] = []

    def listener(e: Event | FrameEvent) -> None:
        if isinstance(e, StepFinished):
            seen.append(e.step_id)
            if e.step_id == "base/pick":
                control.pause()
        if isinstance(e, JobStateChanged) and e.state == "paused":
            control.cancel()

    with rig(listener=listener) as r:
        result = Job("j", r.program, r.cell, r.bus, control=control).run()
        assert result.state == "cancelled"
        assert seen == ["base/peek", "base/pick"]
        assert result.cursor == 2
        assert r.world.tcp().z_mm >= safe_height_mm(r.program, 25.0) - 0.01
        assert [e.state for e in r.of(JobStateChanged)] == ["running", "paused", "cancelled"]


def test_an_interrupted_job_resumes_at_its_cursor_and_repeats_no_step() -> None:
    control = JobControl()

    def listener(e: Event | FrameEvent) -> None:
        if isinstance(e, StepFinished) and e.step_id == "base/place":
            control.interrupt()

    with rig(listener=listener, error_mm=1.0) as r:
        first = Job("j", r.program, r.cell, r.bus, control=control).run()
        assert first.state == "interrupted"
        assert first.cursor == 3
        second = Job("j", r.program, r.cell, r.bus, start=first.cursor, offsets=first.offsets,
                     state="interrupted").run()  # fmt: skip
        assert second.state == "completed"
        started = Counter(e.step_id for e in r.of(StepStarted))
        assert set(started.values()) == {1}
        assert len(started) == len(r.program.steps)
        assert seated_as_planned(r) == []


def test_resuming_with_the_brick_already_in_the_tool_skips_the_pick() -> None:
    control = JobControl()

    def listener(e: Event | FrameEvent) -> None:
        if isinstance(e, StepFinished) and e.step_id == "base/peek":
            control.interrupt()

    with rig(listener=listener) as r:
        first = Job("j", r.program, r.cell, r.bus, control=control).run()
        # the process "died" during the pick, after the brick was taken
        r.world.hold(r.world.brick("base"))
        second = Job("j", r.program, r.cell, r.bus, start=first.cursor, offsets=first.offsets,
                     state="interrupted").run()  # fmt: skip
        assert second.state == "completed"
        pick = [e for e in r.events if isinstance(e, StepFinished) and e.step_id == "base/pick"]
        assert pick[0].measured == {"resumed_holding": 1.0}
        assert seated_as_planned(r) == []


def test_without_frame_recording_only_a_defect_encodes_its_frame() -> None:
    frames: list[FrameEvent] = []

    def listener(e: Event | FrameEvent) -> None:
        if isinstance(e, FrameEvent):
            frames.append(e)

    physics = PhysicsConfig(loose_base=1.0, loose_edge=1.0, reseat=1.0)
    config = ExecutorConfig(record_frames=False)
    with rig(physics=physics, listener=listener) as r:
        assert Job("j", r.program, r.cell, r.bus, config).run().state == "completed"
        defects = r.of(DefectFound)
    assert frames == []
    assert defects
    assert all(d.frame_jpeg and d.frame_jpeg[:2] == b"\xff\xd8" for d in defects)
