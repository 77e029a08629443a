"""A blended path (``Arm.move_path``: one guarded program, its ``movel``s blended at the
corners) over real sockets: it rounds its corners without stopping and ends at rest on its
last point, and it is watched as a move is: a revoked epoch, a stale watchdog or a
protective stop in the middle of a blend stops the arm there, and nothing moves after."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import pytest

from drivers.base import PathPoint
from drivers.errors import DeviceFault, ProtectiveStopError
from drivers.ur.arm import UrArm
from drivers.ur.script import StopReason, WatchedPath, parse_program
from drivers.ur.states import RuntimeState
from eif_exec.core.geometry import Pose
from sim.ur.controller import STEP_S, MoveRecord, watchdog_cycles
from sim.ur.motion import BlendedPath

from .conftest import Cell, wait_until, watched_rig

TIME_SCALE = 2.0
WATCHDOG_S = 0.3 * TIME_SCALE
SPEED_MM_S, ACCEL_MM_S2, BLEND_MM = 100.0, 500.0, 20.0
START = Pose(z_mm=200.0)
UP = Pose(z_mm=260.0)  # lift 60 mm
ACROSS = Pose(x_mm=300.0, z_mm=260.0)  # travel 300 mm
DOWN = Pose(x_mm=300.0, z_mm=200.0)  # approach 60 mm


def points(blend_mm: float = BLEND_MM) -> list[PathPoint]:
    return [
        PathPoint(UP, SPEED_MM_S, ACCEL_MM_S2, blend_mm),
        PathPoint(ACROSS, SPEED_MM_S, ACCEL_MM_S2, blend_mm),
        PathPoint(DOWN, SPEED_MM_S, ACCEL_MM_S2, 0.0),
    ]


@pytest.fixture
def rig() -> Iterator[tuple[Cell, UrArm]]:
    with watched_rig(
        START, time_scale=TIME_SCALE, watchdog_s=WATCHDOG_S, speed_mm_s=SPEED_MM_S
    ) as rig:
        yield rig


def in_first_blend(cell: Cell) -> bool:
    """Off the lift's line and not yet at the travel height: on the first corner's arc."""
    here = cell.world.tcp()
    return here.x_mm > 1.0 and here.z_mm < UP.z_mm - 1.0


def _stopped(cell: Cell) -> MoveRecord:
    wait_until(lambda: cell.server.runtime_state == RuntimeState.STOPPED)
    return cell.server.moves[-1]


def _mm(p: tuple[float, float, float] | None) -> tuple[float, float, float]:
    assert p is not None
    return (p[0] * 1000.0, p[1] * 1000.0, p[2] * 1000.0)


def test_a_path_rounds_its_corners_in_one_program_and_ends_at_rest(
    rig: tuple[Cell, UrArm],
) -> None:
    cell, arm = rig
    moves = len(cell.server.moves)
    arm.move_path(points(), wait=False)
    seen: list[Pose] = []
    while arm.is_moving():
        seen.append(cell.world.tcp())
        time.sleep(0.002)
    arm.wait_motion()
    end = arm.tcp_pose()
    assert math.dist((end.x_mm, end.z_mm), (DOWN.x_mm, DOWN.z_mm)) < 1e-6
    assert len(cell.server.moves) == moves + 1  # one program for the three lines
    record = cell.server.moves[-1]
    assert record.reason is None
    assert record.ended_at is not None
    # the corners were cut (a stop at a waypoint would pass through it), by at most the
    # blend radius from the polyline
    for corner in (UP, ACROSS):
        nearest = min(math.dist((p.x_mm, p.z_mm), (corner.x_mm, corner.z_mm)) for p in seen)
        assert BLEND_MM * (math.sqrt(2) - 1) * 0.9 < nearest <= BLEND_MM
    assert min(p.z_mm for p in seen if 1.0 < p.x_mm < 299.0) >= UP.z_mm - BLEND_MM
    # the same lines with a stop at each corner take more of the controller's cycles (its
    # motion's clock: a stall of this machine stands it still, the sim time runs on)
    arm.move_linear(START, speed_mm_s=SPEED_MM_S, accel_mm_s2=ACCEL_MM_S2)
    before = len(cell.server.moves)
    for p in points():
        arm.move_linear(p.pose, speed_mm_s=SPEED_MM_S, accel_mm_s2=ACCEL_MM_S2)
    lines = cell.server.moves[before:]
    assert len(lines) == 3
    assert all(m.reason is None and m.ended_at is not None for m in lines)
    assert record.cycles < sum(m.cycles for m in lines)


def test_a_path_program_is_the_driver_s_and_its_blends_never_overlap(
    rig: tuple[Cell, UrArm],
) -> None:
    """The program sent is the guarded path form; a blend asked for more than half of a
    line it joins is cut to that (a controller skips a waypoint whose blends overlap)."""
    cell, arm = rig
    sent: list[str] = []
    real = arm._send_program

    def spy(make, **kw):  # type: ignore[no-untyped-def]
        sent.append(make(1))
        return real(make, **kw)

    arm._send_program = spy  # type: ignore[method-assign]
    arm.move_path(points(blend_mm=500.0))
    program = parse_program(sent[-1])
    path = program.statements[-1]
    assert isinstance(path, WatchedPath)
    radii = [m.blend_m * 1000.0 for m in path.moves]
    assert radii == pytest.approx([30.0, 30.0, 0.0])  # half the 60 mm lines
    seg = cell.server.controller.segment
    assert seg is None or isinstance(seg, BlendedPath)
    assert not any("blend radius cut" in line for line in cell.server.controller.log)


def test_a_path_revoked_mid_blend_stops_on_the_arc(rig: tuple[Cell, UrArm]) -> None:
    cell, arm = rig
    arm.move_path(points(), wait=False)
    wait_until(lambda: in_first_blend(cell))
    arm._feed(epoch=0)  # the abort's first half
    record = _stopped(cell)
    assert record.reason == StopReason.REVOKED
    stopped, rest = _mm(record.stopped_at_m), _mm(record.rest_at_m)
    assert 0.0 < stopped[0] < BLEND_MM
    assert UP.z_mm - BLEND_MM < stopped[2] < UP.z_mm
    braking_mm = record.speed_m_s * 1000.0 * record.speed_m_s / (2 * ACCEL_MM_S2 / 1000.0)
    assert math.dist(stopped, rest) <= braking_mm + 0.2
    assert rest[0] < 2 * BLEND_MM
    with pytest.raises(DeviceFault, match="its watch: revoked"):
        arm.wait_motion()
    here = cell.world.tcp()
    time.sleep(0.2)
    assert cell.world.tcp() == here  # halted: nothing moves on


def test_a_path_whose_feeds_stop_mid_blend_stops_within_the_period(
    rig: tuple[Cell, UrArm], monkeypatch: pytest.MonkeyPatch
) -> None:
    cell, arm = rig
    arm.move_path(points(), wait=False)
    wait_until(lambda: in_first_blend(cell))
    monkeypatch.setattr(arm, "_feed", lambda *a, **k: None)
    record = _stopped(cell)
    assert record.reason == StopReason.WATCHDOG
    assert record.stopped_cycle is not None
    assert record.stopped_cycle - record.last_feed_cycle == watchdog_cycles(WATCHDOG_S)
    fed, stopped, rest = _mm(record.fed_at_m), _mm(record.stopped_at_m), _mm(record.rest_at_m)
    period_mm = SPEED_MM_S * watchdog_cycles(WATCHDOG_S) * STEP_S  # at most the path speed
    assert math.dist(fed, stopped) <= period_mm + 1e-6
    assert math.dist(stopped, rest) <= SPEED_MM_S**2 / (2 * ACCEL_MM_S2) + 0.2
    assert rest[0] < ACROSS.x_mm - 100.0, f"went on to x {rest[0]:.1f} mm"
    with pytest.raises(DeviceFault, match="its watch: watchdog"):
        arm.wait_motion()
    here = cell.world.tcp()
    time.sleep(0.2)
    assert cell.world.tcp() == here
    monkeypatch.undo()
    arm.move_linear(DOWN)  # fed again: the next move runs
    assert cell.world.tcp().x_mm == pytest.approx(DOWN.x_mm)


def test_a_protective_stop_mid_blend_stops_the_path(rig: tuple[Cell, UrArm]) -> None:
    cell, arm = rig
    arm.move_path(points(), wait=False)
    wait_until(lambda: in_first_blend(cell))
    with cell.world.lock:
        cell.world.force = cell.server.force_limit_n + 1.0
    with pytest.raises(ProtectiveStopError):
        arm.wait_motion(timeout_s=5.0)
    here = cell.world.tcp()
    assert here.x_mm < 2 * BLEND_MM
    time.sleep(0.2)
    assert cell.world.tcp() == here
    with cell.world.lock:
        cell.world.force = 0.0
    with pytest.raises(ProtectiveStopError):
        arm.move_path(points())  # refused until unlocked
    assert cell.world.tcp() == here
