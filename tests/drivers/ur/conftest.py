"""The simulated UR controller on a loop thread, and a driver connected to it."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import pytest

from drivers.asyncloop import LoopThread
from drivers.ur.arm import UrArm
from drivers.ur.config import UrArmConfig
from drivers.ur.states import RobotMode
from eif_exec.core.geometry import Pose
from sim.ur import UrServer
from tests.conftest import ForceWorld

TIME_SCALE = 20.0  # a 1 s move takes 50 ms


@dataclass
class Cell:
    loop: LoopThread
    world: ForceWorld
    server: UrServer
    ports: dict[str, int]

    def config(self, **overrides: object) -> UrArmConfig:
        fields: dict[str, object] = {
            "type": "ur",
            "dashboard_port": self.ports["dashboard"],
            "primary_port": self.ports["primary"],
            "rtde_port": self.ports["rtde"],
            "recovery_timeout_s": 5.0,
            # the client feeds the watchdog at wall-clock rates: 0.3 s of wall time
            "watchdog_s": 0.3 * TIME_SCALE,
        }
        fields.update(overrides)
        return UrArmConfig.model_validate(fields)


@pytest.fixture
def cell() -> Iterator[Cell]:
    world = ForceWorld()
    with LoopThread("ur-sim") as loop:
        server = UrServer(world, time_scale=TIME_SCALE)
        ports = loop.run(server.start())
        try:
            yield Cell(loop, world, server, ports)
        finally:
            loop.run(server.stop())


@pytest.fixture
def arm(cell: Cell) -> Iterator[UrArm]:
    arm = UrArm(cell.config())
    arm.connect()
    try:
        yield arm
    finally:
        arm.disconnect()


@contextmanager
def watched_rig(
    start: Pose, *, time_scale: float, watchdog_s: float, speed_mm_s: float
) -> Iterator[tuple[Cell, UrArm]]:
    """The watched-motion tests' rig (``test_watch``, ``test_path``): a running controller
    with its TCP at ``start`` and a driver connected to it, the watchdog and the approach
    speed as given."""
    world = ForceWorld()
    world.set_tcp(start)
    with LoopThread("ur-sim") as loop:
        server = UrServer(world, time_scale=time_scale, robot_mode=RobotMode.RUNNING)
        ports = loop.run(server.start())
        cell = Cell(loop, world, server, ports)
        arm = UrArm(cell.config(watchdog_s=watchdog_s, speed_mm_s=speed_mm_s))
        try:
            arm.connect()
            yield cell, arm
        finally:
            arm.disconnect()
            loop.run(server.stop())


def wait_until(predicate: Callable[[], object], timeout_s: float = 60.0) -> None:
    """Until ``predicate()`` (the limit only keeps a hang from running on)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.001)
