"""Every guarded move watches the watchdog and the epoch in every control cycle while it
moves (``MOVE_LINES``: the ``movel`` in a thread the program's loop kills, then ``stopl``),
over real sockets: the issue's reproduction (a 3 s move whose feeds stop after 0.3 s went
on to its target) now stops within the watchdog period plus the deceleration."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator

import pytest

from drivers.errors import DeviceFault
from drivers.ur.arm import UrArm
from drivers.ur.script import StopReason
from drivers.ur.states import RuntimeState, SafetyStatus
from eif_exec.core.geometry import Pose
from sim.ur.controller import STEP_S, MoveRecord, watchdog_cycles

from .conftest import Cell, wait_until, watched_rig

TIME_SCALE = 2.0
WATCHDOG_S = 0.3 * TIME_SCALE  # controller seconds: 0.3 s of the client's wall time
SPEED_MM_S, ACCEL_MM_S2 = 100.0, 500.0
TARGET = Pose(x_mm=300.0, z_mm=200.0)  # 300 mm at 100 mm/s: a 3 s move


@pytest.fixture
def rig() -> Iterator[tuple[Cell, UrArm]]:
    with watched_rig(
        Pose(z_mm=200.0), time_scale=TIME_SCALE, watchdog_s=WATCHDOG_S, speed_mm_s=SPEED_MM_S
    ) as rig:
        yield rig


def _mm(p: tuple[float, float, float] | None) -> tuple[float, float, float]:
    assert p is not None
    return (p[0] * 1000.0, p[1] * 1000.0, p[2] * 1000.0)


def _stopped(cell: Cell) -> MoveRecord:
    wait_until(lambda: cell.server.runtime_state == RuntimeState.STOPPED)
    return cell.server.moves[-1]


def test_a_move_whose_feeds_stop_stops_within_the_period_plus_the_deceleration(
    rig: tuple[Cell, UrArm], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The issue's reproduction: a 3 s ``move_linear``, the watchdog no longer fed once it
    is under way (as a dead executor's): the controller's watch kills the ``movel`` within
    the period (in control cycles) and ``stopl``s at the move's acceleration."""
    cell, arm = rig
    arm.move_linear(TARGET, accel_mm_s2=ACCEL_MM_S2, wait=False)
    wait_until(lambda: cell.world.tcp().x_mm > 20.0)  # cruising (0.3 s into the move)
    monkeypatch.setattr(arm, "_feed", lambda *a, **k: None)
    record = _stopped(cell)
    assert record.reason == StopReason.WATCHDOG
    assert record.stopped_cycle is not None
    assert record.stopped_cycle - record.last_feed_cycle == watchdog_cycles(WATCHDOG_S)
    fed, stopped, rest = _mm(record.fed_at_m), _mm(record.stopped_at_m), _mm(record.rest_at_m)
    period_mm = SPEED_MM_S * watchdog_cycles(WATCHDOG_S) * STEP_S  # cruising the period
    braking_mm = SPEED_MM_S**2 / (2 * ACCEL_MM_S2)  # 10 mm of stopl at 500 mm/s^2
    assert stopped[0] - fed[0] <= period_mm + 1e-6
    assert record.speed_m_s * 1000.0 == pytest.approx(SPEED_MM_S)  # it was cruising
    assert rest[0] - stopped[0] == pytest.approx(braking_mm, abs=0.2)
    assert rest[0] < TARGET.x_mm - 200.0, f"went on to x {rest[0]:.1f} mm"
    here = cell.world.tcp()
    assert here.x_mm == pytest.approx(rest[0], abs=1e-6)
    assert cell.server.output_int_register(arm.config.result_register) == StopReason.WATCHDOG
    with pytest.raises(DeviceFault, match="its watch: watchdog"):
        arm.wait_motion()
    time.sleep(0.2)
    assert cell.world.tcp() == here  # halted: nothing moves on
    monkeypatch.undo()
    arm.move_linear(TARGET, accel_mm_s2=ACCEL_MM_S2)  # fed again: the next move runs
    assert cell.world.tcp().x_mm == pytest.approx(TARGET.x_mm)


def test_a_move_whose_epoch_is_revoked_stops_at_once(rig: tuple[Cell, UrArm]) -> None:
    """The epoch revoked mid-move (``abort`` writes 0 before its Dashboard ``stop``): the
    watch stops it in the next cycle, while the watchdog is still fed."""
    cell, arm = rig
    arm.move_linear(TARGET, accel_mm_s2=ACCEL_MM_S2, wait=False)
    wait_until(lambda: cell.world.tcp().x_mm > 20.0)
    arm._feed(epoch=0)  # the abort's first half, without the Dashboard's stop
    record = _stopped(cell)
    assert record.reason == StopReason.REVOKED
    stopped, rest = _mm(record.stopped_at_m), _mm(record.rest_at_m)
    assert rest[0] - stopped[0] == pytest.approx(SPEED_MM_S**2 / (2 * ACCEL_MM_S2), abs=0.2)
    assert rest[0] < TARGET.x_mm - 200.0
    with pytest.raises(DeviceFault, match="its watch: revoked"):
        arm.wait_motion()


def test_a_twist_keeps_watching(rig: tuple[Cell, UrArm], monkeypatch: pytest.MonkeyPatch) -> None:
    """The twist (a re-orientation: the driver sends it right after a press, replacing the
    press's watching hold) is a watched move too, no ``movel`` that runs to its end."""
    cell, arm = rig
    here = cell.world.tcp()
    tilted = here.model_copy(update={"pitch_deg": 30.0})
    arm.move_linear(tilted, speed_mm_s=5.0, wait=False)  # 30 deg at 5 mm/s x 0.1 m: ~10 s
    wait_until(lambda: abs(cell.world.tcp().pitch_deg) > 1.0)
    monkeypatch.setattr(arm, "_feed", lambda *a, **k: None)
    record = _stopped(cell)
    assert record.reason == StopReason.WATCHDOG
    assert record.stopped_cycle is not None
    assert record.stopped_cycle - record.last_feed_cycle == watchdog_cycles(WATCHDOG_S)
    pitch = cell.world.tcp().pitch_deg
    assert 1.0 < abs(pitch) < 20.0, f"tilted on to {pitch:.1f} deg"
    time.sleep(0.2)
    assert math.isclose(cell.world.tcp().pitch_deg, pitch)


LIVENESS_S = 0.3  # wall seconds without a heartbeat before the driver holds the watchdog


def test_a_caller_that_stops_beating_stops_the_arm(rig: tuple[Cell, UrArm]) -> None:
    """The watchdog proves the caller works, not only the reader thread: a move sent with
    ``wait=False`` by a caller that then hangs (it calls the arm no more) is stopped by the
    controller's watch, while the reader thread goes on receiving and answering."""
    cell, arm = rig
    arm.config = arm.config.model_copy(update={"liveness_s": LIVENESS_S})
    arm.move_linear(TARGET, accel_mm_s2=ACCEL_MM_S2, wait=False)
    # the caller "hangs": from here on it only watches the simulator, never the arm
    record = _stopped(cell)
    assert record.reason == StopReason.WATCHDOG
    assert _mm(record.rest_at_m)[0] < TARGET.x_mm - 100.0
    received, held = arm.packages_received, arm.watchdog_held
    assert held > 0  # the reader answered packages, with the watchdog held
    wait_until(lambda: arm.packages_received > received + 10)  # and it lives on
    assert arm.is_connected
    with pytest.raises(DeviceFault, match="its watch: watchdog"):
        arm.wait_motion()


def test_a_caller_waiting_on_its_move_keeps_it_going(rig: tuple[Cell, UrArm]) -> None:
    """The control: the same move, far longer than the liveness window plus the watchdog
    period, runs to its end while the caller waits on it (a motion wait beats)."""
    cell, arm = rig
    arm.config = arm.config.model_copy(update={"liveness_s": LIVENESS_S})
    arm.move_linear(TARGET, accel_mm_s2=ACCEL_MM_S2)
    assert cell.world.tcp().x_mm == pytest.approx(TARGET.x_mm)
    record = cell.server.moves[-1]
    assert record.reason is None
    assert record.ended_at is not None
    assert record.ended_at - record.started_at > 2 * (LIVENESS_S * TIME_SCALE + WATCHDOG_S)
    assert arm.watchdog_held == 0


def test_a_safeguard_stop_pauses_a_move_and_its_clearing_resumes_it(
    rig: tuple[Cell, UrArm],
) -> None:
    """A safeguard stop mid-move: the controller pauses the program and the driver's wait
    waits (it does not fail the move); cleared, the move goes on to its target. A move sent
    while the safeguard holds waits for the clearing, then runs."""
    cell, arm = rig
    ctl = cell.server.controller
    arm.move_linear(TARGET, accel_mm_s2=ACCEL_MM_S2, wait=False)
    wait_until(lambda: cell.world.tcp().x_mm > 20.0)
    ctl.safeguard_stop()
    here = cell.world.tcp()
    time.sleep(0.3)
    assert cell.world.tcp() == here  # paused
    clear = threading.Timer(0.5, ctl.safeguard_clear)
    clear.start()
    arm.wait_motion()  # waits through the safeguard stop
    clear.join()
    assert cell.world.tcp().x_mm == pytest.approx(TARGET.x_mm)
    ctl.safeguard_stop()
    # sent once the driver knows of the stop: a package the controller sent before it may
    # still be on its way, and a move sent on it is refused (it failed so at load 20)
    wait_until(lambda: arm.latest_state().safety_status == SafetyStatus.SAFEGUARD_STOP)
    clear = threading.Timer(0.5, ctl.safeguard_clear)
    clear.start()
    arm.move_linear(Pose(z_mm=200.0), accel_mm_s2=ACCEL_MM_S2)
    clear.join()
    assert cell.world.tcp().x_mm == pytest.approx(0.0, abs=1e-6)
