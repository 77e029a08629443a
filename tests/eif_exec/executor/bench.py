"""A plan staged in a world with a cell of fake devices on it: the fixture of the executor's
unit tests (``test_*_unit.py``), the in-process counterpart of ``conftest.rig``."""

from __future__ import annotations

import textwrap
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

from eif_exec.compiler import compile_plan
from eif_exec.events import Event, EventBus, FrameEvent
from eif_exec.executor.cell import Cell
from eif_exec.executor.config import ExecutorConfig
from eif_exec.executor.runner import Job
from eif_exec.plan.expand import ResolvedPlan, resolve
from eif_exec.plan.loader import parse_plan
from eif_exec.program import Program
from perception.camera import CameraConfig
from sim.physics import PhysicsConfig
from sim.populate import world_from_plan
from sim.world import World
from tests.eif_exec.executor.fakes import FakeArm, FakeCamera, FakeTool, fake_cell

E = TypeVar("E")

ONE = """
version: 1
name: one
board: {studs: [16, 16], pose: {x_mm: 300.0}}
stock: {studs: [16, 16], pose: {y_mm: -200.0}}
bricks:
  - {id: base, type: 2x4, at: [4, 4, 1]}
"""


@dataclass
class Bench:
    """The world, its plan and program, the fakes and the cell they make, and a bus
    whose events (frames aside) are collected in ``events``."""

    world: World
    plan: ResolvedPlan
    program: Program
    text: str
    arm: FakeArm
    tool: FakeTool
    camera: FakeCamera
    cell: Cell
    bus: EventBus
    events: list[Event] = field(default_factory=list)

    def of(self, kind: type[E]) -> list[E]:
        return [e for e in self.events if isinstance(e, kind)]

    def job(self, config: ExecutorConfig | None = None, **kwargs: Any) -> Job:
        return Job("j", self.program, self.cell, self.bus, config, **kwargs)

    def listen(self, listener: Callable[[Event | FrameEvent], None]) -> None:
        self.bus.subscribe(listener)


def bench(
    text: str = ONE,
    *,
    error_mm: float = 0.0,
    seed: int = 0,
    physics: PhysicsConfig | None = None,
    executor: ExecutorConfig | None = None,
    z_mm: float = 0.0,
    yaw_deg: float = 0.0,
    camera_config: CameraConfig | None = None,
) -> Bench:
    """``text`` staged with ``error_mm`` of calibration error (both plates, a direction
    drawn from ``seed``; ``z_mm``: the plates that much higher; ``yaw_deg``: turned that
    much about their origins), on a connected cell of fakes with the LED on."""
    text = textwrap.dedent(text)
    rp = resolve(parse_plan(text, "plan.yaml"))
    world = world_from_plan(
        rp, calibration_error_mm=error_mm, calibration_z_mm=z_mm, calibration_yaw_deg=yaw_deg,
        seed=seed, physics=physics,
    )  # fmt: skip
    arm, tool = FakeArm(world), FakeTool(world)
    cell = fake_cell(world, executor=executor, arm=arm, tool=tool, camera_config=camera_config)
    assert isinstance(cell.camera, FakeCamera)
    cell.connect()
    tool.set_led(True)
    bus = EventBus()
    b = Bench(world, rp, compile_plan(rp), text, arm, tool, cell.camera, cell, bus)
    bus.subscribe(lambda e: b.events.append(e) if not isinstance(e, FrameEvent) else None)
    return b
