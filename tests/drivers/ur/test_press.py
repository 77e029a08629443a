"""The press program and the guards over real sockets: the simulated controller stops a
press at its own force reading, at the bottom, on a stale watchdog (and lifts off) and on a
revoked epoch; a move a frozen controller takes up after the driver gave up on it does not
move."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from drivers.asyncloop import LoopThread
from drivers.errors import DeviceTimeoutError
from drivers.ur.arm import UrArm
from drivers.ur.script import StopReason
from drivers.ur.states import RobotMode, RuntimeState
from eif_exec.core.geometry import Pose
from sim.ur import UrServer
from sim.ur.controller import watchdog_cycles
from sim.world import World

from .conftest import TIME_SCALE, Cell

CONTACT_Z_MM = 100.0
START = Pose(x_mm=200.0, z_mm=CONTACT_Z_MM + 3.0)


@dataclass
class SpringWorld(World):
    """A floor at ``CONTACT_Z_MM`` that pushes back at ``k`` N per mm the TCP is below it."""

    k: float = 40.0

    def force_n(self) -> float:
        with self.lock:
            return max(0.0, (CONTACT_Z_MM - self.tcp_pose.z_mm) * self.k)


@pytest.fixture
def spring() -> Iterator[tuple[Cell, UrArm]]:
    world = SpringWorld()
    with LoopThread("ur-sim") as loop:
        server = UrServer(world, time_scale=TIME_SCALE, robot_mode=RobotMode.RUNNING)
        ports = loop.run(server.start())
        cell = Cell(loop, world, server, ports)  # type: ignore[arg-type]
        arm = UrArm(cell.config())
        try:
            arm.connect()
            arm.move_linear(START)
            yield cell, arm
        finally:
            arm.disconnect()
            loop.run(server.stop())


def wait_until(predicate: object, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():  # type: ignore[operator]
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


def test_the_controller_stops_the_press_at_its_force(spring: tuple[Cell, UrArm]) -> None:
    cell, arm = spring
    stop = arm.press(CONTACT_Z_MM - 5.0, force_n=20.0, speed_mm_s=10.0, accel_mm_s2=2000.0)
    assert stop is not None
    assert stop.reason == "force"
    # one control cycle at 10 mm/s is 0.4 N, the stopl ramp (0.025 mm) 1 N more
    assert 20.0 <= stop.force_n < 21.5
    assert stop.pose.z_mm == pytest.approx(CONTACT_Z_MM - 0.5, abs=0.05)
    record = cell.server.presses[-1]
    assert record.reason == StopReason.FORCE
    assert record.max_force_n < 21.5
    assert not arm.is_moving()
    assert cell.server.runtime_state == RuntimeState.PLAYING  # holding until the next move
    arm.move_linear(START)  # the next program replaces the hold
    assert cell.world.force_n() == 0.0


def test_the_press_stops_at_the_bottom(spring: tuple[Cell, UrArm]) -> None:
    _, arm = spring
    stop = arm.press(CONTACT_Z_MM - 1.0, force_n=500.0, speed_mm_s=10.0, accel_mm_s2=2000.0)
    assert stop is not None
    assert stop.reason == "bottom"
    assert stop.pose.z_mm == pytest.approx(CONTACT_Z_MM - 1.0, abs=0.05)


def test_a_stale_watchdog_stops_the_press_and_lifts(
    spring: tuple[Cell, UrArm], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The driver stops feeding (as a dead executor would): the press stops within the
    watchdog period of controller time and lifts by ``press_backoff_mm``."""
    cell, arm = spring
    # 3 mm to the contact at 0.3 mm/s: 10 s of controller time, past the 6 s watchdog
    arm.press(CONTACT_Z_MM - 5.0, force_n=20.0, speed_mm_s=0.3, wait=False)
    wait_until(lambda: cell.server.presses)  # past its guard: descending
    monkeypatch.setattr(arm, "_feed", lambda *a, **k: None)
    wait_until(lambda: cell.server.presses[-1].ended_at is not None)
    record = cell.server.presses[-1]
    assert record.reason == StopReason.WATCHDOG
    assert record.backed_off
    assert record.stopped_cycle is not None
    quiet = record.stopped_cycle - record.last_feed_cycle  # control cycles
    assert quiet == watchdog_cycles(arm.config.watchdog_s)
    assert cell.world.force_n() == 0.0
    assert cell.server.output_int_register(arm.config.result_register) == StopReason.WATCHDOG
    monkeypatch.undo()


def test_abort_revokes_a_press_and_nothing_moves(spring: tuple[Cell, UrArm]) -> None:
    cell, arm = spring
    arm.press(CONTACT_Z_MM - 5.0, force_n=20.0, speed_mm_s=1.0, wait=False)
    assert arm.abort()
    wait_until(lambda: cell.server.runtime_state == RuntimeState.STOPPED)
    here = cell.world.tcp()
    time.sleep(0.2)
    assert cell.world.tcp() == here
    assert not any(p.backed_off for p in cell.server.presses)  # revoked: no lift either
    assert arm.responsive()
    arm.move_linear(START)  # a new program is the one wanted again


def test_a_move_a_frozen_controller_takes_up_late_does_not_move(cell: Cell) -> None:
    """The driver sends a move into a frozen controller, gives up and aborts; when the
    controller thaws and reads the move, the guard refuses it."""
    cell.server.controller.mode = RobotMode.RUNNING
    arm = UrArm(cell.config(timeout_s=0.5))
    arm.connect()
    try:
        here = cell.world.tcp()
        cell.server.freeze(3.0)
        with pytest.raises(DeviceTimeoutError):
            arm.move_linear(here.model_copy(update={"z_mm": here.z_mm - 50.0}))
        assert not arm.abort()  # the Dashboard does not answer a frozen controller
        assert not arm.responsive()
        wait_until(lambda: not cell.server.frozen)
        wait_until(arm.responsive)  # fresh RTDE data and a Dashboard answer
        time.sleep(0.3)
        assert cell.world.tcp() == here
        assert cell.server.runtime_state == RuntimeState.STOPPED
        arm.move_linear(here.model_copy(update={"z_mm": here.z_mm - 10.0}))
        assert cell.world.tcp().z_mm == pytest.approx(here.z_mm - 10.0)
    finally:
        arm.disconnect()
