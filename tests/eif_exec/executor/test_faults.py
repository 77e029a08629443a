"""Faults mid-job over real sockets: a tool that goes silent or answers garbage mid-press,
and a controller that freezes. The press must end near its force limit with the arm lifted
clear, and nothing may move after the job has ended."""

from __future__ import annotations

import asyncio
import math
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from drivers.asyncloop import LoopThread
from drivers.errors import DeviceFault
from drivers.tool.config import ModbusToolConfig
from drivers.ur.script import StopReason
from drivers.ur.states import RuntimeState
from eif_exec.cell.config import dump_cell_config
from eif_exec.cell.devices import build_cell
from eif_exec.compiler import compile_plan
from eif_exec.core.geometry import Pose
from eif_exec.events import Event, FrameEvent, JobStateChanged, StepStarted
from eif_exec.executor.config import MotionConfig
from eif_exec.executor.motion import Motion
from eif_exec.executor.runner import Job, JobResult, safe_height_mm
from eif_exec.plan.expand import resolve
from eif_exec.plan.loader import parse_plan
from sim.cell import SimCell
from sim.config import SimConfig
from sim.populate import world_from_plan
from sim.ur.controller import STEP_S, watchdog_cycles
from sim.world import World
from tests.conftest import REPO
from tests.eif_exec.executor.conftest import TWO, Rig, rig
from tests.eif_exec.executor.press_child import MODES, SAYS
from tests.tcpproxy import TcpProxy

PRESS_FORCE_N = 15.0  # MotionConfig's default
CHILD = "tests.eif_exec.executor.press_child"
FREEZE_S = 12.0
"""The controller freeze: longer than the arm's 2 s timeouts, the stop after the error and the
one reconnect of the retry together, so the job ends while the controller is frozen (a
shorter stall is survived: the step is retried once after a reconnect)."""


def record_peak_force(world: World) -> list[float]:
    """The highest contact force the world has seen since now, updated on every TCP move."""
    peak = [0.0]
    set_tcp = world.set_tcp

    def recording(pose: Pose) -> None:
        set_tcp(pose)
        peak[0] = max(peak[0], world.force_n())

    setattr(world, "set_tcp", recording)  # noqa: B010  (an instance's method, on purpose)
    return peak


class ToolProxy(TcpProxy):
    """A TCP proxy to the simulated tool's Modbus server that, once the tool touches
    something (the world's force above zero), stops answering (``silent``) or answers every
    request with bytes that are not Modbus (``garbage``)."""

    def __init__(self, world: World, upstream_port: int, mode: str) -> None:
        super().__init__(upstream_port)
        self.world, self.mode = world, mode
        self.tripped = False

    def upstream(
        self, data: bytes, client: asyncio.StreamWriter, server: asyncio.StreamWriter
    ) -> None:
        if self.world.force_n() > 0.0:
            self.tripped = True
        if not self.tripped:
            server.write(data)
        elif self.mode == "garbage":
            client.write(b"\xff\xfe\x00\x07garbage")

    def downstream(self, data: bytes, client: asyncio.StreamWriter) -> None:
        if not self.tripped:
            client.write(data)


@contextmanager
def proxied_tool(r: Rig, mode: str) -> Iterator[ToolProxy]:
    """``r.cell``'s tool reconnected through a ``ToolProxy``."""
    with LoopThread("tool-proxy") as loop:
        proxy = ToolProxy(r.world, r.sim.ports["modbus"], mode)
        port = loop.run(proxy.start())
        tool_config = r.sim.cell_config().tool
        assert isinstance(tool_config, ModbusToolConfig)
        r.cell.tool.disconnect()
        proxied = build_cell(
            r.sim.cell_config().model_copy(
                update={"tool": tool_config.model_copy(update={"port": port})}
            )
        )
        tool = proxied.tool
        tool.connect()
        original, r.cell.tool = r.cell.tool, tool
        try:
            yield proxy
        finally:
            r.cell.tool = original
            tool.disconnect()
            loop.run(proxy.stop())


@pytest.mark.parametrize("mode", ["silent", "garbage"])
def test_a_tool_failing_mid_press_leaves_the_arm_stopped_and_lifted(mode: str) -> None:
    """The controller stops the press at its force (today's client-only check let it reach
    104 N); the tool's error then stops the job with the arm lifted clear, not pressing."""
    with rig() as r, proxied_tool(r, mode) as proxy:
        peak = record_peak_force(r.world)
        result = Job("j", r.program, r.cell, r.bus).run()
        assert proxy.tripped
        assert result.state in ("failed", "interrupted")  # a lost device ends the run
        assert peak[0] < 1.5 * PRESS_FORCE_N, f"pressed to {peak[0]:.1f} N"
        assert peak[0] >= PRESS_FORCE_N  # the controller's own limit stopped it
        assert r.world.force_n() == pytest.approx(0.0, abs=1e-9)  # not left pressing
        assert r.world.tcp().z_mm >= safe_height_mm(r.program, 25.0) - 0.01  # lifted clear


def test_nothing_moves_after_a_job_ended_in_a_controller_freeze() -> None:
    """The controller freezes as the second pick's first move is sent (the first pick
    passed the pre-job checks and ran; the driver has just seen the controller's state
    fresh): the move goes into its queue, the job fails and ends; when the controller
    thaws, that move (and no lift) must not run."""
    freeze: list[Callable[[], None]] = []
    picks: list[str] = []

    def on_event(e: Event | FrameEvent) -> None:
        if isinstance(e, StepStarted) and e.step_kind == "pick":
            picks.append(e.step_id)

    with rig(listener=on_event) as r:
        freeze.append(lambda: r.sim.ur.freeze(FREEZE_S))
        arm = r.cell.arm
        past = arm._past_safeguard  # type: ignore[attr-defined]

        def checked_then_frozen(timeout_s: float | None) -> object:
            state = past(timeout_s)
            if len(picks) == 2 and freeze:
                freeze.pop()()  # between the driver's last look and its send
            return state

        setattr(arm, "_past_safeguard", checked_then_frozen)  # noqa: B010
        controller = r.sim.ur.controller
        accept, queued = controller.accept_program, list[str]()

        def accepting(text: str) -> tuple[int, int, str] | None:
            if not freeze:  # after the freeze began: what waited in the socket
                queued.append(text.partition("(")[0])
            return accept(text)

        setattr(controller, "accept_program", accepting)  # noqa: B010  (an instance's method)
        result = Job("j", r.program, r.cell, r.bus).run()
        assert result.state in ("failed", "interrupted")  # a lost device ends the run
        assert r.sim.ur.frozen, "the job should end while the controller is frozen"
        assert r.of(JobStateChanged)[-1].state == result.state
        tcp = r.world.tcp()
        while r.sim.ur.frozen:
            time.sleep(0.05)
        # what queued (the pick's move, maybe a dashboard stop: in either order) is taken up
        # after the thaw; the move's guard refuses it at once (the driver revoked it) or
        # after the watchdog period, counted in control cycles (2 s of wall time on an idle
        # machine, longer on a starved one: the deadline only keeps a hang from running on)
        deadline = time.monotonic() + 120.0
        while not (queued and r.sim.ur.runtime_state == RuntimeState.STOPPED):
            assert time.monotonic() < deadline, "the queued move was never taken up"
            time.sleep(0.01)
        time.sleep(0.5)
        assert r.sim.ur.runtime_state == RuntimeState.STOPPED, queued
        assert r.world.tcp() == tcp, "the arm moved after the job had ended"
        reason = r.sim.ur.controller.int_registers[r.sim.cell_config().arm.result_register]
        # 0: the dashboard's stop came first and ended it before its guard ran
        assert reason in (0, StopReason.WATCHDOG, StopReason.REVOKED), reason


def test_an_executor_killed_mid_press_stops_pressing_within_the_watchdog_period(
    tmp_path: Path,
) -> None:
    """An executor process presses a brick on a simulated cell in this process and is
    killed (SIGKILL) once the tool touches it. The controller's press program sees the
    watchdog go stale, stops within the watchdog period (in control cycles of simulated
    time) and lifts off: the force drops to zero (today the move went on to 104 N)."""
    text = textwrap.dedent(TWO)
    rp = resolve(parse_plan(text, "plan.yaml"))
    world = world_from_plan(rp, seed=0)
    with SimCell(SimConfig(time_scale=1.0), world) as sim:
        config = sim.cell_config()
        dump_cell_config(config, tmp_path / "cell.yaml")
        watchdog_s = config.arm.watchdog_s
        child = subprocess.Popen(
            [sys.executable, "-m", CHILD, str(tmp_path / "cell.yaml")],
            cwd=REPO,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert child.stdout is not None
            assert child.stdout.readline().strip() == "pressing"
            deadline = time.monotonic() + 60.0
            while world.force_n() <= 0.0:  # until the tool touches the brick
                assert child.poll() is None
                assert time.monotonic() < deadline
                time.sleep(0.001)
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=10.0)
            while world.force_n() > 0.0:
                assert time.monotonic() < deadline, "still pressing after the executor died"
                time.sleep(0.01)
            while sim.ur.presses[-1].ended_at is None:
                assert time.monotonic() < deadline, "the press program did not end"
                time.sleep(0.01)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
            if child.stdout is not None:
                child.stdout.close()
        press = sim.ur.presses[-1]
        assert press.reason == StopReason.WATCHDOG
        assert press.stopped_cycle is not None
        quiet = press.stopped_cycle - press.last_feed_cycle  # control cycles of 2 ms
        assert quiet == watchdog_cycles(watchdog_s), f"stopped {quiet} cycles after the last feed"
        assert press.backed_off
        assert press.max_force_n < 100.0  # the watchdog, not the press's force, stopped it


def _tilt_deg(p: Pose) -> float:
    """The tool axis's angle from straight down."""
    c = math.cos(math.radians(p.roll_deg)) * math.cos(math.radians(p.pitch_deg))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["SIGKILL", "SIGSTOP"])
@pytest.mark.parametrize("mode", ["travel", "twist", "path"])
def test_an_executor_killed_or_stopped_mid_move_stops_the_tcp_within_the_watchdog_period(
    tmp_path: Path, mode: str, sig: signal.Signals
) -> None:
    """An executor process travels (or twists a pressed brick) on a simulated cell in this
    process and is killed (SIGKILL) or stopped (SIGSTOP) once the TCP moves. The move's
    watch sees the watchdog go stale: it stops within the watchdog period (control cycles of
    simulated time) and comes to rest within the deceleration (``stopl`` at the move's
    acceleration), short of the target; the TCP then stays where it came to rest. Before
    issue 27 the move went on to its target. ``path``: killed on the first blend of a
    blended travel (off the lift's line, not yet on the travel's)."""
    rp = resolve(parse_plan(textwrap.dedent(TWO), "plan.yaml"))
    top = safe_height_mm(compile_plan(rp), MODES[mode].clearance_mm)  # the child's
    world = world_from_plan(rp, seed=0)
    with SimCell(SimConfig(time_scale=1.0), world) as sim:
        config = sim.cell_config()
        dump_cell_config(config, tmp_path / "cell.yaml")
        watchdog_s = config.arm.watchdog_s
        child = subprocess.Popen(
            [sys.executable, "-m", CHILD, str(tmp_path / "cell.yaml"), mode],
            cwd=REPO,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert child.stdout is not None
            assert child.stdout.readline().strip() == SAYS[mode]
            start = world.tcp()
            deadline = time.monotonic() + 60.0

            def moved() -> bool:
                here = world.tcp()
                if mode == "travel":
                    return abs(here.y_mm - start.y_mm) > 5.0
                if mode == "path":  # on the arc: along y, still under the travel height
                    return here.y_mm - start.y_mm > 0.5 and here.z_mm < top - 0.5
                return abs(_tilt_deg(here) - _tilt_deg(start)) > 1.0

            while not moved():  # until the TCP is under way
                assert child.poll() is None
                assert time.monotonic() < deadline, "the move did not start"
                time.sleep(0.001)
            child.send_signal(sig)
            while sim.ur.runtime_state != RuntimeState.STOPPED:
                assert time.monotonic() < deadline, "still moving after the executor stopped"
                time.sleep(0.01)
            rest = world.tcp()
            time.sleep(0.3)
            assert world.tcp() == rest, "the TCP moved on"
        finally:
            if child.poll() is None:
                child.kill()  # a stopped process too
                child.wait()
            if child.stdout is not None:
                child.stdout.close()
        move = sim.ur.moves[-1]
        assert move.reason == StopReason.WATCHDOG
        assert move.stopped_cycle is not None
        quiet = move.stopped_cycle - move.last_feed_cycle
        assert quiet == watchdog_cycles(watchdog_s), f"stopped {quiet} cycles after the last feed"
        assert move.stopped_at_m is not None
        assert move.rest_at_m is not None
        accel = MODES[mode].accel_mm_s2 / 1000.0  # the child's moves'
        # the stopl: at rest within v^2 / 2a of where the watch stopped it (a distance, not
        # the cycles' clock, which jumps when this machine stalls the simulator)
        coast_m = math.dist(move.stopped_at_m, move.rest_at_m)
        assert coast_m <= move.speed_m_s**2 / (2 * accel) * 1.05 + 1e-5, f"coasted {coast_m} m"
        stopping_s = (move.cycles - move.stopped_cycle) * STEP_S  # the cycles it ran
        assert stopping_s <= move.speed_m_s / accel + 0.01, f"stopping for {stopping_s} s"
        if mode in ("travel", "path"):
            assert rest.y_mm < start.y_mm + 300.0 - 100.0, f"went on to y {rest.y_mm:.1f}"
        else:
            assert _tilt_deg(rest) < MotionConfig().twist_deg - 1.0, "tilted on to the end"


def lifted(r: Rig) -> bool:
    """Whether the controller lifted off on a stale watchdog: the press's own hold (the
    press stopped at its force first) or the watching stop the driver sent in its place
    (the tool's load cell read the force first)."""
    press = r.sim.ur.presses[-1] if r.sim.ur.presses else None
    hold = r.sim.ur.holds[-1] if r.sim.ur.holds else None
    return bool(
        (press is not None and press.backed_off and press.reason == StopReason.WATCHDOG)
        or (hold is not None and hold.lifted and hold.reason == StopReason.WATCHDOG)
    )


def test_a_hung_step_loop_stops_the_arm(monkeypatch: pytest.MonkeyPatch) -> None:
    """The step loop hangs right after a press (a call that never returns, as a stuck
    perception call would), in a process that lives on with its RTDE reader thread: no
    heartbeat for the driver's liveness window, so the driver holds the watchdog, and the
    watching hold after the press sees it stale and lifts off the brick."""
    release = threading.Event()

    def hung_twist(self: Motion, *_: object, **__: object) -> None:
        assert release.wait(120.0)
        raise DeviceFault("arm", "the hung step was released")

    monkeypatch.setattr(Motion, "twist", hung_twist)
    with rig() as r:
        results: list[JobResult] = []
        job = threading.Thread(
            target=lambda: results.append(Job("j", r.program, r.cell, r.bus).run())
        )
        job.start()
        try:
            deadline = time.monotonic() + 120.0  # only keeps a hang from running on
            while not lifted(r):
                assert time.monotonic() < deadline, "the hung executor's press was not lifted"
                assert job.is_alive()
                time.sleep(0.01)
            assert job.is_alive(), "the step loop hangs on"
            received = r.cell.arm.packages_received  # type: ignore[attr-defined]
            while r.cell.arm.packages_received <= received + 10:  # type: ignore[attr-defined]
                assert time.monotonic() < deadline, "the reader thread stopped"
                time.sleep(0.01)
        finally:
            release.set()
            job.join(120.0)
        assert r.world.force_n() == pytest.approx(0.0, abs=1e-9)  # lifted off the brick
        assert r.cell.arm.watchdog_held > 0  # type: ignore[attr-defined]
        assert results
        assert results[0].state == "interrupted"
