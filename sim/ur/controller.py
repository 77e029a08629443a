"""The simulated UR controller's state, shared by its three protocol servers: robot mode
(with the power-on and brake-release delays), safety status and the protective stop, the
running URScript program and the TCP motion it commands, and the registers.

Simulated time runs ``time_scale`` times faster than the wall clock (``sim_time``). Every
field is guarded by ``lock`` (an ``RLock``: the protocol servers run on one asyncio loop,
but tests and the cell call ``protective_stop`` and the state properties from their own
threads); the protocol servers read the public fields while holding it. ``step`` is the
motion tick: the server calls it every few milliseconds of wall-clock time.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from drivers.ur import rtde
from drivers.ur.script import (
    MoveL,
    Program,
    ScriptError,
    StopL,
    WriteIntRegister,
    parse_program,
    pose_from_matrix,
    pose_rotation_ur,
    pose_to_ur,
    rotvec_to_matrix,
)
from drivers.ur.states import RobotMode, RuntimeState, SafetyStatus
from sim.ur.motion import ZERO6, Segment, Vec6
from sim.world import World

POWER_ON_DELAY_S = 0.5  # simulated seconds BOOTING -> IDLE, and IDLE -> RUNNING
UNLOCK_DELAY_S = 5.0  # simulated seconds before a protective stop may be unlocked


@dataclass
class _Running:
    program: Program
    pc: int = 0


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
        world: World,
        *,
        time_scale: float = 1.0,
        force_limit_n: float = 150.0,
        robot_mode: RobotMode = RobotMode.POWER_OFF,
    ) -> None:
        if time_scale <= 0:
            raise ValueError("time_scale must be positive")
        self.world = world
        self.time_scale = time_scale
        self.force_limit_n = force_limit_n
        self.lock = threading.RLock()
        self._t0 = time.monotonic()
        self.mode = robot_mode
        self._mode_queue: list[tuple[float, RobotMode]] = []  # (sim time, mode from then)
        self.safety = SafetyStatus.NORMAL
        self._pstop_at = 0.0
        self.runtime = RuntimeState.STOPPED
        self._program: _Running | None = None
        self.segment: Segment | None = None
        self.speed: Vec6 = ZERO6
        self.int_registers = [0] * rtde.REGISTER_COUNT
        self.inputs: dict[str, rtde.Value] = {}

    def sim_time(self) -> float:
        """Simulated seconds since the controller was created."""
        return (time.monotonic() - self._t0) * self.time_scale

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

    # --- power -------------------------------------------------------------------------

    def power_on(self) -> None:
        """POWER_OFF -> BOOTING, IDLE ``POWER_ON_DELAY_S`` later; otherwise nothing."""
        with self.lock:
            if self.mode == RobotMode.POWER_OFF:
                self._boot_locked(self.sim_time())

    def power_off(self) -> None:
        """POWER_OFF now, whatever was queued; the running program is aborted."""
        with self.lock:
            self.mode, self._mode_queue = RobotMode.POWER_OFF, []
            self._abort_program_locked()

    def brake_release(self) -> None:
        """RUNNING ``POWER_ON_DELAY_S`` after IDLE; from POWER_OFF it powers on first."""
        with self.lock:
            now = self.sim_time()
            if self.mode == RobotMode.POWER_OFF:
                self._boot_locked(now)
            if self.mode in (RobotMode.BOOTING, RobotMode.IDLE):
                last = self._mode_queue[-1][0] if self._mode_queue else now
                self._mode_queue.append((last + POWER_ON_DELAY_S, RobotMode.RUNNING))

    def _boot_locked(self, now: float) -> None:
        self.mode = RobotMode.BOOTING
        self._mode_queue = [(now + POWER_ON_DELAY_S, RobotMode.IDLE)]

    # --- programs ----------------------------------------------------------------------

    def accept_program(self, text: str) -> tuple[int, int, str] | None:
        """Run the URScript ``text`` (replacing the running program), or say where and why
        it is refused: ``(line, column, reason)``, 1-based."""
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
            self.segment, self.speed = None, ZERO6
            self.runtime = RuntimeState.PAUSED
            return True

    def _abort_program_locked(self) -> None:
        self._program = None
        self.segment = None
        self.speed = ZERO6
        self.runtime = RuntimeState.STOPPED

    # --- motion ------------------------------------------------------------------------

    def step(self) -> None:
        """One motion tick at the current sim time: queued mode changes fall due, a load
        over ``force_limit_n`` protective-stops, the TCP moves along its segment (the world
        reacts), and the program runs on until it waits for a motion or ends."""
        with self.lock:
            now = self.sim_time()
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
                pos, rot, self.speed = seg.sample(now)
                self.world.set_tcp(pose_from_matrix(pos, rot))
                if seg.done(now):
                    self.segment, self.speed = None, ZERO6
            self._run_program_locked(now)

    def _current_ur(self) -> tuple[np.ndarray, np.ndarray]:
        pose = self.world.tcp()
        return np.array(pose_to_ur(pose)[:3]), pose_rotation_ur(pose)

    def _run_program_locked(self, now: float) -> None:
        while (run := self._program) is not None and self.runtime == RuntimeState.PLAYING:
            seg = self.segment
            if seg is not None and seg.owner is run:
                return
            if run.pc >= len(run.program.statements):
                self._program, self.runtime = None, RuntimeState.STOPPED
                return
            st = run.program.statements[run.pc]
            run.pc += 1
            if isinstance(st, WriteIntRegister):
                self.int_registers[st.register] = st.value
            elif isinstance(st, MoveL):
                p0, r0 = self._current_ur()
                p1 = np.array(st.target[:3])
                r1 = rotvec_to_matrix(st.target[3:])
                new = Segment.move(p0, r0, p1, r1, st.speed_m_s, st.accel_m_s2, now)
                if new is not None:
                    new.owner = run
                self.segment, self.speed = new, ZERO6
            elif isinstance(st, StopL) and seg is not None:
                self.segment = seg.stopping(now, st.decel_m_s2, run)
