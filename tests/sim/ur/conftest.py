"""The simulated UR controller on a loop thread, powered off (``sim``) or running
(``running``), with the world whose load cell the test sets."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from drivers.asyncloop import LoopThread
from drivers.ur.states import RobotMode
from sim.ur import UrServer
from tests.conftest import ForceWorld

from .support import TIME_SCALE, Sim


def make_sim(mode: RobotMode) -> Iterator[Sim]:
    world = ForceWorld()
    with LoopThread("ur-sim") as loop:
        server = UrServer(world, time_scale=TIME_SCALE, robot_mode=mode)
        ports = loop.run(server.start())
        try:
            yield Sim(world, server, ports)
        finally:
            loop.run(server.stop())


@pytest.fixture
def sim() -> Iterator[Sim]:
    yield from make_sim(RobotMode.POWER_OFF)


@pytest.fixture
def running() -> Iterator[Sim]:
    yield from make_sim(RobotMode.RUNNING)
