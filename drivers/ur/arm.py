"""``UrArm``: the ``Arm`` backend for a Universal Robots controller (``docs/protocols/ur.md``).

Connections: the Dashboard server (power, brakes, protective-stop unlock; request/reply
under a lock), RTDE (protocol 2; one output recipe streamed at ``rtde_frequency_hz``) and
the primary interface (URScript programs out, runtime-exception messages in: a controller
sends its messages on the primary interface only). One reader
thread ("ur-reader") keeps the latest RTDE state and collects runtime exceptions; callers
wait on a condition with a deadline, so no call blocks past its timeout.

Deadlines: ``connect`` opens the three connections, runs the RTDE handshake and waits for
the first data package within one ``timeout_s`` (``ensure_ready`` then has its own
``recovery_timeout_s``); a Dashboard command and its reply line share one ``timeout_s``;
a program's start (the done register showing its id) is awaited ``timeout_s``; a move
``motion_timeout_s`` (or the call's); RTDE quiet for ``timeout_s`` fails any wait. Reads
are given the time left, never a fresh socket timeout, so a peer that trickles bytes
cannot stretch any of them.

Motion handshake: each move is a program with a fresh id N that writes
``output_int_register[done_register]`` = -N before its ``movel`` and N after it. The
controller "took" the move once RTDE shows -N or N; the move is complete once it shows N
and the TCP speed is zero. Moves and presses are the guarded forms of ``drivers.ur.script``:
the reader thread feeds the watchdog (``input_int_register[watchdog_register]``, one more on
every RTDE package, over an RTDE input recipe) while the caller is alive, and keeps the id
of the program it wants run in ``input_int_register[epoch_register]`` (0 after ``stop`` or
``abort``), so a program stops, or never moves, once this process stops feeding it or gave
up on it (``docs/protocols/ur.md``, "Guarded programs"). The caller is alive while it
beats: every motion wait beats on every RTDE package, and so do ``move_linear``,
``press``, ``stop``, ``is_moving`` and ``heartbeat``; no beat for ``liveness_s`` (a step loop
hung outside the driver, say in a stuck perception call, or a tool read that never returns
mid-press) and the reader goes on sending the watchdog unchanged, so the controller's watch
stops the arm ``watchdog_s`` later, although the reader thread lives on. A refused program
(runtime exception) is a ``DeviceFault``;
safety status PROTECTIVE_STOP is a ``ProtectiveStopError``; a lost connection is a
``DeviceNotConnectedError``; a malformed packet is a ``ProtocolError`` (and the arm counts
as disconnected until ``disconnect``/``connect``).

Recovery is explicit: ``unlock_protective_stop()`` (retries while the controller refuses
during the 5 s after the stop), ``power_on()``, ``release_brakes()``, ``ensure_ready()``;
``connect`` calls ``ensure_ready`` when ``power_on_on_connect`` is set.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from drivers.base import Arm, Check, PathPoint, PressReason, PressStop
from drivers.deadline import Deadline
from drivers.errors import (
    DeviceError,
    DeviceFault,
    DeviceNotConnectedError,
    DeviceTimeoutError,
    NotReadyError,
    ProtectiveStopError,
    ProtocolError,
)
from drivers.ur import dashboard as dash
from drivers.ur import primary, rtde
from drivers.ur.config import UrArmConfig
from drivers.ur.script import (
    Registers,
    StopReason,
    Waypoint,
    guarded_move_program,
    guarded_path_program,
    hold_program,
    payload_program,
    pose_from_ur,
    pose_to_ur,
    press_program,
    stop_program,
)
from drivers.ur.states import RobotMode, RuntimeState, SafetyStatus
from eif_exec.core.geometry import Pose

POLL_S = 0.05  # reader thread's select timeout and the waiters' longest sleep
RETRY_S = 0.1  # pause between refused unlock attempts
RECV_BYTES = 1 << 16
STILL_LINEAR_M_S = 5e-4  # |v| below this (0.5 mm/s) and |w| below the next: the arm is still
STILL_ANGULAR_RAD_S = 5e-3
MAX_PROGRAM_ID = 2**31 - 1
MM_PER_M = 1000.0
INT32_MAX = 2**31 - 1
_REASONS: dict[int, PressReason] = {
    StopReason.FORCE: "force",
    StopReason.BOTTOM: "bottom",
    StopReason.WATCHDOG: "watchdog",
    StopReason.REVOKED: "revoked",
}
_MOVING_SAFETY = (SafetyStatus.NORMAL, SafetyStatus.REDUCED)
_SAFEGUARD = (SafetyStatus.SAFEGUARD_STOP, SafetyStatus.AUTOMATIC_MODE_SAFEGUARD_STOP)

Vec6 = tuple[float, float, float, float, float, float]
VEC6_SIZE = 6


@dataclass(frozen=True)
class ArmState:
    """One RTDE data package, in the controller's units (m, rad, s)."""

    timestamp_s: float
    tcp: Vec6
    speed: Vec6
    robot_mode: int
    safety_status: int
    runtime_state: int
    done_register: int
    result_register: int  # why the last guarded program stopped (``StopReason``; 0: not)
    tcp_force: Vec6  # actual_TCP_force: N and Nm, base frame
    received_at: float  # time.monotonic() on arrival
    speed_fraction: float = 1.0  # target_speed_fraction: the speed slider
    payload_kg: float = 0.0  # payload: the mass the controller has

    @property
    def force_n(self) -> float:
        """``force()``: the norm of the TCP force (N)."""
        return math.sqrt(sum(c * c for c in self.tcp_force[:3]))

    @property
    def still(self) -> bool:
        lin = math.sqrt(sum(c * c for c in self.speed[:3]))
        ang = math.sqrt(sum(c * c for c in self.speed[3:]))
        return lin < STILL_LINEAR_M_S and ang < STILL_ANGULAR_RAD_S


def _vec6(value: rtde.Value) -> Vec6:
    if not isinstance(value, tuple) or len(value) != VEC6_SIZE:
        raise rtde.RtdeError(f"expected 6 values, got {value!r}")
    a, b, c, d, e, f = (float(x) for x in value)
    return (a, b, c, d, e, f)


def _float(value: rtde.Value) -> float:
    if isinstance(value, tuple):
        raise rtde.RtdeError(f"expected a number, got {value!r}")
    return float(value)


def _int(value: rtde.Value) -> int:
    if isinstance(value, tuple):
        raise rtde.RtdeError(f"expected a number, got {value!r}")
    return int(value)


class UrArm(Arm):
    """A UR arm over Dashboard + RTDE + primary interface. Every call has a timeout:
    ``timeout_s`` for requests, ``motion_timeout_s`` (or the call's) for moves."""

    name = "arm"

    def __init__(self, config: UrArmConfig, *, name: str | None = None) -> None:
        """``name``: the role its errors name (``DeviceError.device``; default ``arm``: a
        cell's support arm is ``support_arm``)."""
        if name is not None:
            self.name = name
        self.config = config
        self.controller_version: rtde.ControllerVersion | None = None
        self.text_messages: list[rtde.TextMessage] = []  # what the controller said on RTDE
        self.runtime_exceptions: list[primary.RuntimeException] = []
        self.packages_received = 0  # RTDE data packages since connect
        self._outputs = (
            "timestamp",
            "actual_TCP_pose",
            "actual_TCP_speed",
            "robot_mode",
            "safety_status",
            "runtime_state",
            f"output_int_register_{config.done_register}",
            f"output_int_register_{config.result_register}",
            "actual_TCP_force",
            "target_speed_fraction",
            "payload",
        )
        self._inputs = (
            f"input_int_register_{config.watchdog_register}",
            f"input_int_register_{config.epoch_register}",
        )
        self.registers = Registers(
            done=config.done_register,
            result=config.result_register,
            watchdog=config.watchdog_register,
            epoch=config.epoch_register,
            watchdog_s=config.watchdog_s,
        )
        self._dashboard = dash.DashboardClient(self.name)
        self._rtde: socket.socket | None = None
        self._primary: socket.socket | None = None
        self._decoder = rtde.PacketDecoder()
        self._backlog: list[tuple[int, bytes]] = []
        self._recipe: rtde.Recipe | None = None
        self._input_recipe: rtde.Recipe | None = None
        self._rtde_send_lock = threading.Lock()  # the reader's feeds and the callers' kicks
        self._watchdog = 0  # what the driver last wrote to the watchdog register
        self._beat_at = time.monotonic()  # the caller's last heartbeat
        self.watchdog_held = 0  # RTDE packages the reader answered with a held watchdog
        self._epoch = 0  # the program the driver wants run (0: none)
        self._aborted_at: float | None = None  # time.monotonic() of the last abort
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._cond = threading.Condition()
        self._state: ArmState | None = None
        self._failure: tuple[type[DeviceError], str] | None = None
        self._send_lock = threading.Lock()
        self._next_id = 1
        self._last_program: int | None = None
        self._press: tuple[int, float, float] | None = None  # the last press: id, v, a
        self._pending: int | None = None
        self._connected = False
        self._dashboard_local = False  # the Dashboard connection was opened in local control

    # --- lifecycle ---------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        return self._connected and self._failure is None

    def connect(self) -> None:
        """Open Dashboard, RTDE (handshake and start) and primary; wait for the first
        RTDE package, all within ``timeout_s``; then ``ensure_ready`` if configured.
        Refused: ``DeviceNotConnectedError``; a controller that breaks the protocol:
        ``ProtocolError``; one that does not finish in time: ``DeviceTimeoutError``."""
        if self._connected:
            return
        cfg = self.config
        deadline = Deadline(cfg.timeout_s)
        try:
            try:
                self._dashboard.connect(cfg.host, cfg.dashboard_port, deadline.left())
            except DeviceNotConnectedError as e:
                if isinstance(e.__cause__, ConnectionRefusedError):
                    why = refused("Dashboard", cfg.host, cfg.dashboard_port, e.__cause__)
                    raise DeviceNotConnectedError(self.name, why) from e
                raise
            self._rtde = self._open(cfg.rtde_port, "RTDE", deadline)
            self._handshake(self._rtde, deadline.at)
            self._primary = self._open(cfg.primary_port, "primary", deadline)
            self._stopping.clear()
            self._failure = None
            self._beat_at = time.monotonic()
            self.packages_received = 0
            self._connected = True
            self._thread = threading.Thread(target=self._read_loop, name="ur-reader", daemon=True)
            self._thread.start()
            first = self._wait(lambda s: True, deadline.left(), "no RTDE data package")
            self._next_id = abs(first.done_register) % MAX_PROGRAM_ID + 1
            self._epoch = 0
            if cfg.power_on_on_connect:
                self.ensure_ready()
        except BaseException:
            self.disconnect()
            raise

    def disconnect(self) -> None:
        """Stop the reader thread, close the three sockets. Idempotent."""
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(self.config.timeout_s + POLL_S)
            self._thread = None
        for sock in (self._rtde, self._primary):
            if sock is not None:
                sock.close()
        self._rtde = self._primary = None
        self._dashboard.close()
        with self._cond:
            self._connected = False
            self._state = None
            self._pending = None
            self._cond.notify_all()
        self._decoder = rtde.PacketDecoder()
        self._backlog.clear()

    def _open(self, port: int, what: str, deadline: Deadline) -> socket.socket:
        host, timeout = self.config.host, deadline.left()
        if timeout <= 0:  # (a zero socket timeout would mean non-blocking)
            late = f"connect: {what} {host}:{port} not reached within {deadline.limit_s:g} s"
            raise DeviceTimeoutError(self.name, late)
        try:
            sock = socket.create_connection((host, port), timeout=timeout)
        except TimeoutError:
            raise DeviceTimeoutError(self.name, f"{what} {host}:{port}: timeout") from None
        except ConnectionRefusedError as e:
            raise DeviceNotConnectedError(self.name, refused(what, host, port, e)) from e
        except OSError as e:
            raise DeviceNotConnectedError(self.name, f"{what} {host}:{port}: {e}") from e
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return sock

    def _handshake(self, sock: socket.socket, deadline: float) -> None:
        try:
            self._setup_rtde(sock, deadline)
        except rtde.RtdeError as e:
            raise ProtocolError(self.name, f"RTDE: {e}") from e

    def _setup_rtde(self, sock: socket.socket, deadline: float) -> None:
        cfg = self.config
        reply = self._request(sock, rtde.encode_protocol_version_request(), deadline)
        ok = rtde.decode_accepted(reply, "protocol version reply")
        if not ok:
            raise ProtocolError(self.name, "controller refused RTDE protocol version 2")
        version = self._request(sock, rtde.encode_get_controller_version(), deadline)
        self.controller_version = rtde.decode_controller_version(version)
        setup = rtde.encode_setup_outputs(cfg.rtde_frequency_hz, self._outputs)
        recipe_id, types = rtde.decode_setup_reply(self._request(sock, setup, deadline))
        missing = [n for n, t in zip(self._outputs, types, strict=False) if t == rtde.NOT_FOUND]
        if missing or len(types) != len(self._outputs):
            raise ProtocolError(self.name, f"RTDE outputs not available: {missing or types}")
        if recipe_id == rtde.NO_RECIPE:
            raise ProtocolError(self.name, f"RTDE refused the recipe at {cfg.rtde_frequency_hz} Hz")
        for name, vtype in zip(self._outputs, types, strict=True):
            want = rtde.output_variable_type(name)
            if vtype != want:
                raise ProtocolError(self.name, f"RTDE {name} is {vtype}, expected {want}")
        self._recipe = rtde.Recipe(recipe_id, self._outputs, tuple(types))
        setup = rtde.encode_setup_inputs(self._inputs)
        input_id, in_types = rtde.decode_setup_reply(self._request(sock, setup, deadline))
        if rtde.IN_USE in in_types:
            held = [n for n, t in zip(self._inputs, in_types, strict=False) if t == rtde.IN_USE]
            raise ProtocolError(
                self.name, f"RTDE inputs {held} are held by another RTDE client (IN_USE)"
            )
        if input_id == rtde.NO_RECIPE or in_types != ["INT32"] * len(self._inputs):
            raise ProtocolError(self.name, f"RTDE inputs {self._inputs} not available: {in_types}")
        self._input_recipe = rtde.Recipe(input_id, self._inputs, tuple(in_types))
        reply = self._request(sock, rtde.encode_start(), deadline)
        if not rtde.decode_accepted(reply, "start reply"):
            raise ProtocolError(self.name, "controller refused to start RTDE")

    def _request(self, sock: socket.socket, packet: bytes, deadline: float) -> bytes:
        """Send one setup packet and return the payload of the reply of its type."""
        want = rtde.HEADER.unpack_from(packet)[1]
        try:
            sock.sendall(packet)
            while True:
                while self._backlog:
                    ptype, payload = self._backlog.pop(0)
                    if ptype == want:
                        return payload
                    if ptype == rtde.TEXT_MESSAGE:
                        self.text_messages.append(rtde.decode_text_message(payload))
                    else:
                        raise ProtocolError(self.name, f"unexpected RTDE packet {ptype} in setup")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise DeviceTimeoutError(self.name, f"RTDE: no reply to packet {want}")
                sock.settimeout(remaining)
                data = sock.recv(RECV_BYTES)
                if not data and self._decoder.pending:
                    raise ProtocolError(self.name, "RTDE closed in the middle of a packet")
                if not data:
                    raise DeviceNotConnectedError(self.name, "RTDE closed during setup")
                self._backlog.extend(self._decoder.feed(data))
        except rtde.RtdeError as e:
            raise ProtocolError(self.name, f"RTDE: {e}") from e
        except TimeoutError:
            raise DeviceTimeoutError(self.name, f"RTDE: no reply to packet {want}") from None
        except OSError as e:
            raise DeviceNotConnectedError(self.name, f"RTDE: {e}") from e

    # --- the reader thread -------------------------------------------------------------

    def _read_loop(self) -> None:
        rtde_sock, prim_sock = self._rtde, self._primary
        assert rtde_sock is not None
        assert prim_sock is not None
        prim = primary.PrimaryDecoder()
        try:
            for ptype, payload in self._backlog:
                self._on_rtde(ptype, payload)
            self._backlog.clear()
            while not self._stopping.is_set():
                readable, _, _ = select.select([rtde_sock, prim_sock], [], [], POLL_S)
                for sock in readable:
                    data = sock.recv(RECV_BYTES)
                    what = "RTDE" if sock is rtde_sock else "primary"
                    if not data and sock is rtde_sock and self._decoder.pending:
                        raise ProtocolError(self.name, "RTDE closed in the middle of a packet")
                    if not data:
                        raise DeviceNotConnectedError(self.name, f"{what} connection closed")
                    if sock is rtde_sock:
                        for ptype, payload in self._decoder.feed(data):
                            self._on_rtde(ptype, payload)
                    else:
                        for ptype, payload in prim.feed(data):
                            self._on_primary(ptype, payload)
        except DeviceError as e:
            self._fail(type(e), str(e).removeprefix(f"{self.name}: "))
        except (rtde.RtdeError, primary.PrimaryError) as e:
            self._fail(ProtocolError, str(e))
        except OSError as e:
            if not self._stopping.is_set():
                self._fail(DeviceNotConnectedError, f"connection lost: {e}")

    def _fail(self, cls: type[DeviceError], message: str) -> None:
        with self._cond:
            if self._failure is None and not self._stopping.is_set():
                self._failure = (cls, message)
            self._cond.notify_all()

    def _on_rtde(self, ptype: int, payload: bytes) -> None:
        if ptype == rtde.TEXT_MESSAGE:
            self.text_messages.append(rtde.decode_text_message(payload))
            return
        if ptype != rtde.DATA_PACKAGE or self._recipe is None:
            raise rtde.RtdeError(f"unexpected packet type {ptype} while streaming")
        v = self._recipe.unpack(payload)
        state = ArmState(
            timestamp_s=_float(v["timestamp"]),
            tcp=_vec6(v["actual_TCP_pose"]),
            speed=_vec6(v["actual_TCP_speed"]),
            robot_mode=_int(v["robot_mode"]),
            safety_status=_int(v["safety_status"]),
            runtime_state=_int(v["runtime_state"]),
            done_register=_int(v[self._outputs[6]]),
            result_register=_int(v[self._outputs[7]]),
            tcp_force=_vec6(v["actual_TCP_force"]),
            received_at=time.monotonic(),
            speed_fraction=_float(v["target_speed_fraction"]),
            payload_kg=_float(v["payload"]),
        )
        with self._cond:
            self._state = state
            self.packages_received += 1
            self._cond.notify_all()
        self._feed(alive=time.monotonic() - self._beat_at <= self.config.liveness_s)

    # --- the watchdog and the epoch ----------------------------------------------------

    def heartbeat(self) -> None:
        """The caller is working (see the module doc): the watchdog goes on changing for
        ``liveness_s`` more."""
        self._beat_at = time.monotonic()

    def _feed(self, epoch: int | None = None, *, alive: bool = True) -> None:
        """Write the watchdog (one more, or, with ``alive`` False, the same value again) and
        ``epoch``, if given, to the controller. The reader thread calls it on every RTDE
        package with ``alive`` = a heartbeat within ``liveness_s``, so the watchdog changes
        as long as this process runs, its caller beats and the controller streams; a
        failed send is the reader's to see."""
        recipe, sock = self._input_recipe, self._rtde
        if recipe is None or sock is None:
            return
        with self._rtde_send_lock:
            if epoch is not None:
                self._epoch = epoch
            if alive:
                self._watchdog = self._watchdog % INT32_MAX + 1
            else:
                self.watchdog_held += 1
            packet = recipe.pack({self._inputs[0]: self._watchdog, self._inputs[1]: self._epoch})
            with contextlib.suppress(OSError):
                sock.sendall(packet)

    def _on_primary(self, ptype: int, payload: bytes) -> None:
        if ptype != primary.ROBOT_MESSAGE:
            return  # robot state packages and the like: not used
        exc = primary.decode_runtime_exception(payload)
        if exc is not None:
            with self._cond:
                self.runtime_exceptions.append(exc)
                self._cond.notify_all()

    # --- waiting -----------------------------------------------------------------------

    def _raise_failure(self) -> None:
        if self._failure is not None:
            cls, message = self._failure
            raise cls(self.name, message)
        if not self._connected:
            raise DeviceNotConnectedError(self.name, "not connected")

    def _wait(
        self,
        ready: Callable[[ArmState], bool],
        timeout_s: float,
        what: str,
        *,
        beat: bool = False,
    ) -> ArmState:
        """The first state for which ``ready`` holds (it may raise), within ``timeout_s``.
        ``DeviceTimeoutError`` if the time runs out or RTDE goes quiet for ``timeout_s``.
        ``beat``: a motion wait, a heartbeat on every wake-up (every RTDE package)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                if beat:
                    self._beat_at = time.monotonic()
                self._raise_failure()
                state = self._state
                if state is not None and ready(state):
                    return state
                now = time.monotonic()
                quiet = now - state.received_at if state is not None else 0.0
                if quiet > self.config.timeout_s:
                    raise DeviceTimeoutError(self.name, f"no RTDE data for {quiet:.2f} s")
                if now >= deadline:
                    raise DeviceTimeoutError(self.name, f"{what} within {timeout_s:g} s")
                self._cond.wait(min(deadline - now, POLL_S))

    def latest_state(self) -> ArmState:
        """The latest RTDE state (waits up to ``timeout_s`` for the first one)."""
        return self._wait(lambda s: True, self.config.timeout_s, "no RTDE data package")

    def _check_safety(self, state: ArmState) -> None:
        if state.safety_status in _SAFEGUARD:
            raise DeviceFault(
                self.name,
                f"safeguard stop ({_name(SafetyStatus, state.safety_status)}): clear the "
                "safeguard's cause; the controller resumes by itself",
                state.safety_status,
            )
        if state.safety_status == SafetyStatus.PROTECTIVE_STOP:
            raise ProtectiveStopError(self.name, "protective stop", state.safety_status)
        if state.safety_status not in _MOVING_SAFETY:
            raise DeviceFault(
                self.name,
                f"safety status {_name(SafetyStatus, state.safety_status)}",
                state.safety_status,
            )

    # --- motion ------------------------------------------------------------------------

    def _send_program(
        self, make: Callable[[int], str], *, move: bool, watch: bool | None = None
    ) -> tuple[int, int]:
        """Send the program ``make(id)`` with a fresh id; returns the id and how many
        runtime exceptions had been seen before it. The epoch becomes the id for a move or
        a program that watches (``watch``, default ``move``: a guarded program runs only as
        the one the driver wants) and 0 for a plain stop (nothing sent before it may move),
        written before the program and fed again after it, so a guard sees a fresh
        watchdog at once."""
        with self._send_lock:
            self._raise_failure()
            sock = self._primary
            assert sock is not None
            pid = self._next_id
            self._next_id = pid % MAX_PROGRAM_ID + 1
            with self._cond:
                seen = len(self.runtime_exceptions)
                self._last_program = pid
                self._pending = pid if move else None
            self._feed(epoch=pid if (move if watch is None else watch) else 0)
            try:
                sock.settimeout(self.config.timeout_s)
                sock.sendall(make(pid).encode())
            except TimeoutError:
                raise DeviceTimeoutError(self.name, "primary: send timeout") from None
            except OSError as e:
                raise DeviceNotConnectedError(self.name, f"primary: {e}") from e
            self._feed()
            return pid, seen

    def _await_start(self, pid: int, seen: int) -> None:
        def started(state: ArmState) -> bool:
            if len(self.runtime_exceptions) > seen:
                return True  # refused: why is decided below
            self._check_safety(state)
            return state.done_register in (pid, -pid)

        self._wait(
            started, self.config.timeout_s, f"controller did not start program {pid}", beat=True
        )
        if len(self.runtime_exceptions) > seen:
            # a controller refuses a program when it is stopped: the first RTDE state after
            # the refusal says so (a protective stop is then a ProtectiveStopError, which
            # the recovery knows), else the refusal's own text
            refused_at = time.monotonic()
            state = self._wait(
                lambda s: s.received_at > refused_at, self.config.timeout_s, "fresh RTDE data"
            )
            self._check_safety(state)
            exc = self.runtime_exceptions[seen]
            raise DeviceFault(self.name, f"controller refused program {pid}: {exc.text}")

    def _past_safeguard(self, timeout_s: float | None) -> ArmState:
        """The latest state once no safeguard stop holds the arm: a safeguard stop resets
        by itself when its cause is cleared, so a move waits for it (a motion wait: it
        beats), up to the move's timeout."""
        limit = timeout_s if timeout_s is not None else self.config.motion_timeout_s
        since = time.monotonic()  # a package sent after this call, not an older one
        return self._wait(
            lambda s: s.received_at > since and s.safety_status not in _SAFEGUARD,
            limit, "safeguard stop cleared", beat=True,
        )  # fmt: skip

    def _check_ready(self, state: ArmState) -> None:
        self._check_safety(state)
        if state.robot_mode != RobotMode.RUNNING:
            mode = _name(RobotMode, state.robot_mode)
            raise DeviceFault(self.name, f"arm is not running (mode {mode})", state.robot_mode)

    def move_linear(
        self,
        pose: Pose,
        *,
        speed_mm_s: float | None = None,
        accel_mm_s2: float | None = None,
        wait: bool = True,
        timeout_s: float | None = None,
    ) -> None:
        """Move the TCP in a straight line to ``pose`` (base frame, mm/deg) at
        ``speed_mm_s``/``accel_mm_s2`` (config defaults). See the module doc for the
        handshake and the errors; a move that outlasts its timeout is stopped first."""
        self.heartbeat()
        self._raise_failure()
        self._check_ready(self._past_safeguard(timeout_s))
        speed = (speed_mm_s or self.config.speed_mm_s) / MM_PER_M
        accel = (accel_mm_s2 or self.config.accel_mm_s2) / MM_PER_M
        if not (speed > 0 and accel > 0):
            raise ValueError("speed and acceleration must be positive")
        target, regs = pose_to_ur(pose), self.registers
        pid, seen = self._send_program(
            lambda i: guarded_move_program(i, target, accel, speed, regs), move=True
        )
        self._await_start(pid, seen)
        if wait:
            self.wait_motion(timeout_s)

    blends = True

    def move_path(
        self, points: list[PathPoint], *, wait: bool = True, timeout_s: float | None = None
    ) -> None:
        """The TCP through ``points`` in one guarded path program
        (``drivers.ur.script.guarded_path_program``: one ``movel`` a point with its blend
        radius, in a mover thread the program watches every control cycle, so the
        watchdog, the epoch and ``stop``/``abort`` stop it as they stop a move). A blend is
        cut to half of the shorter line it joins (the first line from where the TCP is
        now), so no two overlap (a controller would skip the waypoint); the last point's is
        0. The handshake, the errors and the wait are ``move_linear``'s."""
        if not points:
            return
        self.heartbeat()
        self._raise_failure()
        self._check_ready(self._past_safeguard(timeout_s))
        here = self.tcp_pose()
        corners = [here, *(p.pose for p in points)]
        lengths = [
            math.dist((a.x_mm, a.y_mm, a.z_mm), (b.x_mm, b.y_mm, b.z_mm))
            for a, b in itertools.pairwise(corners)
        ]
        waypoints = []
        for i, p in enumerate(points):
            if not (p.speed_mm_s > 0 and p.accel_mm_s2 > 0 and p.blend_mm >= 0):
                raise ValueError("speed and acceleration must be positive, a blend not negative")
            blend = 0.0
            if i < len(points) - 1:
                blend = min(p.blend_mm, 0.5 * lengths[i], 0.5 * lengths[i + 1])
            waypoints.append(Waypoint(pose_to_ur(p.pose), p.accel_mm_s2 / MM_PER_M,
                                      p.speed_mm_s / MM_PER_M, blend / MM_PER_M))  # fmt: skip
        stop_accel = max(p.accel_mm_s2 for p in points) / MM_PER_M
        regs = self.registers
        pid, seen = self._send_program(
            lambda i: guarded_path_program(i, waypoints, stop_accel, regs), move=True
        )
        self._await_start(pid, seen)
        if wait:
            self.wait_motion(timeout_s)

    def press(
        self,
        bottom_z_mm: float,
        *,
        force_n: float,
        speed_mm_s: float,
        accel_mm_s2: float | None = None,
        wait: bool = True,
        timeout_s: float | None = None,
    ) -> PressStop | None:
        """Press straight down (base -z) from where the TCP is; the controller stops at
        ``force_n`` or at ``bottom_z_mm`` (see ``Arm.press``). The press program
        (``drivers.ur.script.press_program``) checks the force, the height, the watchdog and
        the epoch every control cycle; a watchdog stop lifts by ``press_backoff_mm``."""
        self.heartbeat()
        self._raise_failure()
        self._check_ready(self._past_safeguard(timeout_s))
        accel = (accel_mm_s2 or self.config.accel_mm_s2) / MM_PER_M
        speed = speed_mm_s / MM_PER_M
        if not (speed > 0 and accel > 0 and force_n > 0):
            raise ValueError("force, speed and acceleration must be positive")
        regs, backoff = self.registers, self.config.press_backoff_mm / MM_PER_M
        bottom = bottom_z_mm / MM_PER_M

        def make(i: int) -> str:
            return press_program(
                i, bottom_z_m=bottom, force_n=force_n, speed_m_s=speed, accel_m_s2=accel,
                backoff_m=backoff, regs=regs,
            )  # fmt: skip

        pid, seen = self._send_program(make, move=True)
        self._press = (pid, speed, accel)
        self._await_start(pid, seen)
        return self.wait_press(timeout_s) if wait else None

    def wait_press(self, timeout_s: float | None = None) -> PressStop:
        """Block until the press completes (as ``wait_motion``); where and why it stopped."""
        self.wait_motion(timeout_s)
        state = self.latest_state()
        reason = _REASONS.get(state.result_register)
        if reason is None:
            raise ProtocolError(self.name, f"press: stop reason {state.result_register}")
        return PressStop(reason, pose_from_ur(state.tcp), state.force_n)

    def wait_motion(self, timeout_s: float | None = None) -> None:
        """Block until the last move completes (register = id, TCP still); returns at once
        if there is none. Errors as ``move_linear``."""
        self._raise_failure()
        pid = self._pending
        if pid is None:
            return
        limit = timeout_s if timeout_s is not None else self.config.motion_timeout_s

        def done(state: ArmState) -> bool:
            if self._last_program != pid:
                raise DeviceFault(self.name, f"move {pid} was superseded (stopped)")
            if state.safety_status in _SAFEGUARD:
                return False  # paused by the controller; it resumes once the stop clears
            self._check_safety(state)
            if state.done_register == pid:
                return state.still
            if state.runtime_state == RuntimeState.STOPPED:
                why = _REASONS.get(state.result_register)
                refused = f" (its watch: {why})" if why in ("watchdog", "revoked") else ""
                raise DeviceFault(
                    self.name, f"move {pid}: the program stopped before its end{refused}"
                )
            return False

        try:
            self._wait(done, limit, f"move {pid} did not complete", beat=True)
        except DeviceTimeoutError:
            if self.is_connected:
                with contextlib.suppress(DeviceError):
                    self.stop()
            raise
        finally:
            with self._cond:
                if self._pending == pid:
                    self._pending = None

    def is_moving(self) -> bool:
        """Whether the last move is still running (or the TCP is not yet still); a
        heartbeat (the executor polls it while it presses)."""
        self.heartbeat()
        self._raise_failure()
        state = self._state
        if state is None:
            return False
        pid = self._pending
        running = state.runtime_state == RuntimeState.PLAYING
        return not state.still or (pid is not None and state.done_register != pid and running)

    def stop(self) -> None:
        """Decelerate to rest (``stopl`` at ``accel_mm_s2``); returns once the arm is still.
        In a protective stop or with the arm not running it only forgets the pending move.
        Stopping a press sends the watching hold (``hold_program``: ``stopl`` at the press's
        acceleration, then the press's hold: a stale watchdog lifts off by
        ``press_backoff_mm``) instead of the plain stop."""
        self.heartbeat()
        self._raise_failure()
        state = self.latest_state()
        with self._cond:
            self._pending = None
        if state.safety_status not in _MOVING_SAFETY or state.robot_mode != RobotMode.RUNNING:
            self._last_program = None
            self._feed(epoch=0)
            return
        decel, reg = self.config.accel_mm_s2 / MM_PER_M, self.config.done_register
        press = self._press
        if press is not None and press[0] == self._last_program:
            # stopping a press (the tool read its force first): a stop that keeps watching,
            # so a tool left engaged is lifted off should this process stop feeding
            _, speed, accel = press
            regs, backoff = self.registers, self.config.press_backoff_mm / MM_PER_M

            def hold(i: int) -> str:
                return hold_program(
                    i, accel_m_s2=accel, speed_m_s=speed, backoff_m=backoff, regs=regs
                )

            pid, seen = self._send_program(hold, move=False, watch=True)
        else:
            pid, seen = self._send_program(lambda i: stop_program(i, decel, reg), move=False)
        self._await_start(pid, seen)
        braking_s = self.config.speed_mm_s / self.config.accel_mm_s2

        def still(s: ArmState) -> bool:
            self._check_safety(s)
            return s.done_register == pid and s.still

        self._wait(still, self.config.timeout_s + braking_s, "arm did not come to rest", beat=True)

    def abort(self) -> bool:
        """Stop everything and revoke what was sent: the epoch becomes 0 at once (no guarded
        program sent so far moves, even one a frozen controller starts later; a running one
        stops within a control cycle), then the Dashboard's ``stop`` aborts the running
        program. Never raises: True if the controller answered the ``stop`` (``Stopped``, or
        ``Failed to execute: stop`` with no program), False if it could not be reached."""
        with self._cond:
            self._pending = None
            self._last_program = None
        self._aborted_at = time.monotonic()
        self._feed(epoch=0)
        if not self._connected or self._failure is not None:
            return False
        try:
            reply = self._dashboard.command(dash.STOP, self.config.timeout_s)
        except DeviceError:
            return False
        return reply in (dash.REPLY_STOPPED, f"{dash.REPLY_FAILED}{dash.STOP}")

    def responsive(self) -> bool:
        """Whether the controller is known to be working now: connected, an RTDE package
        received after the last ``abort`` (and within ``timeout_s``), then a Dashboard
        answer to ``robotmode`` (on a new Dashboard connection if a timeout closed the old
        one); each wait within ``timeout_s``. Never raises."""
        if not self.is_connected:
            return False
        since = max(self._aborted_at or 0.0, time.monotonic() - self.config.timeout_s)
        cfg = self.config
        try:
            self._wait(lambda s: s.received_at > since, cfg.timeout_s, "fresh RTDE data")
            if not self._dashboard.connected:
                # closed after a timeout (so that a late reply cannot pass for the next
                # command's): a new connection, whose greeting proves the controller is back
                self._dashboard.connect(cfg.host, cfg.dashboard_port, cfg.timeout_s)
            reply = self._dashboard.command(dash.ROBOTMODE, cfg.timeout_s)
        except DeviceError:
            return False
        return reply.startswith(dash.REPLY_ROBOTMODE)

    def stand(
        self, *, away_mm: float, after_s: float, speed_mm_s: float, accel_mm_s2: float
    ) -> None:
        """``Arm.stand``: the watching hold (``hold_program``: ``stopl``, then the watch, its
        period ``watchdog_s`` + ``after_s``; stale: a move by ``away_mm`` along base z, after
        which the program ends; revoked: it ends without moving), waited for until it holds
        (done = id, the TCP still). The epoch is its id, so ``stop`` and ``abort`` end it."""
        self.heartbeat()
        self._raise_failure()
        self._check_ready(self.latest_state())
        if not (after_s >= 0 and speed_mm_s > 0 and accel_mm_s2 > 0 and away_mm != 0):
            raise ValueError("stand: after_s >= 0, speed and acceleration > 0, away_mm not 0")
        regs = replace(self.registers, watchdog_s=self.registers.watchdog_s + after_s)
        accel, speed, away = accel_mm_s2 / MM_PER_M, speed_mm_s / MM_PER_M, away_mm / MM_PER_M

        def make(i: int) -> str:
            return hold_program(i, accel_m_s2=accel, speed_m_s=speed, backoff_m=away, regs=regs)

        pid, seen = self._send_program(make, move=False, watch=True)
        self._await_start(pid, seen)

        def holding(s: ArmState) -> bool:
            self._check_safety(s)
            return s.done_register == pid and s.still

        self._wait(holding, self.config.timeout_s, f"hold {pid} did not start", beat=True)

    def state_age_s(self) -> float | None:
        """Wall seconds since the latest RTDE package arrived (None before the first)."""
        self._raise_failure()
        state = self._state
        return None if state is None else time.monotonic() - state.received_at

    def check_state(self) -> None:
        """The latest RTDE package's robot mode and safety status, as a move checks them
        (``ProtectiveStopError``, ``DeviceFault``), and the connection."""
        self._raise_failure()
        self._check_ready(self.latest_state())

    def tcp_force_n(self) -> float | None:
        """``actual_TCP_force`` of the latest RTDE package (its norm, N)."""
        self._raise_failure()
        return self.latest_state().force_n

    def tcp_pose(self) -> Pose:
        """The TCP pose of the latest RTDE package, converted to mm/deg."""
        self._raise_failure()
        return pose_from_ur(self.latest_state().tcp)

    # --- dashboard ---------------------------------------------------------------------

    def dashboard(self, command: str) -> str:
        """One Dashboard command and its reply line (``docs/protocols/ur.md``)."""
        self._raise_failure()
        return self._dashboard.command(command, self.config.timeout_s)

    def _expect(self, command: str, reply: str) -> None:
        got = self.dashboard(command)
        if got != reply:
            raise DeviceFault(self.name, f"dashboard {command!r}: {got!r}")

    def power_on(self) -> None:
        """``power on``, then wait (``recovery_timeout_s``) for IDLE or RUNNING."""
        self._expect(dash.POWER_ON, dash.REPLY_POWERING_ON)
        on = (RobotMode.IDLE, RobotMode.RUNNING)
        self._wait(lambda s: s.robot_mode in on, self.config.recovery_timeout_s, "power on")

    def release_brakes(self) -> None:
        """``brake release``, then wait (``recovery_timeout_s``) for RUNNING."""
        self._expect(dash.BRAKE_RELEASE, dash.REPLY_BRAKE_RELEASING)
        running = RobotMode.RUNNING
        self._wait(lambda s: s.robot_mode == running, self.config.recovery_timeout_s, "brakes")

    def ensure_ready(self) -> None:
        """Power on and release the brakes as needed, until the arm is RUNNING. In local
        control (the Dashboard refuses), in an emergency or another safety stop: a
        ``DeviceFault`` saying what the operator must do."""
        state = self.latest_state()
        if state.robot_mode == RobotMode.RUNNING:
            return
        safety = _safety_check(state)
        if not safety.ok:
            raise DeviceFault(self.name, f"cannot power on: {safety.detail}: {safety.action}")
        if self.dashboard(dash.IS_IN_REMOTE_CONTROL) == "false":
            raise DeviceFault(self.name, f"cannot power on: {NOT_REMOTE}")
        if state.robot_mode != RobotMode.IDLE:
            self.power_on()
        self.release_brakes()

    def unlock_protective_stop(self) -> None:
        """``unlock protective stop`` (retried while the controller refuses, in the 5 s
        after the stop), ``close safety popup``, then wait for safety status NORMAL; all
        within ``recovery_timeout_s``. ``DeviceFault`` on any other reply."""
        deadline = time.monotonic() + self.config.recovery_timeout_s
        while (reply := self.dashboard(dash.UNLOCK_PROTECTIVE_STOP)) != dash.REPLY_UNLOCKING:
            if reply != dash.REPLY_UNLOCK_TOO_SOON:
                raise DeviceFault(self.name, f"unlock protective stop: {reply!r}")
            if time.monotonic() + RETRY_S > deadline:
                raise DeviceTimeoutError(self.name, f"unlock protective stop: {reply}")
            time.sleep(RETRY_S)
        self._expect(dash.CLOSE_SAFETY_POPUP, dash.REPLY_CLOSING_SAFETY_POPUP)
        normal = SafetyStatus.NORMAL
        remaining = max(deadline - time.monotonic(), self.config.timeout_s)
        self._wait(lambda s: s.safety_status == normal, remaining, "safety status NORMAL")

    # --- recovery ----------------------------------------------------------------------

    def recover(self) -> list[str]:
        """Bring the controller back after a stop, as UR requires, and say what was done: a
        protective stop is unlocked (``unlock_protective_stop``: refused by the controller
        until 5 s after the stop, retried till then), the arm powered on and its brakes
        released if it is not running. A safeguard stop (it resets by itself once its cause
        is cleared), an emergency stop (the operator releases it) and a fault are not the
        software's to clear: ``NotReadyError`` with what the operator must do. Moves
        nothing (the job the recovery resumes checks and lifts)."""
        self.heartbeat()
        self._raise_failure()
        done: list[str] = []
        state = self.latest_state()
        if state.safety_status == SafetyStatus.PROTECTIVE_STOP:
            self.unlock_protective_stop()
            done.append("protective stop unlocked")
            state = self.latest_state()
        safety = _safety_check(state)
        if not safety.ok:
            raise NotReadyError(self.name, f"cannot recover: {safety.detail}: {safety.action}")
        if state.robot_mode != RobotMode.RUNNING:
            self.ensure_ready()
            done.append("powered on, brakes released")
        return done

    # --- pre-job checks ----------------------------------------------------------------

    def preflight(self, *, set_payload: bool = True) -> list[Check]:
        """The checks before a job moves the arm (``docs/faults.md``, "Before a job"): the
        three interfaces connected, the controller's version, remote control, the robot
        mode, the safety status, the speed slider and the payload (set and read back, if
        ``payload_kg`` is configured). Each failed check says what the operator must do.
        Moves nothing; the payload program only sets the payload, and without
        ``set_payload`` the payload is only read back (no program is sent)."""
        self.heartbeat()
        cfg = self.config
        links = (
            ("dashboard", "Dashboard", self._dashboard.connected, cfg.dashboard_port),
            ("primary", "Primary", self._primary is not None, cfg.primary_port),
            ("rtde", "RTDE", self._rtde is not None, cfg.rtde_port),
        )
        checks = [
            Check(name, up, f"port {port}", None if up else SERVICES_HINT.format(label))
            for name, label, up, port in links
        ]
        version = self.controller_version
        vok = version is not None and version.major >= MIN_CONTROLLER_MAJOR
        checks.append(Check(
            "controller version", vok, f"URControl {version}",
            None if vok else "this driver needs an e-Series controller, software 5.x or later",
        ))  # fmt: skip
        if not self.is_connected:  # lost (a service disabled?): the job reconnects
            self._raise_failure()
            raise DeviceNotConnectedError(self.name, "not connected")
        # a lost Dashboard (a service disabled?) raises: the job reconnects
        remote = self.dashboard(dash.IS_IN_REMOTE_CONTROL)
        if remote == "true" and self._dashboard_local:
            # opened in local control: the controller refuses on it until we reconnect
            self._dashboard.close()
            self._dashboard.connect(cfg.host, cfg.dashboard_port, cfg.timeout_s)
        self._dashboard_local = remote != "true"
        checks.append(Check(
            "remote control", remote == "true", f"is in remote control: {remote}",
            None if remote == "true" else NOT_REMOTE,
        ))  # fmt: skip
        since = time.monotonic()  # a package sent after the checks began, not an older one
        state = self._wait(lambda s: s.received_at > since, cfg.timeout_s, "fresh RTDE data")
        checks.append(_mode_check(state))
        checks.append(_safety_check(state))
        slider = state.speed_fraction
        checks.append(Check(
            "speed slider", slider > 0, f"{slider * 100:.0f} %",
            None if slider > 0 else "the speed slider is at 0 %: move it up on the pendant "
            "(PolyScope's bottom bar); the arm would not move",
        ))  # fmt: skip
        if cfg.payload_kg is not None and all(c.ok for c in checks):
            checks.append(self._payload_check(cfg.payload_kg, state if not set_payload else None))
        return checks

    def _payload_check(self, mass_kg: float, read: ArmState | None = None) -> Check:
        """Set the payload (``set_target_payload``) and read it back over RTDE; with a
        ``read`` state only compare what it says."""
        cfg = self.config
        if read is not None:
            return _payload_verdict(read.payload_kg, mass_kg)
        cx, cy, cz = (c / MM_PER_M for c in cfg.payload_cog_mm)
        reg = cfg.done_register
        try:
            pid, seen = self._send_program(
                lambda i: payload_program(i, mass_kg, (cx, cy, cz), reg), move=False
            )
            self._await_start(pid, seen)
            done = self._wait(
                lambda s: s.done_register == pid, cfg.timeout_s, "payload set", beat=True
            )
            after = done.received_at  # the next package carries the payload for certain
            state = self._wait(lambda s: s.received_at > after, cfg.timeout_s, "payload read")
        except DeviceError as e:
            return Check("payload", False, f"could not set it: {e}", "see the controller's log")
        return _payload_verdict(state.payload_kg, mass_kg)


def _payload_verdict(has_kg: float, want_kg: float) -> Check:
    ok = abs(has_kg - want_kg) <= PAYLOAD_TOLERANCE_KG
    return Check(
        "payload", ok, f"the controller has {has_kg:.3f} kg, the cell config {want_kg:.3f} kg",
        None if ok else "set the tool's payload in PolyScope's installation (or correct "
        "arm.payload_kg in the cell config): with a wrong payload the controller's force "
        "and collision limits are wrong",
    )  # fmt: skip


MIN_CONTROLLER_MAJOR = 5
PAYLOAD_TOLERANCE_KG = 0.01
SERVICES_HINT = (
    "the {0} interface is not connected: enable it on the pendant under PolyScope's Settings > "
    "Security > Services (PolyScope 5.17 and later can disable it), then reconnect the cell"
)
NOT_REMOTE = (
    "the robot is in local control: switch it to Remote Control on the pendant (PolyScope's "
    "top right, Local/Remote), then retry"
)
_MODE_ACTIONS = {
    RobotMode.POWER_OFF: "power the arm on and release its brakes (PolyScope: the button at "
    "the bottom left, ON then START; or reconnect the cell, which does it)",
    RobotMode.IDLE: "release the brakes (PolyScope: the button at the bottom left, START)",
    RobotMode.BOOTING: "wait for the arm to finish booting",
    RobotMode.POWER_ON: "wait for the arm to power on",
}


def refused(what: str, host: str, port: int, e: OSError) -> str:
    """A refused connection's message: the service may be disabled on the controller."""
    return (
        f"{what} {host}:{port} refused the connection ({e.strerror or e}): is the {what} "
        "service enabled under PolyScope's Settings > Security > Services (PolyScope 5.17 "
        "and later can disable it), and is this the controller's address?"
    )


def _mode_check(state: ArmState) -> Check:
    mode = _name(RobotMode, state.robot_mode)
    ok = state.robot_mode == RobotMode.RUNNING
    action = next(
        (a for m, a in _MODE_ACTIONS.items() if m == state.robot_mode),
        f"the arm is in mode {mode}: bring it to RUNNING on the pendant",
    )
    return Check("robot mode", ok, mode, None if ok else action)


def _safety_check(state: ArmState) -> Check:
    status = _name(SafetyStatus, state.safety_status)
    if state.safety_status in _MOVING_SAFETY:
        return Check("safety status", True, status)
    s = state.safety_status
    if s == SafetyStatus.PROTECTIVE_STOP:
        action = (
            "inspect the cause of the protective stop, then recover the cell (POST "
            "/api/v1/cell/recover or eif-exec run --resume; UR refuses the unlock until 5 s "
            "after the stop)"
        )
    elif s in (SafetyStatus.SAFEGUARD_STOP, SafetyStatus.AUTOMATIC_MODE_SAFEGUARD_STOP):
        action = "clear the safeguard's cause (a door, a light curtain): the stop then resets"
    elif s in (SafetyStatus.ROBOT_EMERGENCY_STOP, SafetyStatus.SYSTEM_EMERGENCY_STOP):
        action = (
            "release the emergency stop, then power the arm on and release its brakes "
            "(PolyScope: the button at the bottom left)"
        )
    elif s in (SafetyStatus.FAULT, SafetyStatus.VIOLATION):
        action = (
            "the controller reports a safety fault: read PolyScope's log, fix its cause, then "
            "restart safety (the arm powers off)"
        )
    else:
        action = f"the safety status is {status}: see the pendant"
    return Check("safety status", False, status, action)


def _name(enum: type[RobotMode] | type[SafetyStatus], value: int) -> str:
    try:
        return enum(value).name
    except ValueError:
        return str(value)
