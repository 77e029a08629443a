"""The Dashboard server (TCP 29999): newline-terminated text commands, one reply line each.

On connect the server greets with ``GREETING``. The command and reply strings below are
the controller's own; ``docs/protocols/ur.md`` lists the subset with every reply.
``DashboardClient`` is a blocking client with one deadline per call: the connect and its
greeting, or a command and its reply line, end within their ``timeout_s`` however the
server paces its bytes (a socket timeout alone bounds one read, and a server sending a byte
at a time would hold a reply line for as long as it likes).
"""

from __future__ import annotations

import socket
import threading

from drivers.deadline import Deadline
from drivers.errors import DeviceError, DeviceNotConnectedError, DeviceTimeoutError, ProtocolError

DEFAULT_PORT = 29999
ENCODING = "utf-8"
NEWLINE = "\n"
MAX_LINE_BYTES = 4096

GREETING = "Connected: Universal Robots Dashboard Server"

POWER_ON = "power on"
POWER_OFF = "power off"
BRAKE_RELEASE = "brake release"
ROBOTMODE = "robotmode"
SAFETYSTATUS = "safetystatus"
SAFETYMODE = "safetymode"
UNLOCK_PROTECTIVE_STOP = "unlock protective stop"
CLOSE_SAFETY_POPUP = "close safety popup"
CLOSE_POPUP = "close popup"
PLAY = "play"
STOP = "stop"
PAUSE = "pause"
RUNNING = "running"
IS_IN_REMOTE_CONTROL = "is in remote control"
POLYSCOPE_VERSION = "PolyscopeVersion"
GET_ROBOT_MODEL = "get robot model"
QUIT = "quit"
PROGRAM_STATE = "programState"  # -> "STOPPED|PLAYING|PAUSED <program name>"
GET_SERIAL_NUMBER = "get serial number"
GET_LOADED_PROGRAM = "get loaded program"
LOAD = "load"  # + " <program.urp>"
IS_PROGRAM_SAVED = "isProgramSaved"  # -> "true|false <program name>"
ADD_TO_LOG = "addToLog"  # + " <text>"
POPUP = "popup"  # + " <text>"
RESTART_SAFETY = "restart safety"
SHUTDOWN = "shutdown"

REPLY_POWERING_ON = "Powering on"
REPLY_POWERING_OFF = "Powering off"
REPLY_BRAKE_RELEASING = "Brake releasing"
REPLY_ROBOTMODE = "Robotmode: "  # + RobotMode name
REPLY_SAFETYSTATUS = "Safetystatus: "  # + SafetyStatus name
REPLY_SAFETYMODE = "Safetymode: "  # + SafetyStatus name
REPLY_UNLOCKING = "Protective stop releasing"
REPLY_UNLOCK_TOO_SOON = (
    "Cannot unlock protective stop until 5s after occurrence. "
    "Always inspect cause of protective stop before unlocking"
)
REPLY_CLOSING_SAFETY_POPUP = "closing safety popup"
REPLY_CLOSING_POPUP = "closing popup"
REPLY_STARTING = "Starting program"
REPLY_STOPPED = "Stopped"
REPLY_PAUSING = "Pausing program"
REPLY_FAILED = "Failed to execute: "  # + the command
REPLY_RUNNING = "Program running: "  # + "true" / "false"
REPLY_DISCONNECTED = "Disconnected"
REPLY_NOT_UNDERSTOOD = "could not understand: '{}'"
REPLY_LOADED_PROGRAM = "Loaded program: "  # + the program's path
REPLY_NO_PROGRAM_LOADED = "No program loaded"
REPLY_LOADING = "Loading program: "  # + the path
REPLY_FILE_NOT_FOUND = "File not found: "  # + the path
REPLY_ADDED_LOG = "Added log message"
REPLY_NO_LOG = "No log message to add"
REPLY_SHOWING_POPUP = "showing popup"
REPLY_RESTARTING_SAFETY = "Restarting safety"
REPLY_NOT_REMOTE = (
    "Command is not allowed due to safety reasons, please switch robot to Remote Control "
    "mode and reconnect to port 29999"
)
"""The reply to a command that acts while the robot is in local control (PolyScope decides
local or remote when the connection opens: a connection opened in local control goes on
refusing after the switch to remote, until the client reconnects)."""
REMOTE_ONLY = frozenset({
    POWER_ON, POWER_OFF, BRAKE_RELEASE, UNLOCK_PROTECTIVE_STOP, PLAY, STOP, PAUSE,
    RESTART_SAFETY, SHUTDOWN, CLOSE_SAFETY_POPUP,
})  # fmt: skip
"""The commands (lower case; ``load ...`` too) a controller in local control refuses."""
REPLY_SHUTTING_DOWN = "Shutting down"
UNNAMED_PROGRAM = "<unnamed>"  # programState's name when no program is loaded


class DashboardClient:
    """A blocking Dashboard connection; ``command`` is thread-safe.

    Failures: ``DeviceNotConnectedError`` (refused, closed, not connected),
    ``DeviceTimeoutError`` (no whole reply line in time, or another command's still
    pending), ``ProtocolError`` (wrong greeting, a line over ``MAX_LINE_BYTES``, the server
    closing in the middle of a line). After a timeout or a protocol error the connection is
    closed (a late reply would otherwise pass for the next command's), so later commands
    raise ``DeviceNotConnectedError`` until ``connect`` again."""

    def __init__(self, device: str = "arm") -> None:
        self._device = device
        self._sock: socket.socket | None = None
        self._buf = bytearray()
        self._lock = threading.Lock()

    def connect(self, host: str, port: int, timeout_s: float) -> None:
        """Connect and read the greeting, both within ``timeout_s`` seconds."""
        deadline = Deadline(timeout_s)
        try:
            sock = socket.create_connection((host, port), timeout=timeout_s)
        except TimeoutError:
            raise DeviceTimeoutError(self._device, f"dashboard {host}:{port}: timeout") from None
        except OSError as e:
            raise DeviceNotConnectedError(self._device, f"dashboard {host}:{port}: {e}") from e
        with self._lock:
            self._sock, self._buf = sock, bytearray()
            greeting = self._read_line(deadline, "greeting")
            if greeting != GREETING:
                self._close()
                raise ProtocolError(self._device, f"dashboard greeting {greeting!r}")

    def close(self) -> None:
        with self._lock:
            self._close()

    @property
    def connected(self) -> bool:
        """False after ``close``, or after a timeout or protocol error closed it."""
        return self._sock is not None

    def _close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._buf.clear()

    def command(self, text: str, timeout_s: float) -> str:
        """Send one command line and return the reply line (without the newline), all
        within ``timeout_s`` seconds (waiting for another thread's command included)."""
        deadline = Deadline(timeout_s)
        if not self._lock.acquire(timeout=timeout_s):
            raise DeviceTimeoutError(
                self._device, f"dashboard {text!r}: another command still waits for its reply"
            )
        try:
            if self._sock is None:
                raise DeviceNotConnectedError(self._device, "dashboard not connected")
            try:
                self._sock.settimeout(self._left(deadline, text))
                self._sock.sendall((text + NEWLINE).encode(ENCODING))
            except TimeoutError:
                self._close()
                raise DeviceTimeoutError(
                    self._device, f"dashboard {text!r}: send timeout"
                ) from None
            except OSError as e:
                self._close()
                raise DeviceNotConnectedError(self._device, f"dashboard: {e}") from e
            return self._read_line(deadline, text)
        finally:
            self._lock.release()

    def _left(self, deadline: Deadline, what: str) -> float:
        left = deadline.left()
        if left <= 0:
            self._close()
            raise DeviceTimeoutError(
                self._device, f"dashboard {what!r}: no reply line within {deadline.limit_s:g} s"
            )
        return left

    def _read_line(self, deadline: Deadline, what: str) -> str:
        """One line by ``deadline``; the caller holds the lock. Any failure closes."""
        sock = self._sock
        assert sock is not None
        try:
            while (end := self._buf.find(b"\n")) < 0:
                if len(self._buf) > MAX_LINE_BYTES:
                    raise ProtocolError(self._device, f"dashboard {what!r}: reply line too long")
                try:
                    sock.settimeout(self._left(deadline, what))
                    chunk = sock.recv(MAX_LINE_BYTES)
                except TimeoutError:
                    raise DeviceTimeoutError(
                        self._device,
                        f"dashboard {what!r}: no reply line within {deadline.limit_s:g} s",
                    ) from None
                except OSError as e:
                    raise DeviceNotConnectedError(self._device, f"dashboard: {e}") from e
                if not chunk and self._buf:
                    raise ProtocolError(
                        self._device, f"dashboard {what!r}: closed in the middle of a line"
                    )
                if not chunk:
                    raise DeviceNotConnectedError(self._device, "dashboard closed the connection")
                self._buf += chunk
        except DeviceError:
            self._close()
            raise
        line = bytes(self._buf[:end])
        del self._buf[: end + 1]
        return line.decode(ENCODING, errors="replace").rstrip("\r")
