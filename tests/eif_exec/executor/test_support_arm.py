"""The support arm on the simulated cell: a second simulated UR (its own ports) whose pusher
holds from below while the tool presses a brick that would otherwise pull the studs out.
The program is compiled for a cell with a support arm (``compile_plan(support_arm=True)``:
the place step's ``hold``); ``test_overhang_press.py`` is the same press unheld (it breaks)."""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import pytest

from eif_exec.cell.devices import build_cell
from eif_exec.compiler import compile_plan
from eif_exec.core.errors import PlanError
from eif_exec.core.geometry import Pose
from eif_exec.events import DeviceFaulted, Event, EventBus, FrameEvent
from eif_exec.executor.cell import Cell
from eif_exec.executor.runner import Job
from eif_exec.executor.support import route
from eif_exec.plan.expand import ResolvedPlan, resolve
from eif_exec.plan.loader import parse_plan
from eif_exec.program import Program
from sim.cell import SimCell
from sim.config import SimConfig, SimSupportArm
from sim.populate import world_from_plan
from sim.support_arm import SupportPusher
from sim.world import World
from tests.eif_exec.executor.conftest import TIME_SCALE, misplaced_bricks
from tests.eif_exec.executor.test_overhang_press import OVERHANG


@dataclass
class Sample:
    """The world as the main arm's controller moved it: the tool's load, the pusher's hold."""

    force_n: float
    held: bool
    brick: str | None
    """The brick the tool holds, or last held (the press goes on after the release)."""
    on_board: bool
    """The tool over the board (not the stock, where it presses to pick)."""
    z_mm: float
    """The tool's height (robot frame)."""


@dataclass
class HeldRig:
    sim: SimCell
    cell: Cell
    world: World
    pusher: SupportPusher
    program: Program
    plan: ResolvedPlan
    bus: EventBus
    samples: list[Sample] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)


@contextmanager
def held_rig(
    text: str = OVERHANG,
    *,
    on_sample: Callable[[HeldRig, Sample], None] | None = None,
    time_scale: float = TIME_SCALE,
) -> Iterator[HeldRig]:
    rp = resolve(parse_plan(textwrap.dedent(text), "plan.yaml"))
    world = world_from_plan(rp, seed=3)
    program = compile_plan(rp, support_arm=True)
    config = SimConfig(time_scale=time_scale, support_arm=SimSupportArm(enabled=True))
    with SimCell(config, world) as sim, build_cell(sim.cell_config()) as cell:
        assert sim.pusher is not None
        cell.tool.set_led(True)
        r = HeldRig(sim, cell, world, sim.pusher, program, rp, EventBus())
        r.bus.subscribe(lambda e: None if isinstance(e, FrameEvent) else r.events.append(e))
        move = world.set_tcp

        def watched(pose: Pose) -> None:  # every motion tick of the main arm
            move(pose)
            last = r.samples[-1].brick if r.samples else None
            held = world.held.brick.id if world.held is not None else last
            x, y, _, _ = world.plates["board"].to_local(pose)
            on_board = world.plates["board"].contains(x, y)
            sample = Sample(world.force_n(), world.support is not None, held, on_board, pose.z_mm)
            r.samples.append(sample)
            if on_sample is not None:
                on_sample(r, sample)

        world.set_tcp = watched  # type: ignore[method-assign]
        yield r


def test_the_support_arm_holds_the_press_that_needs_it_and_nothing_breaks() -> None:
    with held_rig() as r:
        held = [s for s in r.program.steps if s.hold is not None]
        assert [s.id for s in held] == ["top/place"]  # the press on mid's overhang
        park = r.pusher.tcp()
        result = Job("j", r.program, r.cell, r.bus).run()
        assert result.state == "completed", result
        assert not [e for e in r.world.events if e.kind == "joint_broken"]
        assert misplaced_bricks(r.plan, r.world) == []
        # top was pressed held, and only top: base and mid were pressed with no hold
        pressed = [s for s in r.samples if s.on_board and s.force_n > 10.0]
        pressed_held = {s.brick for s in pressed if s.held}
        pressed_free = {s.brick for s in pressed if not s.held}
        assert pressed_held == {"top"}
        assert "top" not in pressed_free
        assert {"base", "mid"} <= pressed_free
        # released after the press: back at its park, holding nothing, pushing nothing
        assert r.world.support is None
        here, park_at = r.pusher.tcp(), (park.x_mm, park.y_mm, park.z_mm)
        assert math.dist((here.x_mm, here.y_mm, here.z_mm), park_at) < 0.01
        assert r.pusher.force_n() == 0.0


def test_a_support_arm_fault_mid_hold_stops_both_arms_and_presses_nothing() -> None:
    faulted: list[int] = []

    def fault(r: HeldRig, s: Sample) -> None:
        # the first motion of the main arm while the pusher holds: top's press, starting
        if s.held and s.on_board and not faulted:
            faulted.append(len(r.samples))
            assert r.sim.support is not None
            r.sim.support.controller.protective_stop()

    # a slower simulated clock: the press goes on for the driver's few ms of latency only
    with held_rig(on_sample=fault, time_scale=5.0) as r:
        result = Job("j", r.program, r.cell, r.bus).run()
        assert faulted
        assert result.state == "interrupted", result
        assert result.error is not None
        assert "support_arm" in result.error
        assert [e.device for e in r.events if isinstance(e, DeviceFaulted)] == ["support_arm"]
        assert result.cursor == next(s.index for s in r.program.steps if s.id == "top/place")
        # the press stopped at the fault, before it loaded the overhang, and the tool was
        # lifted clear: nothing presses
        assert max(s.force_n for s in r.samples[faulted[0] :]) < 5.0
        assert r.world.force_n() == 0.0
        assert r.world.tcp().z_mm > r.samples[faulted[0]].z_mm
        assert not r.cell.arm.is_moving()
        # the support arm stays where its protective stop left it, pushing nothing
        assert r.cell.support is not None
        assert not r.cell.support.arm.is_moving()
        assert r.pusher.force_n() == 0.0
        assert not [e for e in r.world.events if e.kind == "joint_broken"]


def test_a_plan_that_needs_a_hold_without_a_support_arm_is_rejected_before_motion() -> None:
    rp = resolve(parse_plan(textwrap.dedent(OVERHANG), "plan.yaml"))
    with pytest.raises(PlanError) as exc:
        compile_plan(rp, support_arm=False)
    (issue,) = exc.value.issues
    assert "brick top" in str(issue)
    assert "support_arm" in str(issue)
    assert "needs support" in str(issue)


def test_a_held_program_on_a_cell_without_a_support_arm_fails_before_any_motion() -> None:
    rp = resolve(parse_plan(textwrap.dedent(OVERHANG), "plan.yaml"))
    program = compile_plan(rp, support_arm=True)  # compiled for another cell
    world = world_from_plan(rp, seed=3)
    with (
        SimCell(SimConfig(time_scale=TIME_SCALE), world) as sim,
        build_cell(sim.cell_config()) as cell,
    ):
        assert cell.support is None
        start = world.tcp()
        result = Job("j", program, cell, EventBus()).run()
        assert result.state == "failed"
        assert result.cursor == 0
        assert result.error is not None
        assert "top" in result.error
        assert "support_arm" in result.error
        assert world.tcp() == start  # nothing moved


def test_the_pusher_goes_around_the_board_never_over_it() -> None:
    size = (128.0, 128.0)
    # from beyond the +y edge to an entry beyond the -x edge: by the corner between them
    assert route((64.0, 188.0), (-20.0, 40.0), size, 20.0) == [(-20.0, 148.0)]
    # to the far side: by the two corners of the shorter way round
    assert route((64.0, 188.0), (64.0, -20.0), size, 20.0) in (
        [(-20.0, 148.0), (-20.0, -20.0)],
        [(148.0, 148.0), (148.0, -20.0)],
    )
    assert route((64.0, 188.0), (100.0, 150.0), size, 20.0) == []  # on the same side
    assert route((64.0, 64.0), (-20.0, 40.0), size, 20.0) is None  # a park over the board


def test_the_compiler_gives_each_hold_a_free_way_in() -> None:
    rp = resolve(parse_plan(textwrap.dedent(OVERHANG), "plan.yaml"))
    (place,) = [s for s in compile_plan(rp, support_arm=True).steps if s.hold is not None]
    assert place.hold is not None
    assert place.hold_entry is not None
    # under mid's stud (4, 8): in along its row from beyond the board's -x edge, on layer 1
    # (nothing there but base, at x 4, y 4..7)
    assert (place.hold.x_mm, place.hold.y_mm) == (36.0, 68.0)
    assert (place.hold_entry.x_mm, place.hold_entry.y_mm) == (-20.0, 68.0)
    assert place.hold_entry.z_mm == place.hold.z_mm
    # a wall of bricks on layer 1 across every way in: rejected, naming the brick and why
    wall = "".join(
        f"  - {{id: w{i}, type: 1x1, at: [{x}, {y}, 1]}}\n"
        for i, (x, y) in enumerate([(3, 8), (5, 8), (4, 10)])
    )
    walled = OVERHANG.replace("  - {id: mid", wall + "  - {id: mid")
    with pytest.raises(PlanError, match=r"brick top.*no way along the board's rows"):
        compile_plan(resolve(parse_plan(textwrap.dedent(walled), "plan.yaml")), support_arm=True)
