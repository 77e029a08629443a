"""The cycle time's account and its fewer frames on a cell of fake devices (issue 31):
every step's phases add up to its duration; the place's check of its release is the
inspect's first servo frame; a pick's check is taken on the lift, off the step's path."""

from __future__ import annotations

import pytest

from eif_exec.core.geometry import Pose
from eif_exec.events import Event, FrameEvent, StepFinished, StepStarted
from eif_exec.executor.servo import Servo
from eif_exec.executor.timing import PHASES, job_timing
from tests.eif_exec.executor.bench import bench
from tests.eif_exec.executor.conftest import TWO, misplaced_bricks


def test_every_step_is_timed_by_phase_and_the_phases_add_up() -> None:
    b = bench(TWO, error_mm=1.0, seed=2)
    assert b.job().run().state == "completed"
    steps = b.of(StepFinished)
    for s in steps:
        assert set(s.timing) <= set(PHASES), s.step_id
        assert sum(s.timing.values()) == pytest.approx(s.duration_s, abs=2e-3), s.step_id
    kinds = {s.step_kind: s.timing for s in steps}
    assert {"press", "twist"} <= set(kinds["pick"]) & set(kinds["place"])
    assert "frames" in kinds["peek"]
    assert "inspect" in kinds["inspect"]  # the move to the reflection target
    t = job_timing(steps, {s.step_id: 0.5 for s in steps})
    assert t["bricks"] == 2
    assert t["elapsed_s"] == pytest.approx(sum(s.duration_s for s in steps), abs=1e-3)
    assert t["ratio"] == pytest.approx(t["elapsed_s"] / (0.5 * len(steps)), abs=1e-3)
    assert [row["brick"] for row in t["per_brick"]] == ["base", "top"]


def test_the_place_check_is_the_inspects_first_frame_and_the_pick_check_is_on_the_lift() -> None:
    b = bench(TWO, error_mm=1.0, seed=2)
    frames: list[FrameEvent] = []

    def on(event: Event | FrameEvent) -> None:
        if isinstance(event, FrameEvent):
            frames.append(event)

    b.listen(on)
    assert b.job().run().state == "completed"
    assert misplaced_bricks(b.plan, b.world) == []
    by_step: dict[str, int] = {}
    for f in frames:
        assert f.step_id is not None
        by_step[f.step_id] = by_step.get(f.step_id, 0) + 1
    for s in b.of(StepFinished):
        n = by_step.get(s.step_id, 0)
        if s.step_kind == "place":
            assert n == 1, s.step_id  # the release's check, measured for the inspect
        elif s.step_kind == "inspect":
            # its servo's iterations after the first (that one is the place's frame) and
            # the reflection's frame
            assert n == s.iterations - 1 + 1, s.step_id
            assert "position_error_mm" in s.measured
            assert "tilt_deg" in s.measured
        elif s.step_kind == "pick":
            assert n == s.iterations + 1, s.step_id  # its servo's and the check on the lift
    assert b.camera.frames == len(frames)


@pytest.mark.parametrize("converges", [True, False], ids=["converged", "not-converged"])
def test_the_inspect_goes_on_to_its_reflection_while_the_place_check_is_measured(
    monkeypatch: pytest.MonkeyPatch, converges: bool
) -> None:
    """A full inspect moves on to its reflection target while the place's check (its first
    servo frame) is measured, as it would once its servo converged there: one move, to the
    reflection. A check that does not converge at once (``converged_at`` None) brings the
    tool back to the place's view to servo from there, then to the reflection again: the
    same frames (the place's, then the servo's after the first and the reflection's), the
    brick inspected and seated either way."""
    if not converges:
        monkeypatch.setattr(Servo, "converged_at", lambda *a, **k: None)
    b = bench(TWO, error_mm=1.0, seed=2)
    frames: list[FrameEvent] = []
    started: dict[str, int] = {}
    moves: dict[str, list[Pose]] = {}  # the arm's moves by step

    def on(event: Event | FrameEvent) -> None:
        if isinstance(event, FrameEvent):
            frames.append(event)
        elif isinstance(event, StepStarted):
            started[event.step_id] = len(b.arm.moves)
        elif isinstance(event, StepFinished):
            moves[event.step_id] = list(b.arm.moves[started[event.step_id] :])

    b.listen(on)
    assert b.job().run().state == "completed"
    assert misplaced_bricks(b.plan, b.world) == []
    inspects = [s for s in b.of(StepFinished) if s.step_kind == "inspect"]
    assert inspects
    for s in inspects:
        assert "tilt_deg" in s.measured
        assert "position_error_mm" in s.measured
        n = sum(1 for f in frames if f.step_id == s.step_id)
        assert n == s.iterations - 1 + 1, s.step_id
        went = moves[s.step_id]
        if converges:
            assert len(went) == 1, went  # on to the reflection, no move back
        else:
            assert len(went) >= 3, went  # to the reflection, back to the view, to it again
            assert went[-1] == went[0]  # the same reflection target
