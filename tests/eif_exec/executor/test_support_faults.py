"""The support arm's controller failing mid-hold, and the executor dying mid-hold, over real
sockets on the simulated cell (two simulated URs: the main arm's and the support arm's).

* frozen (``UrServer.freeze``: what a SIGSTOPped controller does: no state out, nothing
  read, its clock still) or its link cut (a proxy on its RTDE port that drops every byte
  both ways once tripped): the press's guard sees no state for ``silence_s`` and stops the
  press before it loads the overhang, the job halts and lifts the tool clear, and the pusher
  pushes nothing; its own controller then lowers it off the brick (``Arm.stand``: its
  watching hold, once its watchdog lapsed and ``retract_after_s`` more), the tool already
  off.
* the executor SIGKILLed mid-press (a child process, the controllers here): the tool's press
  program lifts off on the lapsed watchdog, the pusher's hold lowers it after, neither arm
  moves on, nothing presses and nothing breaks, with no client left to do any of it.

Without the guard's silence check the press goes on to its force on a hold it cannot see;
without the pusher's watching hold it stays under the brick after its client is gone.
"""

from __future__ import annotations

import asyncio
import math
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from drivers.asyncloop import LoopThread
from drivers.ur.script import StopReason
from drivers.ur.states import RuntimeState
from eif_exec.cell.config import CellConfig, dump_cell_config
from eif_exec.cell.devices import build_cell
from eif_exec.compiler import compile_plan
from eif_exec.core.geometry import Pose
from eif_exec.events import DeviceFaulted, Event, EventBus, FrameEvent
from eif_exec.executor.config import ExecutorConfig, MotionConfig
from eif_exec.executor.runner import Job
from eif_exec.plan.expand import resolve
from eif_exec.plan.loader import parse_plan
from sim.cell import SimCell
from sim.config import SimConfig, SimSupportArm
from sim.populate import world_from_plan
from sim.support_arm import SupportPusher
from sim.world import World
from tests.conftest import REPO
from tests.eif_exec.executor.conftest import misplaced_bricks
from tests.eif_exec.executor.test_overhang_press import OVERHANG
from tests.tcpproxy import TcpProxy

POSTED = OVERHANG.replace(
    "  - {id: base", "  - {id: post, type: 1x1, at: [5, 11, 1]}\n  - {id: base"
)
"""``OVERHANG`` (top's press held under mid's stud (4, 8), the pusher in along row 8 from
the board's -x edge) and a post on the plate between that hold and the pusher's park (beyond
the +y edge): a pusher left under the hold cannot go straight back to its park."""
SCALE = 5.0
"""Simulated seconds per wall second: the slow press below lasts 2 wall seconds."""
SLOW = ExecutorConfig(motion=MotionConfig(press_speed_mm_s=0.3))
"""The press 3 mm down to the knobs at 0.3 mm/s (2 wall seconds): the fault lands in it."""
SILENCE_S = 0.4
"""The guard's silence (wall seconds) in these tests, well inside that press."""
FREEZE_S = 600.0
"""The support arm's controller frozen until the test thaws it, once the job has ended (the
guard's 0.4 s, the lift, and its retract's wait of the driver's 2 s for a state that does not
come: about 3 s unloaded; a freeze of 10 s ran out first on a loaded machine)."""
CHILD = "tests.eif_exec.executor.held_child"
pytestmark = pytest.mark.timeout(600)
"""Two simulated arms and a held job (two, for the silent link): past the suite's 120 s at
load 20-28 (both cases ran out, in the job and in its resumption), and the deadlines inside
run to 120 s on their own."""


@dataclass
class Trace:
    """What the two controllers did to the world: the tool's load at each of the main
    arm's moves after the fault, and the first pusher position off the brick."""

    world: World
    pusher: SupportPusher
    fault_at: int | None = None
    """The index in ``loads`` of the fault (the first main-arm move of the held press)."""
    loads: list[float] = field(default_factory=list)
    z_mm: list[float] = field(default_factory=list)
    off_at_load_n: float | None = None
    """The tool's load when the pusher first left the brick after the fault."""
    held_since_fault: bool = True


def trace(world: World, pusher: SupportPusher) -> Trace:
    t = Trace(world, pusher)
    move_tool, move_pusher = world.set_tcp, pusher.set_tcp

    def tool(pose: Pose) -> None:
        move_tool(pose)
        t.loads.append(world.force_n())
        t.z_mm.append(pose.z_mm)

    def push(pose: Pose) -> None:
        move_pusher(pose)
        if t.fault_at is not None and world.support is None and t.held_since_fault:
            t.held_since_fault = False
            t.off_at_load_n = world.force_n()

    setattr(world, "set_tcp", tool)  # noqa: B010  (an instance's method, on purpose)
    setattr(pusher, "set_tcp", push)  # noqa: B010
    return t


class LinkProxy(TcpProxy):
    """A TCP proxy in front of one port that, once ``cut``, drops every byte both ways and
    keeps the connections open: a link gone silent."""

    def __init__(self, upstream_port: int) -> None:
        super().__init__(upstream_port)
        self.cut = False

    def upstream(
        self, data: bytes, client: asyncio.StreamWriter, server: asyncio.StreamWriter
    ) -> None:
        if not self.cut:
            server.write(data)

    def downstream(self, data: bytes, client: asyncio.StreamWriter) -> None:
        if not self.cut:
            client.write(data)


def held_config(sim: SimCell, rtde_port: int | None = None) -> CellConfig:
    """The simulated cell's config with the guard's ``SILENCE_S`` (and the support arm's
    RTDE through ``rtde_port``)."""
    config = sim.cell_config()
    assert config.support_arm is not None
    arm = config.support_arm.arm
    if rtde_port is not None:
        arm = arm.model_copy(update={"rtde_port": rtde_port})
    support = config.support_arm.model_copy(update={"silence_s": SILENCE_S, "arm": arm})
    return config.model_copy(update={"support_arm": support})


def wait_until(what: str, done: Callable[[], object], limit_s: float = 60.0) -> None:
    """Until ``done()`` (the limit only keeps a hang from running on)."""
    deadline = time.monotonic() + limit_s
    while not done():
        assert time.monotonic() < deadline, what
        time.sleep(0.01)


@contextmanager
def held_sim(text: str = OVERHANG) -> Iterator[tuple[SimCell, World, SupportPusher]]:
    rp = resolve(parse_plan(textwrap.dedent(text), "plan.yaml"))
    world = world_from_plan(rp, seed=3)
    config = SimConfig(time_scale=SCALE, support_arm=SimSupportArm(enabled=True))
    with SimCell(config, world) as sim:
        assert sim.pusher is not None
        yield sim, world, sim.pusher


@pytest.mark.parametrize("fault", ["frozen", "silent"])
def test_a_support_arm_gone_silent_mid_hold_stops_the_press_then_its_watch_lowers_it(
    fault: str,
) -> None:
    rp = resolve(parse_plan(textwrap.dedent(POSTED), "plan.yaml"))
    program = compile_plan(rp, support_arm=True)
    with held_sim(POSTED) as (sim, world, pusher), LoopThread("support-link") as loop:
        assert sim.support is not None
        support = sim.support
        proxy = LinkProxy(sim.ports["support_rtde"])
        port = loop.run(proxy.start())
        try:
            t = trace(world, pusher)
            tool = world.set_tcp

            def faulting(pose: Pose) -> None:
                tool(pose)
                if t.fault_at is None and world.support is not None:  # the held press begins
                    t.fault_at = len(t.loads) - 1
                    if fault == "frozen":
                        support.freeze(FREEZE_S)
                    else:
                        proxy.cut = True

            setattr(world, "set_tcp", faulting)  # noqa: B010
            events: list[Event] = []
            bus = EventBus()
            bus.subscribe(lambda e: None if isinstance(e, FrameEvent) else events.append(e))
            with build_cell(held_config(sim, port)) as cell:
                cell.tool.set_led(True)  # the camera's light, as a job's start leaves it
                result = Job("j", program, cell, bus, SLOW).run()
                assert t.fault_at is not None, result
                # the press stopped before it loaded the overhang, the tool was lifted clear:
                # nothing presses, the main arm is still
                after = t.loads[t.fault_at :]
                assert max(after) < 5.0, f"pressed to {max(after):.1f} N on an unseen hold"
                assert result.state == "interrupted", result
                assert result.error is not None
                assert "support_arm" in result.error
                assert "silent" in result.error, result.error
                assert [e.device for e in events if isinstance(e, DeviceFaulted)] == ["support_arm"]
                assert world.force_n() == 0.0
                assert world.tcp().z_mm > t.z_mm[t.fault_at]
                assert not cell.arm.is_moving()
                # the pusher pushes nothing, and was not lowered under the tool
                assert pusher.force_n() == 0.0
                if fault == "frozen":
                    assert support.frozen, "the job should end while it is frozen"
                    assert world.support is not None  # a frozen controller cannot move
                    support.thaw()
                # its own watch lowers it off the brick once its watchdog lapsed: no client
                # beats it (after the freeze: its reader's feeds are held)
                deadline = time.monotonic() + 60.0  # only keeps a hang from running on
                while world.support is not None:
                    c = support.controller
                    assert time.monotonic() < deadline, (
                        f"the pusher was not lowered: its controller's log {c.log[-8:]}, holds "
                        f"{support.holds[-2:]}, mode {c.mode}, safety {c.safety}, segment "
                        f"{c.segment}"
                    )  # what ended its watch, should this fail again (it did once in CI)
                    time.sleep(0.01)
                wait_until("the pusher's hold did not end", lambda: support.holds[-1].ended_at)
                hold = support.holds[-1]
                assert hold.reason == StopReason.WATCHDOG, hold
                assert hold.lifted
                assert t.off_at_load_n == 0.0  # the tool was off when the pusher left
                wait_until(
                    "the support arm moved on",
                    lambda: support.runtime_state == RuntimeState.STOPPED,
                )
                rest = pusher.tcp()
                time.sleep(0.3)
                assert pusher.tcp() == rest
                assert pusher.force_n() == 0.0
                assert not [e for e in world.events if e.kind == "joint_broken"]
            # resumed once the support arm answers again: the pusher, under the hold and
            # not parked, goes out the way it came in before the hold starts again (not
            # straight to its park: through the post)
            support_config = sim.cell_config().support_arm
            assert support_config is not None
            park = _xyz(support_config.park)
            assert math.dist(_xyz(pusher.tcp()), park) > 1.0
            with build_cell(sim.cell_config()) as cell:
                cell.tool.set_led(True)
                again = Job("j", program, cell, bus, SLOW, start=result.cursor,
                            offsets=result.offsets).run()  # fmt: skip
            assert again.state == "completed", again
            assert not [e for e in world.events if e.kind == "joint_broken"]
            assert misplaced_bricks(rp, world) == []
            assert math.dist(_xyz(pusher.tcp()), park) < 0.01
        finally:
            support.thaw()  # should an assertion above have left it frozen
            loop.run(proxy.stop())


def _xyz(p: Pose) -> tuple[float, float, float]:
    return (p.x_mm, p.y_mm, p.z_mm)


def test_an_executor_killed_mid_hold_leaves_both_arms_stopped_off_the_brick(
    tmp_path: Path,
) -> None:
    """The executor (a child process) runs the held job on the simulated cell here and is
    SIGKILLed once the held press touches: the tool's press program lifts it off on the
    lapsed watchdog, the pusher's watching hold lowers it ``retract_after_s`` later; both
    controllers end stopped, nothing presses, nothing breaks."""
    with held_sim() as (sim, world, pusher):
        assert sim.support is not None
        ur, support = sim.ur, sim.support
        config = sim.cell_config()
        dump_cell_config(config, tmp_path / "cell.yaml")
        assert config.support_arm is not None
        t = trace(world, pusher)
        child = subprocess.Popen(
            [sys.executable, "-m", CHILD, str(tmp_path / "cell.yaml")],
            cwd=REPO,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert child.stdout is not None
            assert child.stdout.readline().strip() == "running"
            deadline = time.monotonic() + 120.0
            while not (world.support is not None and world.force_n() > 0.0):  # held, pressing
                assert child.poll() is None, "the child ended before the held press"
                assert time.monotonic() < deadline, "the held press never began"
                time.sleep(0.001)
            t.fault_at = len(t.loads) - 1
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=10.0)
            wait_until("still pressing after the executor died", lambda: world.force_n() == 0.0)
            wait_until("the pusher was not lowered", lambda: world.support is None)
            wait_until("the press did not end", lambda: ur.presses[-1].ended_at is not None)
            wait_until("the hold did not end", lambda: support.holds[-1].ended_at is not None)
            wait_until(
                "an arm moved on",
                lambda: {ur.runtime_state, support.runtime_state} == {RuntimeState.STOPPED},
            )
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
            if child.stdout is not None:
                child.stdout.close()
        press, hold = ur.presses[-1], support.holds[-1]
        assert press.reason == StopReason.WATCHDOG, press  # its controller lifted the tool
        assert press.backed_off
        assert hold.reason == StopReason.WATCHDOG, hold  # ... and lowered the pusher
        assert hold.lifted
        assert t.off_at_load_n == 0.0  # in that order: the tool off first
        assert press.max_force_n < config.executor.motion.press_force_n * 1.5
        tool, rest = world.tcp(), pusher.tcp()
        time.sleep(0.3)
        assert (world.tcp(), pusher.tcp()) == (tool, rest)  # neither moves on
        assert world.force_n() == 0.0
        assert pusher.force_n() == 0.0
        park = config.support_arm.park
        assert math.dist((rest.x_mm, rest.y_mm), (park.x_mm, park.y_mm)) > 1.0  # not parked:
        # lowered where it held, by its controller (no client was left to park it)
        assert not [e for e in world.events if e.kind == "joint_broken"]
