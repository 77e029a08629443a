"""The link between an API process and the worker process it started (the embedded
default: ``eif-exec serve --sim | --cell``).

The worker runs the cell (the executor, perception and, with ``--sim``, the simulator's
peers) in a process of its own, so the API's event loop never waits for the GIL behind
them (docs/performance-history.md). The two share the job store (SQLite under ``--data``) and one
socket pair the API made and handed to the worker at its start: messages pickled with
``multiprocessing.connection``'s framing (a private pair of this machine's processes, no
listener anyone else can reach). What goes over it:

- worker to API: ``("hello", CellInfo)`` once the cell is up (or ``("failed", message)``);
  ``("event", event)`` for every job event, already stored, as the bus fans it out (the SSE
  streams and the metrics: no polling lag), and every camera frame's measurement (its JPEG
  left out: the live view asks for the latest frame); ``("reply", id, ok, value)``;
- API to worker: ``("call", id, verb, args)`` for what acts on the cell or its running job
  (``JOB_VERBS``, ``CELL_VERBS``: pause, resume, cancel, queue moves; jog, the live frame,
  the status), run in the worker's own threads; ``("queue", job_id)``: a job was queued
  (the worker claims it).

Errors come back as the same ``EifError`` class with the same attributes (the API maps
them to statuses as for a cell in its own process). The worker ends when the link closes
(the API stopped or died: end of file) and, on Linux, on its parent's death signal; a
worker that dies leaves the arm to the controller's watchdog (a press backs off within its
period); the API marks its job interrupted, answers the cell's routes with a 503 naming the
exit and starts a new worker (``api.embedded.WorkerSupervisor``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import itertools
import logging
import os
import queue
import socket
import subprocess
import threading
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any, Literal

from drivers.base import Check
from drivers.errors import DeviceError
from eif_exec.core.errors import EifError
from eif_exec.core.geometry import Pose
from eif_exec.core.view import PeekView
from eif_exec.events import DeviceFaulted, Event, FrameEvent
from eif_exec.executor.cellservice import CellBusyError, CellService, LiveFrame
from perception.model_info import ModelInfo, model_info

log = logging.getLogger(__name__)

JOB_VERBS = frozenset({"pause", "resume", "cancel", "move_in_queue", "remove_queued"})
"""What the API may ask of the worker's cell service about jobs and the queue."""
CELL_VERBS = frozenset({"jog", "capture", "status", "set_plates", "recover"})
"""What it may ask of the cell's devices (slow: a move, a capture and its measurement)."""
CALL_TIMEOUT_S = 120.0
"""The longest an API request waits for the worker (a jog's move included)."""
_ERROR_MODULES = ("eif_exec.", "drivers.", "perception.", "api.")

Listener = Callable[[Event | FrameEvent], None]


@dataclass(frozen=True)
class CellStatus:
    """What ``GET /cell`` shows: the devices, the arm's pose, the tool, the last fault, the
    running job and the connection (``CellService.connection``)."""

    name: str
    simulated: bool
    device_types: Mapping[str, str]
    connected: Mapping[str, bool]
    tcp_pose: Pose | None
    tool_status: dict[str, Any] | None
    last_fault: str | None
    running_job: str | None
    connection: Literal["connected", "reconnecting"]
    reconnect_attempts: int
    checks: tuple[Check, ...] = ()  # the pre-job checks (``Cell.preflight``), by device
    perception: ModelInfo | None = None  # the knob model the cell reads with


@dataclass(frozen=True)
class CellInfo:
    """What the API learns of its worker's cell at the start: its name, the plates and the
    camera's view it compiles plans against, whether it is simulated, the worker's pid."""

    name: str
    board: Pose
    stock: Pose
    view: PeekView
    simulated: bool
    pid: int


class ServiceCell:
    """The cell routes' face of a ``CellService`` in this process (the worker's, or the
    API's own with ``--one-process``)."""

    def __init__(self, service: CellService, simulated: bool, fault: str | None = None) -> None:
        self.service, self.simulated, self.last_fault = service, simulated, fault
        service.subscribe(self._on_event)

    @property
    def name(self) -> str:
        return self.service.cell.name

    def _on_event(self, event: Event | FrameEvent) -> None:
        if isinstance(event, DeviceFaulted):
            self.last_fault = event.message

    def status(self) -> CellStatus:
        service = self.service
        cell = service.cell
        tcp_pose = tool_status = None
        fault = self.last_fault
        if cell.arm.is_connected:
            try:
                tcp_pose = cell.arm.tcp_pose()
            except DeviceError as exc:
                fault = str(exc)
        if cell.tool.is_connected:
            try:
                tool_status = dataclasses.asdict(cell.tool.status())
            except DeviceError as exc:
                fault = str(exc)
        checks: tuple[Check, ...] = ()
        if cell.arm.is_connected and service.running is None:  # read-only: no program sent
            try:
                checks = tuple(c for _, c in cell.preflight(set_payload=False))
            except DeviceError as exc:
                fault = str(exc)
        devices = {"arm": cell.arm, "tool": cell.tool, "camera": cell.camera}
        if cell.support is not None:
            devices["support_arm"] = cell.support.arm
        return CellStatus(
            name=cell.name,
            simulated=self.simulated,
            device_types=dict(cell.device_types),
            connected={role: d.is_connected for role, d in devices.items()},
            tcp_pose=tcp_pose,
            tool_status=tool_status,
            last_fault=fault if service.connection_error is None else service.connection_error,
            running_job=service.running,
            connection=service.connection,
            reconnect_attempts=service.reconnect_attempts,
            checks=checks,
            perception=model_info(cell.perception),
        )

    def capture(self) -> LiveFrame:
        return self.service.capture()

    def jog(self, dx_mm: float = 0.0, dy_mm: float = 0.0, dyaw_deg: float = 0.0) -> Pose:
        return self.service.jog(dx_mm, dy_mm, dyaw_deg)

    def recover(self) -> list[str]:
        """The cell's recovery after a stop (``Cell.recover``), refused while a job runs."""
        service = self.service
        if service.running is not None:
            raise CellBusyError(f"job {service.running} is running: recover refused")
        return service.cell.recover()

    def plates(self) -> tuple[Pose, Pose]:
        """The board's and the stock's poses the next job compiles against."""
        return self.service.cell.board, self.service.cell.stock

    def set_plates(self, poses: dict[str, Pose]) -> None:
        """New poses for some plates (``board``, ``stock``): a calibration applied."""
        for plate, pose in poses.items():
            if plate not in ("board", "stock"):
                raise ValueError(f"no plate {plate!r}")
            setattr(self.service.cell, plate, pose)


# -- errors across the link ----------------------------------------------------------------------


def dump_error(exc: BaseException) -> tuple[str, str, tuple[Any, ...], dict[str, Any]]:
    """An exception as (module, class, args, attributes): ours keep their class (their
    ``__init__`` signatures differ from their ``args``, so plain pickling fails)."""
    cls = type(exc)
    if isinstance(exc, EifError) and cls.__module__.startswith(_ERROR_MODULES):
        return cls.__module__, cls.__qualname__, exc.args, dict(vars(exc))
    return "", "", (f"{cls.__name__}: {exc}",), {}


def load_error(module: str, name: str, args: tuple[Any, ...], attrs: dict[str, Any]) -> Exception:
    """The exception ``dump_error`` described (an unknown one: ``RuntimeError``)."""
    if module.startswith(_ERROR_MODULES):
        with contextlib.suppress(ImportError, AttributeError):
            cls = getattr(importlib.import_module(module), name)
            if isinstance(cls, type) and issubclass(cls, EifError):
                exc = cls.__new__(cls)
                exc.args = args
                vars(exc).update(attrs)
                return exc
    return RuntimeError(*args)


class WorkerLostError(DeviceError):
    """The worker process is gone (the cell's routes answer 503)."""

    def __init__(self, message: str) -> None:
        super().__init__("worker", message)


# -- the worker's end ---------------------------------------------------------------------------


class WorkerEnd:
    """The worker process's end of the link: answers the API's calls with ``cell`` (in
    threads of its own, the job verbs apart from the devices': a capture or a jog never
    holds up a pause or a cancel, nor the reading of the link), passes the service's events on
    (from a sender thread: the executor never waits for the API), and calls ``on_close``
    when the API closes the link or dies."""

    def __init__(
        self, sock: socket.socket, cell: ServiceCell, on_close: Callable[[], None]
    ) -> None:
        self.sock, self.conn = sock, connection(sock)
        self.cell, self.on_close = cell, on_close
        self._out: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        self._jobs = ThreadPoolExecutor(2, thread_name_prefix="link-job")
        self._devices = ThreadPoolExecutor(2, thread_name_prefix="link-cell")
        self._sender = threading.Thread(target=self._send_loop, name="link-send", daemon=True)
        self._reader = threading.Thread(target=self._read_loop, name="link-read", daemon=True)
        self._unsubscribe: Callable[[], None] | None = None

    def start(self, info: CellInfo) -> None:
        self._unsubscribe = self.cell.service.subscribe(self._on_event)
        self._out.put(("hello", info))
        self._sender.start()
        self._reader.start()

    def _on_event(self, event: Event | FrameEvent) -> None:
        if isinstance(event, FrameEvent):
            event = event.model_copy(update={"jpeg": b""})
        self._out.put(("event", event))

    def _send_loop(self) -> None:
        while (message := self._out.get()) is not None:
            try:
                self.conn.send(message)
            except (OSError, ValueError):  # the API is gone: the reader sees the end too
                return

    def _read_loop(self) -> None:
        try:
            while True:
                message = self.conn.recv()
                if message[0] == "queue":  # it takes the service's lock: not in this thread
                    self._jobs.submit(self.cell.service.queue_changed, message[1])
                elif message[0] == "call":
                    pool = self._devices if message[2] in CELL_VERBS else self._jobs
                    pool.submit(self._answer, *message[1:])
        except (EOFError, OSError):
            pass
        finally:
            self.on_close()

    def _answer(self, call_id: int, verb: str, args: tuple[Any, ...]) -> None:
        try:
            if verb not in JOB_VERBS | CELL_VERBS:
                raise ValueError(f"no call {verb!r} over the link")
            target: Any = self.cell if verb in CELL_VERBS else self.cell.service
            value = getattr(target, verb)(*args)
        except Exception as exc:
            self._out.put(("reply", call_id, False, dump_error(exc)))
        else:
            self._out.put(("reply", call_id, True, value))

    def close(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
        for pool in (self._jobs, self._devices):
            pool.shutdown(wait=True, cancel_futures=True)
        self._out.put(None)
        self._sender.join(10.0)
        hang_up(self.sock)
        self._reader.join(10.0)
        self.conn.close()


def connection(sock: socket.socket) -> Connection:
    """A ``Connection`` on a copy of ``sock``'s descriptor (``hang_up(sock)`` ends its
    ``recv`` in another thread, which closing the descriptor would not)."""
    return Connection(os.dup(sock.fileno()))


def hang_up(sock: socket.socket) -> None:
    with contextlib.suppress(OSError):
        sock.shutdown(socket.SHUT_RDWR)
    sock.close()


def send_failure(sock: socket.socket, message: str) -> None:
    """Tell the API the worker could not bring its cell up (then exit)."""
    conn = connection(sock)
    with contextlib.suppress(OSError, ValueError):
        conn.send(("failed", message))
    conn.close()


# -- the API's end ------------------------------------------------------------------------------


class WorkerLink:
    """The API process's end: the worker process, its hello, calls to it, and its events
    to ``listeners`` (from the link's reader thread)."""

    def __init__(
        self,
        sock: socket.socket,
        process: subprocess.Popen[bytes],
        listeners: list[Listener] | None = None,
        on_lost: Callable[[str], None] | None = None,
    ) -> None:
        self.sock, self.conn, self.process = sock, connection(sock), process
        self.listeners: list[Listener] = [] if listeners is None else listeners
        """Called with every event (a list the caller may share between links)."""
        self.on_lost = on_lost
        """Called with ``lost`` once the worker is gone, unless the link was closed."""
        self._send_lock = threading.Lock()
        self._pending: dict[int, Future[Any]] = {}
        self._ids = itertools.count(1)
        self._hello: Future[CellInfo] = Future()
        self._closing = False
        self.lost: str | None = None
        """Why the link is down (``None``: up)."""
        self._reader = threading.Thread(target=self._read_loop, name="link-read", daemon=True)
        self._reader.start()

    def wait_hello(self, timeout_s: float) -> CellInfo:
        """The worker's cell, once up (``EifError`` with the worker's reason if it failed,
        ``WorkerLostError`` if it exited or did not answer in time)."""
        try:
            return self._hello.result(timeout_s)
        except TimeoutError:
            raise WorkerLostError(f"no answer from the worker within {timeout_s:g} s") from None

    def _read_loop(self) -> None:
        try:
            while True:
                message = self.conn.recv()
                kind = message[0]
                if kind == "event":
                    for fn in list(self.listeners):
                        try:
                            fn(message[1])
                        except Exception:
                            log.exception("link listener %r failed", fn)
                elif kind == "reply":
                    future = self._pending.pop(message[1], None)
                    if future is not None:
                        if message[2]:
                            future.set_result(message[3])
                        else:
                            future.set_exception(load_error(*message[3]))
                elif kind == "hello":
                    self._hello.set_result(message[1])
                elif kind == "failed" and not self._hello.done():
                    self._hello.set_exception(EifError(message[1]))
        except (EOFError, OSError):
            pass
        code = None
        with contextlib.suppress(subprocess.TimeoutExpired):
            code = self.process.wait(5.0)
        self.lost = (
            "the worker process stopped"
            if self._closing
            else (
                f"the worker process (pid {self.process.pid}) exited"
                + (f" with status {code}" if code is not None else "")
            )
        )
        if not self._closing:
            log.error("%s", self.lost)
        error = WorkerLostError(self.lost)
        if not self._hello.done():
            self._hello.set_exception(error)
        for future in list(self._pending.values()):
            future.set_exception(error)
        self._pending.clear()
        if not self._closing and self.on_lost is not None:
            try:
                self.on_lost(self.lost)
            except Exception:
                log.exception("the link's on_lost failed")

    def _send(self, message: tuple[Any, ...]) -> None:
        if self.lost is not None:
            raise WorkerLostError(self.lost)
        try:
            with self._send_lock:
                self.conn.send(message)
        except (OSError, ValueError):
            raise WorkerLostError(self.lost or "the link to the worker is closed") from None

    def call(self, verb: str, *args: Any, timeout_s: float = CALL_TIMEOUT_S) -> Any:
        """``verb(*args)`` on the worker's cell service; its value or its error."""
        call_id = next(self._ids)
        future: Future[Any] = Future()
        self._pending[call_id] = future
        try:
            self._send(("call", call_id, verb, args))
            return future.result(timeout_s)
        except TimeoutError:
            raise WorkerLostError(f"{verb}: no answer within {timeout_s:g} s") from None
        finally:
            self._pending.pop(call_id, None)

    def queue_changed(self, job_id: str) -> None:
        """Wake the worker: ``job_id`` was queued."""
        with contextlib.suppress(WorkerLostError):
            self._send(("queue", job_id))

    def close(self, timeout_s: float = 60.0) -> None:
        """Close the link (the worker stops its job at the next safe point and exits) and
        wait for the process (killed after ``timeout_s``)."""
        self._closing = True
        hang_up(self.sock)
        try:
            self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            log.error("the worker did not stop within %g s: killed", timeout_s)
            self.process.kill()
            self.process.wait()
        self._reader.join(10.0)
        self.conn.close()
