"""The simulated UR controller's state, shared by its three protocol servers: robot mode
(with the power-on and brake-release delays), safety status and the protective stop, the
running URScript program and the TCP motion it commands, and the registers.

Simulated time runs ``time_scale`` times faster than the wall clock (``sim_time``). Every
field is guarded by ``lock`` (an ``RLock``: the protocol servers run on one asyncio loop,
but tests and the cell call ``protective_stop`` and the state properties from their own
threads); the protocol servers read the public fields while holding it. ``step`` is the
motion tick: the server calls it every few milliseconds of wall-clock time.

The guarded forms' guard and press (``drivers.ur.script.Guard``, ``Press``) run in control
cycles of ``STEP_S`` simulated seconds (the e-Series' 500 Hz, what ``get_steptime()``
returns): each tick runs the cycles that fell due since the last, each reading the input
registers, the world's force and moving the TCP by one cycle of ``speedl``. A tick late by
more than ``MAX_CATCH_UP_WALL_S`` of wall time (the simulator's own process stalled) drops
the cycles beyond that, so a stall of the simulator is not counted against the client's
watchdog, and the motion clock stands still for them, so the TCP moves no further along its
trajectory than the cycles that watch it (a real controller moves nothing between cycles).
``freeze`` stops the controller outright: no tick, no protocol processing (the servers wait
on ``thawed``), and its clock stands still until it thaws.

The speed slider (RTDE ``speed_slider_mask``/``speed_slider_fraction``) scales motion as
a controller's does, by time: the trajectories run on a motion clock that advances
``speed_fraction`` seconds per simulated second, so a ``movel`` keeps its path and takes
``1 / fraction`` times as long, and a press descends at ``fraction`` times its speed. The
control cycles, the watchdog and the force checks stay on the controller's own clock (every
2 ms), so a slowed press still stops at its force within a cycle.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from drivers.ur import rtde
from drivers.ur.script import (
    Guard,
    Hold,
    MoveL,
    Press,
    Program,
    ScriptError,
    SetPayload,
    StopL,
    StopReason,
    WatchedMove,
    WatchedPath,
    WriteIntRegister,
    parse_program,
    pose_from_matrix,
    pose_rotation_ur,
    pose_to_ur,
    rotvec_to_matrix,
)
from drivers.ur.states import RobotMode, RuntimeState, SafetyStatus
from eif_exec.core.geometry import Pose
from sim.ur.motion import ZERO6, BlendedPath, Segment, Vec6

_log = logging.getLogger(__name__)

GZIP_MAGIC = b"\x1f\x8b"  # a PolyScope .urp is gzipped XML
POWER_ON_DELAY_S = 0.5  # simulated seconds BOOTING -> IDLE, and IDLE -> RUNNING
UNLOCK_DELAY_S = 5.0  # simulated seconds before a protective stop may be unlocked
STEP_S = 0.002  # the control cycle, simulated seconds (get_steptime() of an e-Series)
MAX_CATCH_UP_WALL_S = 0.02  # cycles further behind than this (wall clock) are dropped
FREEZE_POLL_S = 0.005  # how often a frozen controller's servers look whether it thawed


@dataclass
class PressRecord:
    """What the simulator saw of one press program (sim seconds, newtons), for tests and
    experiments: when it started, the last cycle its watchdog register changed, when and
    why it stopped descending (``reason`` None while it still presses), the highest
    tared force it read, whether it lifted, and when it ended. ``cycles`` counts its
    control cycles; ``last_feed_cycle`` and ``stopped_cycle`` are the same instants in
    cycles (the controller's own clock, which a stalled simulator does not advance)."""

    program_id: int
    started_at: float
    last_feed_at: float
    reason: StopReason | None = None
    stopped_at: float | None = None
    cycles: int = 0
    last_feed_cycle: int = 0
    stopped_cycle: int | None = None
    max_force_n: float = 0.0
    backed_off: bool = False
    ended_at: float | None = None


@dataclass
class MoveRecord:
    """What the simulator saw of one guarded move (sim seconds; cycles of the controller's
    own clock, as ``PressRecord``): when its ``movel`` started, the last cycle its watchdog
    register changed, when and why the watch stopped it (``reason`` None: it ran to its
    end, or was replaced or aborted), when it came to rest and ended."""

    program_id: int
    started_at: float
    cycles: int = 0
    last_feed_cycle: int = 0
    reason: StopReason | None = None
    stopped_at: float | None = None
    stopped_cycle: int | None = None
    still_at: float | None = None
    ended_at: float | None = None
    fed_at_m: tuple[float, float, float] | None = None  # the TCP at the last feed (m)
    stopped_at_m: tuple[float, float, float] | None = None  # ... when the watch stopped it
    rest_at_m: tuple[float, float, float] | None = None  # ... at rest after the stopl
    speed_m_s: float = 0.0  # the path speed when the watch stopped it


@dataclass
class _MoveRun:
    """A watched move in progress: ``phase`` moving or stopping (``stopl`` after the kill)."""

    move: WatchedMove | WatchedPath
    record: MoveRecord
    wd: int
    quiet: int = 0
    phase: str = "moving"
    why: int = 0


@dataclass
class HoldRecord:
    """What the simulator saw of one watching hold (``HOLD_LINES``): why it ended
    (``reason`` None: replaced or aborted), whether it moved off (``lifted``: its backoff,
    up for a tool, down for a pusher's ``UrArm.stand``)."""

    program_id: int
    started_at: float
    reason: StopReason | None = None
    lifted: bool = False
    ended_at: float | None = None


@dataclass
class _HoldRun:
    hold: Hold
    record: HoldRecord
    wd: int
    quiet: int = 0
    fresh: bool = False  # the watchdog changed since it started: its epoch has arrived


@dataclass
class _GuardRun:
    guard: Guard
    wd: int
    quiet: int = 0


@dataclass
class _PressRun:
    """A press in progress: ``phase`` descend, stopping, backoff or hold; ``v`` the downward
    speed (m/s); ``then_done``: write the done register after the backoff (a stop in the
    descent; a backoff from the hold ends the program)."""

    press: Press
    record: PressRecord
    wd: int
    quiet: int = 0
    phase: str = "descend"
    v: float = 0.0
    why: int = 0
    backoff: Segment | None = None
    then_done: bool = False


@dataclass
class _Running:
    program: Program
    pc: int = 0
    active: _GuardRun | _PressRun | _MoveRun | _HoldRun | None = None


def _xyz(p: np.ndarray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


class Body(Protocol):
    """What the controller moves and reads: a ``sim.world.World`` (the main arm's TCP and
    its tool's load cell) or a support arm's pusher (``sim.support_arm.SupportPusher``)."""

    def tcp(self) -> Pose: ...

    def set_tcp(self, pose: Pose) -> None: ...

    def force_n(self) -> float: ...


def watchdog_cycles(period_s: float) -> int:
    """``floor(period / get_steptime())``: the control cycles of a watchdog period."""
    return math.floor(period_s / STEP_S + 1e-9)


class Controller:
    """The controller's state and what changes it. ``robot_mode`` is the mode it starts in;
    ``force_limit_n`` is the load-cell reading (``world.force_n()``, newtons) above which a
    RUNNING, NORMAL robot protective-stops.

    Fields (read them holding ``lock``): ``mode``, ``safety``, ``runtime``; ``segment`` (the
    TCP motion in progress, or None) and ``speed`` (the TCP speed, m/s and rad/s in the base
    frame); ``int_registers`` (the output integer registers programs write) and ``inputs``
    (the input registers RTDE clients write, by variable name)."""

    def __init__(
        self,
        world: Body,
        *,
        time_scale: float = 1.0,
        force_limit_n: float = 150.0,
        robot_mode: RobotMode = RobotMode.POWER_OFF,
        clock: Callable[[], float] = time.monotonic,
        programs_dir: Path | None = None,
    ) -> None:
        if time_scale <= 0:
            raise ValueError("time_scale must be positive")
        self._clock = clock  # wall seconds (a test may step its own)
        self.world = world
        self.time_scale = time_scale
        self.force_limit_n = force_limit_n
        self.lock = threading.RLock()
        self._t0 = clock()
        self.mode = robot_mode
        self._mode_queue: list[tuple[float, RobotMode]] = []  # (sim time, mode from then)
        self.safety = SafetyStatus.NORMAL
        self._pstop_at = 0.0
        self.remote_control = True  # PolyScope's remote control (the pendant's local/remote)
        self._safeguard_paused = False  # a safeguard stop paused the running program
        self.runtime = RuntimeState.STOPPED
        self._program: _Running | None = None
        self.segment: Segment | BlendedPath | None = None
        self.speed: Vec6 = ZERO6
        self.int_registers = [0] * rtde.REGISTER_COUNT
        self.inputs: dict[str, rtde.Value] = {}
        self.digital_outputs = 0  # bits 0-7 standard, 8-15 configurable, 16-17 tool
        self.analog_outputs = [0.0, 0.0]  # standard analog outputs 0 and 1 (A or V)
        self.speed_fraction = 1.0  # the speed slider: motion runs at this fraction
        self.payload_kg = 0.0  # set_target_payload's mass (kg) and centre of gravity (m)
        self.payload_cog_m = (0.0, 0.0, 0.0)
        self._motion_t = 0.0  # the motion clock (seconds of trajectory time) ...
        self._motion_at = 0.0  # ... at this sim time
        self.programs_dir = programs_dir  # where ``load`` finds programs (None: nowhere)
        self.loaded_program: str | None = None  # the path of the last ``load``ed .urp
        self.loaded_file: Path | None = None  # ... and its file
        self.log: list[str] = []  # the controller's log (PolyScope's Log tab), in order
        self.ignored_programs = 0  # programs sent in local control (not run, not refused)
        self.ft_offset_n = 0.0  # what zero_ftsensor() subtracted
        self.presses: list[PressRecord] = []
        self.moves: list[MoveRecord] = []
        self.holds: list[HoldRecord] = []
        self._cycle_t = 0.0  # sim time of the last control cycle run
        self._max_cycles = max(1, math.ceil(MAX_CATCH_UP_WALL_S * time_scale / STEP_S))
        self._frozen_at = 0.0
        self._frozen_until: float | None = None  # wall clock (monotonic)
        self._paused_s = 0.0  # wall seconds the clock stood still, thaws folded in

    # --- the motion clock (the speed slider) -------------------------------------------

    def _advance_motion(self, now: float) -> None:
        if now > self._motion_at:
            self._motion_t += (now - self._motion_at) * self.speed_fraction
            self._motion_at = now

    def _mtime(self, t: float) -> float:
        """The motion clock at sim time ``t`` (at or before the last advance)."""
        return self._motion_t - (self._motion_at - t) * self.speed_fraction

    def _scaled(self, speed: Vec6) -> Vec6:
        f = self.speed_fraction
        if f == 1.0:
            return speed
        return (speed[0] * f, speed[1] * f, speed[2] * f, speed[3] * f, speed[4] * f, speed[5] * f)

    def sim_time(self) -> float:
        """Simulated seconds since the controller was created (standing still while it is
        frozen)."""
        with self.lock:
            now = self._frozen_at if self._frozen() else self._clock()
            return (now - self._t0 - self._paused_s) * self.time_scale

    # --- freezing ----------------------------------------------------------------------

    def freeze(self, seconds: float) -> None:
        """Stop the controller for ``seconds`` of wall time (thread-safe): no motion tick,
        no protocol processing (what clients send waits in the sockets), no RTDE output; its
        clock stands still, so it resumes where it stopped. A longer freeze extends one in
        progress."""
        if seconds <= 0:
            raise ValueError("seconds must be positive")
        with self.lock:
            now = self._clock()
            if not self._frozen():
                self._frozen_at = now
            self._frozen_until = max(self._frozen_until or now, now + seconds)

    def thaw(self) -> None:
        """End a freeze now (thread-safe; nothing if it is not frozen)."""
        with self.lock:
            if self._frozen_until is not None:
                self._frozen_until = min(self._frozen_until, self._clock())
            self._frozen()

    def _frozen(self) -> bool:
        with self.lock:
            until = self._frozen_until
            if until is not None and self._clock() >= until:
                self._paused_s += until - self._frozen_at
                self._frozen_until = None
            return self._frozen_until is not None

    @property
    def frozen(self) -> bool:
        return self._frozen()

    async def thawed(self) -> None:
        """Return once the controller is not frozen (at once if it is not)."""
        while self._frozen():
            await asyncio.sleep(FREEZE_POLL_S)

    # --- the F/T sensor ----------------------------------------------------------------

    def tcp_force_n(self) -> float:
        """``force()``: the world's contact force less the ``zero_ftsensor`` offset (N)."""
        with self.lock:
            return max(0.0, self.world.force_n() - self.ft_offset_n)

    def add_log(self, line: str) -> None:
        """A line in the controller's log (thread-safe; also logged by ``logging``)."""
        with self.lock:
            self.log.append(line)
        _log.info("controller: %s", line)

    def write_inputs(self, values: dict[str, rtde.Value]) -> None:
        """An RTDE input data package: every value is kept (registers), and the masked
        outputs act: standard (bits 0-7), configurable (8-15) and tool (16-17) digital
        outputs, the standard analog outputs, the speed slider."""
        with self.lock:
            self.inputs.update(values)
            for mask, bits, shift in (
                ("standard_digital_output_mask", "standard_digital_output", 0),
                ("configurable_digital_output_mask", "configurable_digital_output", 8),
                ("tool_digital_output_mask", "tool_digital_output", 16),
            ):
                m, v = values.get(mask), values.get(bits)
                if isinstance(m, int) and isinstance(v, int):
                    width = 0x3 if shift == 16 else 0xFF
                    m, v = (m & width) << shift, (v & width) << shift
                    self.digital_outputs = (self.digital_outputs & ~m) | (v & m)
            amask = values.get("standard_analog_output_mask")
            if isinstance(amask, int):
                for i in (0, 1):
                    value = values.get(f"standard_analog_output_{i}")
                    if amask >> i & 1 and isinstance(value, float):
                        self.analog_outputs[i] = value
            smask, fraction = values.get("speed_slider_mask"), values.get("speed_slider_fraction")
            if smask == 1 and isinstance(fraction, float):
                self._advance_motion(self.sim_time())  # the old fraction up to now
                self.speed_fraction = min(1.0, max(0.0, fraction))

    def _input_int(self, register: int) -> int:
        value = self.inputs.get(f"input_int_register_{register}", 0)
        return value if isinstance(value, int) else 0

    # --- safety ------------------------------------------------------------------------

    def protective_stop(self) -> None:
        """Raise a protective stop now (thread-safe): motion halts, the program is aborted,
        safety status PROTECTIVE_STOP until ``unlock_protective_stop``."""
        with self.lock:
            self._protective_stop_locked()

    def _protective_stop_locked(self) -> None:
        if self.safety != SafetyStatus.PROTECTIVE_STOP:
            self._pstop_at = self.sim_time()
        self.safety = SafetyStatus.PROTECTIVE_STOP
        self._abort_program_locked()

    def unlock_protective_stop(self) -> bool:
        """Back to NORMAL from a protective stop; False (nothing changes) within
        ``UNLOCK_DELAY_S`` of sim time of the stop. True when not stopped."""
        with self.lock:
            if self.safety == SafetyStatus.PROTECTIVE_STOP:
                if self.sim_time() - self._pstop_at < UNLOCK_DELAY_S:
                    return False
                self.safety = SafetyStatus.NORMAL
            return True

    # --- the pendant: control mode, safeguard and emergency stops, the slider ------------

    def set_remote_control(self, on: bool) -> None:
        """PolyScope's local/remote control switch: in local control the Dashboard refuses
        its commands that act (``dashboard.REMOTE_ONLY``) and programs sent to the primary,
        secondary and realtime ports are ignored (not run, no runtime exception)."""
        with self.lock:
            self.remote_control = on
            self.add_log(f"Control mode: {'remote' if on else 'local'}")

    def safeguard_stop(self) -> None:
        """A safeguard stop (a light curtain, a door): the TCP halts and the running program
        pauses while it lasts; programs are refused. Only from NORMAL (a protective or
        emergency stop takes precedence)."""
        with self.lock:
            if self.safety not in (SafetyStatus.NORMAL, SafetyStatus.REDUCED):
                return
            self.safety = SafetyStatus.SAFEGUARD_STOP
            self._safeguard_paused = self.pause()

    def safeguard_clear(self) -> None:
        """The safeguard clears (automatic reset): NORMAL again, and the program the stop
        paused resumes where it was."""
        with self.lock:
            if self.safety != SafetyStatus.SAFEGUARD_STOP:
                return
            self.safety = SafetyStatus.NORMAL
            if self._safeguard_paused:
                self.play()
            self._safeguard_paused = False

    def emergency_stop(self) -> None:
        """The pendant's emergency stop: the program ends, the TCP halts, the arm powers
        off (brakes on); ROBOT_EMERGENCY_STOP until ``emergency_release``, and the arm stays
        off until it is powered on and its brakes released."""
        with self.lock:
            self.safety = SafetyStatus.ROBOT_EMERGENCY_STOP
            self._safeguard_paused = False
            self.power_off()

    def emergency_release(self) -> None:
        """The emergency stop button released: NORMAL, the arm still powered off."""
        with self.lock:
            if self.safety == SafetyStatus.ROBOT_EMERGENCY_STOP:
                self.safety = SafetyStatus.NORMAL

    def set_speed_fraction(self, fraction: float) -> None:
        """The speed slider (0..1), as RTDE's ``speed_slider_fraction`` sets it."""
        with self.lock:
            self._advance_motion(self.sim_time())
            self.speed_fraction = min(1.0, max(0.0, fraction))

    def restart_safety(self) -> None:
        """``restart safety``: the safety system restarts, clearing a protective stop, and
        the arm is powered off."""
        with self.lock:
            self.safety = SafetyStatus.NORMAL
            self.power_off()

    # --- power -------------------------------------------------------------------------

    def power_on(self) -> None:
        """POWER_OFF -> BOOTING, IDLE ``POWER_ON_DELAY_S`` later; otherwise (or in an
        emergency stop) nothing."""
        with self.lock:
            if self.mode == RobotMode.POWER_OFF and not self._estopped():
                self._boot_locked(self.sim_time())

    def power_off(self) -> None:
        """POWER_OFF now, whatever was queued; the running program is aborted."""
        with self.lock:
            self.mode, self._mode_queue = RobotMode.POWER_OFF, []
            self._abort_program_locked()

    def brake_release(self) -> None:
        """RUNNING ``POWER_ON_DELAY_S`` after IDLE; from POWER_OFF it powers on first;
        nothing in an emergency stop."""
        with self.lock:
            if self._estopped():
                return
            now = self.sim_time()
            if self.mode == RobotMode.POWER_OFF:
                self._boot_locked(now)
            if self.mode in (RobotMode.BOOTING, RobotMode.IDLE):
                last = self._mode_queue[-1][0] if self._mode_queue else now
                self._mode_queue.append((last + POWER_ON_DELAY_S, RobotMode.RUNNING))

    def _estopped(self) -> bool:
        return self.safety in (
            SafetyStatus.ROBOT_EMERGENCY_STOP,
            SafetyStatus.SYSTEM_EMERGENCY_STOP,
        )

    def _boot_locked(self, now: float) -> None:
        self.mode = RobotMode.BOOTING
        self._mode_queue = [(now + POWER_ON_DELAY_S, RobotMode.IDLE)]

    # --- programs ----------------------------------------------------------------------

    def accept_program(self, text: str) -> tuple[int, int, str] | None:
        """Run the URScript ``text`` (replacing the running program), or say where and why
        it is refused: ``(line, column, reason)``, 1-based."""
        with self.lock:
            if not self.remote_control:  # PolyScope ignores scripts in local control
                self.add_log("Program ignored: the robot is in local control")
                self.ignored_programs += 1
                return None
        try:
            program = parse_program(text)
        except ScriptError as e:
            return e.line, e.column, str(e)
        with self.lock:
            if self.mode != RobotMode.RUNNING:
                return 1, 1, f"robot is not running (mode {self.mode.name})"
            if self.safety != SafetyStatus.NORMAL:
                return 1, 1, f"robot is stopped (safety status {self.safety.name})"
            if self.segment is not None:
                self.segment.owner = None  # the old program's motion, until replaced
            old = self._program
            if old is not None and isinstance(old.active, _PressRun):
                old.active.record.ended_at = self.sim_time()  # replaced (the twist, a lift)
                self.speed = ZERO6  # its speedl ends with it (a slow press: at once)
            if old is not None and isinstance(old.active, (_MoveRun, _HoldRun)):
                old.active.record.ended_at = self.sim_time()  # replaced: its watch ends
            self._program = _Running(program)
            self.runtime = RuntimeState.PLAYING
            self._run_program_locked(self.sim_time())
        return None

    def play(self) -> bool:
        """Resume a paused program; False if none is paused."""
        with self.lock:
            if self._program is None or self.runtime != RuntimeState.PAUSED:
                return False
            self.runtime = RuntimeState.PLAYING
            return True

    def play_loaded(self) -> str | None:
        """``play``: resume a paused program, else run the ``load``ed program from its
        start: None once it plays, else why not (a line in the controller's log too, for a
        loaded program that cannot run). The simulator runs a program file that is
        URScript of its subset; a PolyScope program (gzipped XML) it cannot interpret."""
        with self.lock:
            file, name = self.loaded_file, self.loaded_program
            if self.runtime == RuntimeState.PAUSED and self.play():
                return None  # resumed
            if file is None or name is None:
                return "no program loaded"
            if self.runtime != RuntimeState.STOPPED:
                return f"the program is {self.runtime.name}"
            try:
                data = file.read_bytes()
            except OSError as e:
                why = f"cannot read it ({e.strerror})"
            else:
                if data[:2] == GZIP_MAGIC:
                    why = "a PolyScope program (gzipped XML); the simulator runs URScript only"
                else:
                    refused = self.accept_program(data.decode(errors="replace"))
                    if refused is None:
                        return None
                    line, column, reason = refused
                    why = f"line {line}, column {column}: {reason}"
            self.add_log(f"Cannot play {name}: {why}")
            return why

    def stop_program(self) -> bool:
        """Abort the program (the TCP halts); False if there is none."""
        with self.lock:
            if self._program is None:
                return False
            self._abort_program_locked()
            return True

    def pause(self) -> bool:
        """Halt the TCP and pause the program: the interrupted statement runs again (from
        where the TCP is) on ``play``. False if no program is playing."""
        with self.lock:
            run = self._program
            if run is None or self.runtime != RuntimeState.PLAYING:
                return False
            if self.segment is not None and self.segment.owner is run:
                run.pc -= 1
            if isinstance(run.active, _PressRun):
                run.active.v = 0.0  # the TCP halts; the press accelerates again on play
            if isinstance(run.active, _MoveRun):
                mr = run.active
                mr.record.ended_at = self.sim_time()
                if mr.phase == "stopping":  # already stopping: it is at rest now
                    self.segment, self.speed = None, ZERO6
                    self._halt_locked(mr.move.guard.result, StopReason(mr.why))
                    return True
                run.active = None  # the watched move starts again (from here) on play
            self.segment, self.speed = None, ZERO6
            self.runtime = RuntimeState.PAUSED
            return True

    def _abort_program_locked(self) -> None:
        run = self._program
        active = run.active if run is not None else None
        if isinstance(active, (_PressRun, _MoveRun, _HoldRun)) and active.record.ended_at is None:
            active.record.ended_at = self.sim_time()
        self._program = None
        self.segment = None
        self.speed = ZERO6
        self.runtime = RuntimeState.STOPPED

    # --- motion ------------------------------------------------------------------------

    def step(self) -> None:
        """One motion tick at the current sim time: queued mode changes fall due, a load
        over ``force_limit_n`` protective-stops, the TCP moves along its segment (the world
        reacts), the control cycles of a guard or press fall due, and the program runs on
        until it waits for a motion or ends. Nothing while frozen."""
        with self.lock:
            if self._frozen():
                return
            now = self.sim_time()
            self._skip_stall_locked(now)
            self._advance_motion(now)
            while self._mode_queue and self._mode_queue[0][0] <= now:
                self.mode = self._mode_queue.pop(0)[1]
            if (
                self.safety == SafetyStatus.NORMAL
                and self.mode == RobotMode.RUNNING
                and self.world.force_n() > self.force_limit_n
            ):
                self._protective_stop_locked()
            seg = self.segment
            if seg is not None:
                m = self._mtime(now)
                if isinstance(seg, BlendedPath):  # where it rested since the last tick, first
                    for at, r in seg.rests_passed(m):
                        self.world.set_tcp(pose_from_matrix(at, r))
                pos, rot, speed = seg.sample(m)
                self.speed = self._scaled(speed)
                self.world.set_tcp(pose_from_matrix(pos, rot))
                if seg.done(m):
                    self.segment, self.speed = None, ZERO6
            self._run_cycles_locked(now)
            self._run_program_locked(now)

    def _current_ur(self) -> tuple[np.ndarray, np.ndarray]:
        pose = self.world.tcp()
        return np.array(pose_to_ur(pose)[:3]), pose_rotation_ur(pose)

    def _run_program_locked(self, now: float) -> None:
        while (run := self._program) is not None and self.runtime == RuntimeState.PLAYING:
            seg = self.segment
            if (seg is not None and seg.owner is run) or run.active is not None:
                return
            if run.pc >= len(run.program.statements):
                self._program, self.runtime = None, RuntimeState.STOPPED
                return
            st = run.program.statements[run.pc]
            run.pc += 1
            if isinstance(st, WriteIntRegister):
                self.int_registers[st.register] = st.value
            elif isinstance(st, SetPayload):
                self.payload_kg, self.payload_cog_m = st.mass_kg, st.cog_m
            elif isinstance(st, MoveL):
                p0, r0 = self._current_ur()
                p1 = np.array(st.target[:3])
                r1 = rotvec_to_matrix(st.target[3:])
                m = self._mtime(now)
                new = Segment.move(p0, r0, p1, r1, st.speed_m_s, st.accel_m_s2, m)
                if new is not None:
                    new.owner = run
                self.segment, self.speed = new, ZERO6
            elif isinstance(st, StopL) and seg is not None:
                self.segment = seg.stopping(self._mtime(now), st.decel_m_s2, run)
            elif isinstance(st, Guard):
                run.active = _GuardRun(st, self._input_int(st.watchdog))
                self._cycle_t = now
            elif isinstance(st, WatchedMove):
                p0, r0 = self._current_ur()
                mv = st.move
                p1, r1 = np.array(mv.target[:3]), rotvec_to_matrix(mv.target[3:])
                new = Segment.move(p0, r0, p1, r1, mv.speed_m_s, mv.accel_m_s2, self._mtime(now))
                if new is not None:
                    new.owner = run
                self.segment, self.speed = new, ZERO6
                moved = MoveRecord(st.guard.program_id, now)
                self.moves.append(moved)
                run.active = _MoveRun(st, moved, self._input_int(st.guard.watchdog))
                self._cycle_t = now
            elif isinstance(st, WatchedPath):
                p0, r0 = self._current_ur()
                points = [
                    (np.array(mv.target[:3]), rotvec_to_matrix(mv.target[3:]), mv.speed_m_s,
                     mv.accel_m_s2, mv.blend_m)
                    for mv in st.moves
                ]  # fmt: skip
                path = BlendedPath.through(p0, r0, points, self._mtime(now))
                if path is not None:
                    path.owner = run
                    cut = [r for r, mv in zip(path.radii, st.moves, strict=False) if r < mv.blend_m]
                    if cut:
                        self.add_log(f"blend radius cut to half a line: {len(cut)} waypoint(s)")
                self.segment, self.speed = path, ZERO6
                moved = MoveRecord(st.guard.program_id, now)
                self.moves.append(moved)
                run.active = _MoveRun(st, moved, self._input_int(st.guard.watchdog))
                self._cycle_t = now
            elif isinstance(st, Hold):
                held = HoldRecord(st.program_id, now)
                self.holds.append(held)
                run.active = _HoldRun(st, held, self._input_int(st.watchdog))
                self._cycle_t = now
            elif isinstance(st, Press):
                self.ft_offset_n = self.world.force_n()  # zero_ftsensor()
                g = st.guard
                record = PressRecord(g.program_id, now, now)
                self.presses.append(record)
                run.active = _PressRun(st, record, self._input_int(g.watchdog))
                self._cycle_t = now

    # --- control cycles (the guard and the press) --------------------------------------

    def _skip_stall_locked(self, now: float) -> None:
        """While control cycles run, a tick with more than ``_max_cycles`` due (the
        simulator stalled: not the client's time) skips the cycles beyond those, and the
        motion clock stands still for the time they skip: the trajectory the next cycles
        sample goes on from where the last cycle left it, so no motion goes unwatched (the
        TCP had moved on by the stall, past the watchdog period's travel, with no cycle)."""
        run = self._program
        if run is None or run.active is None or self.runtime != RuntimeState.PLAYING:
            return
        due = math.floor((now - self._cycle_t) / STEP_S + 1e-9)
        if due > self._max_cycles:
            skipped = now - self._max_cycles * STEP_S - self._cycle_t
            self._cycle_t += skipped
            self._motion_at = min(now, self._motion_at + skipped)

    def _run_cycles_locked(self, now: float) -> None:
        due = min(math.floor((now - self._cycle_t) / STEP_S + 1e-9), self._max_cycles)
        while due > 0 and self.runtime == RuntimeState.PLAYING:
            run = self._program
            if run is None or run.active is None:
                return
            due -= 1
            self._cycle_t += STEP_S
            if self.safety == SafetyStatus.NORMAL and self.world.force_n() > self.force_limit_n:
                self._protective_stop_locked()
                return
            if isinstance(run.active, _GuardRun):
                self._guard_cycle(run, run.active)
            elif isinstance(run.active, _MoveRun):
                self._move_cycle(run, run.active)
            elif isinstance(run.active, _HoldRun):
                self._hold_cycle(run, run.active)
            else:
                self._press_cycle(run, run.active)
            if self._program is run and run.active is None:
                self._run_program_locked(self._cycle_t)  # the next statement starts

    def _halt_locked(self, result: int, reason: StopReason) -> None:
        """The program's ``halt`` after writing ``reason`` to output register ``result``."""
        self.int_registers[result] = int(reason)
        self._abort_program_locked()

    def _guard_cycle(self, run: _Running, g: _GuardRun) -> None:
        guard = g.guard
        if self._input_int(guard.watchdog) != g.wd:
            if self._input_int(guard.epoch) != guard.program_id:
                self._halt_locked(guard.result, StopReason.REVOKED)
            else:
                run.active = None
            return
        g.quiet += 1
        if g.quiet >= watchdog_cycles(guard.watchdog_s):
            self._halt_locked(guard.result, StopReason.WATCHDOG)

    def _move_cycle(self, run: _Running, mr: _MoveRun) -> None:
        """One cycle of the watched move's loop: the mover's ``movel`` ended (the segment
        gone): done = id; else watch the watchdog and the epoch, and on a stale or revoked
        one kill the mover and ``stopl`` (the segment decelerates along its path); once at
        rest, the reason to the result register and ``halt``."""
        guard, record, t = mr.move.guard, mr.record, self._cycle_t
        record.cycles += 1
        seg = self.segment
        ours = seg is not None and seg.owner is run
        if mr.phase == "stopping":
            if not ours:  # at rest: write the reason, halt
                record.still_at = record.ended_at = t
                record.rest_at_m = _xyz(self._current_ur()[0])
                self._halt_locked(guard.result, StopReason(mr.why))
            return
        if not ours:  # the movel ended: eif_moved = True, the loop exits
            record.ended_at = t
            self.int_registers[mr.move.done] = guard.program_id
            run.active = None
            return
        assert seg is not None
        m = self._mtime(t)
        wd = self._input_int(guard.watchdog)
        if wd == mr.wd:
            mr.quiet += 1
        else:
            mr.wd, mr.quiet, record.last_feed_cycle = wd, 0, record.cycles
            record.fed_at_m = _xyz(seg.sample(m)[0])
        if mr.quiet >= watchdog_cycles(guard.watchdog_s):
            mr.why = StopReason.WATCHDOG
        elif self._input_int(guard.epoch) != guard.program_id:
            mr.why = StopReason.REVOKED
        else:
            return
        mr.phase = "stopping"
        record.reason, record.stopped_at = StopReason(mr.why), t
        record.stopped_cycle = record.cycles
        record.stopped_at_m = _xyz(seg.sample(m)[0])
        record.speed_m_s = seg.speed_at(m)
        mv = mr.move
        decel = mv.stop_accel_m_s2 if isinstance(mv, WatchedPath) else mv.move.accel_m_s2
        self.segment = seg.stopping(m, decel, run)

    def _hold_cycle(self, run: _Running, h: _HoldRun) -> None:
        """One cycle of ``HOLD_LINES``' loop: stale for the period: result = 3 and the lift
        (a ``movel`` up by ``backoff``, after which the program ends); revoked (once the
        watchdog changed since it started, ``eif_fresh``): it ends."""
        hold, t = h.hold, self._cycle_t
        wd = self._input_int(hold.watchdog)
        if wd == h.wd:
            h.quiet += 1
        else:
            h.wd, h.quiet, h.fresh = wd, 0, True
        if h.quiet >= watchdog_cycles(hold.watchdog_s):
            self.int_registers[hold.result] = int(StopReason.WATCHDOG)
            p0, r0 = self._current_ur()
            p1 = p0 + np.array([0.0, 0.0, hold.backoff_m])
            seg = Segment.move(p0, r0, p1, r0, hold.speed_m_s, hold.accel_m_s2, self._mtime(t))
            if seg is not None:
                seg.owner = run
            self.segment = seg
            h.record.reason, h.record.lifted = StopReason.WATCHDOG, True
        elif h.fresh and self._input_int(hold.epoch) != hold.program_id:
            h.record.reason = StopReason.REVOKED
        else:
            return
        h.record.ended_at = t
        run.active = None  # the loop exits: the program ends (after the lift)

    def _watch(self, p: _PressRun) -> None:
        wd = self._input_int(p.press.guard.watchdog)
        if wd == p.wd:
            p.quiet += 1
        else:
            p.wd, p.quiet = wd, 0
            p.record.last_feed_at, p.record.last_feed_cycle = self._cycle_t, p.record.cycles

    def _move_z(self, dz_m: float) -> None:
        pose = self.world.tcp()
        self.world.set_tcp(pose.model_copy(update={"z_mm": pose.z_mm + dz_m * 1000.0}))

    def _press_cycle(self, run: _Running, p: _PressRun) -> None:
        press, guard, t = p.press, p.press.guard, self._cycle_t
        force = self.tcp_force_n()
        p.record.cycles += 1
        p.record.max_force_n = max(p.record.max_force_n, force)
        if p.phase == "descend":
            self._watch(p)
            if force >= press.force_n:
                p.why = StopReason.FORCE
            elif self.world.tcp().z_mm / 1000.0 <= press.bottom_z_m:
                p.why = StopReason.BOTTOM
            elif p.quiet >= watchdog_cycles(guard.watchdog_s):
                p.why = StopReason.WATCHDOG
            elif self._input_int(guard.epoch) != guard.program_id:
                p.why = StopReason.REVOKED
            else:  # speedl([0, 0, -v, 0, 0, 0], a, get_steptime()), slider-scaled
                f = self.speed_fraction
                p.v = min(p.v + press.accel_m_s2 * STEP_S * f, press.speed_m_s)
                self._move_z(-p.v * f * STEP_S)
                self.speed = (0.0, 0.0, -p.v * f, 0.0, 0.0, 0.0)
                return
            p.phase = "stopping"
            p.record.reason, p.record.stopped_at = StopReason(p.why), t
            p.record.stopped_cycle = p.record.cycles
        if p.phase == "stopping":  # stopl(a)
            f = self.speed_fraction
            p.v = max(p.v - press.accel_m_s2 * STEP_S * f, 0.0)
            if p.v > 0.0 and f > 0.0:
                self._move_z(-p.v * f * STEP_S)
                self.speed = (0.0, 0.0, -p.v * f, 0.0, 0.0, 0.0)
                return
            p.v = 0.0
            self.speed = ZERO6
            self.int_registers[guard.result] = p.why
            if p.why == StopReason.WATCHDOG:
                self._start_backoff(p, t, then_done=True)
            else:
                self.int_registers[press.done] = guard.program_id
                p.phase = "hold"
            return
        if p.phase == "backoff":
            assert p.backoff is not None
            m = self._mtime(t)
            pos, rot, speed = p.backoff.sample(m)
            self.speed = self._scaled(speed)
            self.world.set_tcp(pose_from_matrix(pos, rot))
            if p.backoff.done(m):
                self.speed = ZERO6
                if p.then_done:
                    self.int_registers[press.done] = guard.program_id
                self._end_press(p)
            return
        self._watch(p)  # hold
        if p.quiet >= watchdog_cycles(guard.watchdog_s):
            self.int_registers[guard.result] = int(StopReason.WATCHDOG)
            p.record.reason, p.record.stopped_at = StopReason.WATCHDOG, t
            p.record.stopped_cycle = p.record.cycles
            self._start_backoff(p, t, then_done=False)
        elif self._input_int(guard.epoch) != guard.program_id:
            self._end_press(p)

    def _start_backoff(self, p: _PressRun, t: float, *, then_done: bool) -> None:
        """``movel(pose_add(get_actual_tcp_pose(), p[0, 0, backoff, 0, 0, 0]), a, v)``."""
        p0, r0 = self._current_ur()
        p1 = p0 + np.array([0.0, 0.0, p.press.backoff_m])
        m = self._mtime(t)
        seg = Segment.move(p0, r0, p1, r0, p.press.speed_m_s, p.press.accel_m_s2, m)
        assert seg is not None
        p.backoff, p.phase, p.then_done = seg, "backoff", then_done
        p.record.backed_off = True

    def _end_press(self, p: _PressRun) -> None:
        p.record.ended_at = self._cycle_t
        self._program, self.runtime = None, RuntimeState.STOPPED
