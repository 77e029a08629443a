"""A simulated cell staged with a plan, a cell connected to it through the drivers, and the
world-truth check that the socket and the fake-device tests share."""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TypeVar

from eif_exec.cell.devices import build_cell
from eif_exec.compiler import compile_plan
from eif_exec.events import Event, EventBus, FrameEvent
from eif_exec.executor.cell import Cell
from eif_exec.plan.expand import ResolvedPlan, resolve
from eif_exec.plan.loader import parse_plan
from eif_exec.program import Program
from perception.camera import CameraConfig
from sim.cell import SimCell
from sim.config import SimConfig
from sim.physics import PhysicsConfig
from sim.populate import world_from_plan
from sim.world import World

TIME_SCALE = 50.0
E = TypeVar("E")

TWO = """
version: 1
name: two
board: {studs: [16, 16], pose: {x_mm: 300.0}}
stock: {studs: [16, 16], pose: {y_mm: -200.0}}
bricks:
  - {id: base, type: 2x4, at: [4, 4, 1]}
  - {id: top, type: 2x4, at: [3, 5, 2], rot: 90}
"""


@dataclass
class Rig:
    sim: SimCell
    cell: Cell
    world: World
    program: Program
    plan: ResolvedPlan
    bus: EventBus
    events: list[Event] = field(default_factory=list)

    def of(self, kind: type[E]) -> list[E]:
        return [e for e in self.events if isinstance(e, kind)]


@contextmanager
def rig(
    text: str = TWO,
    *,
    error_mm: float = 0.0,
    seed: int = 0,
    physics: PhysicsConfig | None = None,
    listener: Callable[[Event | FrameEvent], None] | None = None,
    time_scale: float = TIME_SCALE,
    camera: CameraConfig | None = None,
) -> Iterator[Rig]:
    """``camera``: the simulated camera (default: the shipped one), which the program is
    compiled for (``CameraConfig.peek_view``)."""
    rp = resolve(parse_plan(textwrap.dedent(text), "plan.yaml"))
    world = world_from_plan(rp, calibration_error_mm=error_mm, seed=seed, physics=physics)
    camera = camera or CameraConfig()
    program = compile_plan(rp, view=camera.peek_view())
    bus = EventBus()
    with (
        SimCell(SimConfig(time_scale=time_scale, camera=camera), world) as sim,
        build_cell(sim.cell_config()) as cell,
    ):
        cell.tool.set_led(True)
        r = Rig(sim, cell, world, program, rp, bus)
        bus.subscribe(lambda e: r.events.append(e) if not isinstance(e, FrameEvent) else None)
        if listener is not None:
            bus.subscribe(listener)
        yield r


def misplaced_bricks(plan: ResolvedPlan, world: World) -> list[str]:
    """Bricks not where ``plan`` puts them (seated, level) in the true ``world``."""
    wrong = []
    for b in plan.bricks:
        wb = world.brick(b.id)
        cells = sorted(b.type.footprint(b.x, b.y, b.rot))
        ok = (
            wb.plate == "board" and wb.seated and not wb.loose and wb.layer == b.layer
            and sorted(wb.cells()) == cells
        )  # fmt: skip
        if not ok:
            wrong.append(b.id)
    return wrong
