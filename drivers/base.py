"""The hardware roles: ``Arm``, ``Tool`` and ``Camera``, with one lifecycle.

Every backend is a ``Device``: ``connect()``, ``disconnect()``, ``is_connected`` and use as a
context manager. Calls on a device that is not connected raise
``DeviceNotConnectedError``; every call has a timeout and raises ``DeviceTimeoutError``
rather than block. The interfaces are synchronous (the executor runs in its own thread);
a backend built on asyncio (pymodbus) keeps its event loop to itself.

Poses are ``eif_exec.core.geometry.Pose`` in the robot base frame, mm and degrees: the tool
centre point (TCP) is the tool's knob interface on its axis; roll = pitch = 0 points the
tool straight down (its camera looks along -z of the base) and yaw is the direction of
the tool's knob-pair axis. Backends convert at their edge (UR: metres, rotation vectors).
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass, field
from types import TracebackType
from typing import Literal, Self

import numpy as np
import numpy.typing as npt

from drivers.errors import DeviceNotConnectedError, DeviceTimeoutError, ToolFault
from eif_exec.core.geometry import Pose


class Device(abc.ABC):
    """Lifecycle shared by every backend. ``name`` appears in every error it raises."""

    name: str = "device"

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the connection; raises ``DeviceError`` (refused, timeout) on failure."""

    @abc.abstractmethod
    def disconnect(self) -> None:
        """Close the connection and release every thread, task and socket. Idempotent."""

    @property
    @abc.abstractmethod
    def is_connected(self) -> bool: ...

    def require_connected(self) -> None:
        if not self.is_connected:
            raise DeviceNotConnectedError(self.name, "not connected")

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.disconnect()


PressReason = Literal["force", "bottom", "watchdog", "revoked"]


@dataclass(frozen=True)
class PressStop:
    """Where and why a controller's press stopped (``Arm.press``): ``reason``, the TCP
    ``pose`` there (base frame, mm and degrees) and the controller's own force reading
    ``force_n`` (newtons, the norm of its TCP force)."""

    reason: PressReason
    pose: Pose
    force_n: float


@dataclass(frozen=True)
class Check:
    """One pre-job check of a device: ``name`` (what was checked), ``ok``, ``detail`` (what
    was found) and, when not ok, ``action``: what the operator must do about it."""

    name: str
    ok: bool
    detail: str
    action: str | None = None


@dataclass(frozen=True)
class PathPoint:
    """A waypoint of ``Arm.move_path``: the TCP straight to ``pose`` at ``speed_mm_s`` and
    ``accel_mm_s2``, then on to the next without stopping, through a corner rounded within
    ``blend_mm`` of ``pose`` (0: at rest there)."""

    pose: Pose
    speed_mm_s: float
    accel_mm_s2: float
    blend_mm: float = 0.0


class Arm(Device):
    """A robot arm that moves its TCP linearly and reports where it is."""

    name = "arm"
    blends = False
    """Whether ``move_path`` blends its corners (else it stops at each waypoint)."""

    @abc.abstractmethod
    def move_linear(
        self,
        pose: Pose,
        *,
        speed_mm_s: float | None = None,
        accel_mm_s2: float | None = None,
        wait: bool = True,
        timeout_s: float | None = None,
    ) -> None:
        """Move the TCP in a straight line to ``pose``. With ``wait`` (the default) return
        when the arm reports the move complete; otherwise return once the controller took
        it, and follow with ``wait_motion`` (or ``stop``). ``ProtectiveStopError`` if the
        controller stops the arm, ``DeviceTimeoutError`` if the move outlasts the timeout."""

    def move_path(
        self, points: list[PathPoint], *, wait: bool = True, timeout_s: float | None = None
    ) -> None:
        """Move the TCP along straight lines through ``points``, each corner blended by its
        ``blend_mm`` (the last point's is 0: the path ends at rest there), as one watched
        motion: errors as ``move_linear``, and a fault anywhere on the path stops the arm.
        This default, for an arm that cannot blend (``blends`` False), moves to each point
        in turn with ``move_linear``, stopping at each."""
        for i, p in enumerate(points):
            last = i == len(points) - 1
            self.move_linear(
                p.pose, speed_mm_s=p.speed_mm_s, accel_mm_s2=p.accel_mm_s2,
                wait=wait or not last, timeout_s=timeout_s,
            )  # fmt: skip

    @abc.abstractmethod
    def wait_motion(self, timeout_s: float | None = None) -> None:
        """Block until the last move completes (see ``move_linear``)."""

    @abc.abstractmethod
    def is_moving(self) -> bool:
        """Whether the last move is still running."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Decelerate and stop the current move (if any); returns once the arm is still."""

    @abc.abstractmethod
    def tcp_pose(self) -> Pose:
        """The TCP's current pose, as the controller last reported it."""

    @abc.abstractmethod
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
        """Press straight down (base -z, the tool's current x, y and orientation) at
        ``speed_mm_s`` until the controller's own force sensor reads ``force_n`` newtons
        (reason ``force``) or the TCP reaches ``bottom_z_mm`` (``bottom``). The limit is
        enforced on the controller, every control cycle, whatever this process does; it
        also stops the press if this process stops feeding its watchdog (``watchdog``: it
        then lifts a little off the contact) or gave up on it (``revoked``, by ``stop`` or
        ``abort``). Once stopped the arm holds there until the next motion. With ``wait``
        return the ``PressStop``; otherwise return None once the controller took it, and
        follow with ``wait_press`` (or ``stop``). Errors as ``move_linear``."""

    def preflight(self, *, set_payload: bool = True) -> list[Check]:
        """The checks to pass before a job moves the arm (none by default); each failed
        one says what the operator must do. Never moves the arm; without ``set_payload``
        it sends the controller nothing (a status page may run it while a job runs)."""
        return []

    def recover(self) -> list[str]:
        """Bring the arm's controller back after a stop as its maker requires (a UR: unlock
        a protective stop 5 s after it, power on, release the brakes); what was done. A
        stop only the operator may clear raises ``NotReadyError`` saying what to do. The
        default does nothing."""
        return []

    def check_state(self) -> None:
        """Raise the ``DeviceError`` that says why the arm could not move now (a protective
        stop, not running, a lost connection), from what its controller last reported;
        nothing if it could. Sends nothing (cheap enough for every poll of a watched
        motion). The default checks the connection."""
        self.require_connected()

    def tcp_force_n(self) -> float | None:
        """The controller's own TCP force reading (N, the norm of its force), as it last
        reported it; None where the arm has no such reading (the default)."""
        return None

    def heartbeat(self) -> None:
        """Say that the caller (the executor's step loop) is working. An arm whose
        controller watches a watchdog (``UrArm``) stops feeding it, so stops every motion,
        once its caller has neither called this nor waited on a motion for its liveness
        window: a hung step loop stops the arm, even in a process that lives on. The
        default does nothing."""

    def stand(
        self, *, away_mm: float, after_s: float, speed_mm_s: float, accel_mm_s2: float
    ) -> None:
        """Hold still where the TCP is (at rest), watched on the controller: should this
        process stop feeding its watchdog (it died, hung, or its link went quiet), the
        controller itself moves the TCP ``away_mm`` along base z (negative: down) once
        ``after_s`` controller seconds beyond its watchdog period have passed; ``stop``,
        ``abort`` or the next motion ends the watch. A support arm's pusher holds so
        (``eif_exec.executor.support``). The default does nothing (an arm whose controller
        watches no watchdog)."""

    def state_age_s(self) -> float | None:
        """Wall seconds since the controller last reported its state (a frozen controller,
        a silent link: it grows); None where the arm does not know (the default)."""
        return None

    @abc.abstractmethod
    def wait_press(self, timeout_s: float | None = None) -> PressStop:
        """Block until the press started with ``press(wait=False)`` stops; its stop."""

    @abc.abstractmethod
    def abort(self) -> bool:
        """Stop whatever the arm is doing and make sure no motion sent so far runs later
        (on a device error, before the job reports its end). Never raises; True if the
        controller confirmed, False if it could not be reached."""

    @abc.abstractmethod
    def responsive(self) -> bool:
        """Whether the controller is known to be working now (fresh state since the last
        ``abort`` and an answer to a request): only then may recovery motion be sent.
        Never raises."""


@dataclass(frozen=True)
class ToolStatus:
    """One reading of the EiF tool's status block."""

    ready: bool
    led_on: bool
    led_brightness_pct: int
    camera_on: bool
    contact: bool
    fault: bool
    fault_code: int
    force_n: float
    firmware: str


class Tool(Device):
    """The EiF tool: LED ring, endoscope camera power and the load cell."""

    name = "tool"

    @abc.abstractmethod
    def set_led(self, on: bool, brightness_pct: int = 100) -> None:
        """Switch the LED ring and set its brightness (0-100 %)."""

    @abc.abstractmethod
    def set_camera_power(self, on: bool) -> None: ...

    @abc.abstractmethod
    def status(self) -> ToolStatus:
        """Read the whole status block; ``ToolFault`` is *not* raised here (see ``check``)."""

    @abc.abstractmethod
    def force_n(self) -> float:
        """The load cell's force along the tool axis in newtons (pressing is positive)."""

    @abc.abstractmethod
    def clear_fault(self) -> None: ...

    def check(self) -> ToolStatus:
        """The status, raising ``ToolFault`` with the fault code if the tool reports one."""
        status = self.status()
        if status.fault:
            raise ToolFault(self.name, f"tool fault {status.fault_code}", status.fault_code)
        return status


Image = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class Frame:
    """One camera frame: BGR pixels, when it was captured and a sequence number.

    ``t_ns`` is ``time.time_ns()`` at capture (the device's own stamp where it gives one),
    comparable with the time a move ended, so a caller can refuse a frame older than it.
    """

    image: Image
    t_ns: int
    seq: int = 0
    meta: dict[str, str] = field(default_factory=dict)


class Camera(Device):
    """A camera that gives BGR frames."""

    name = "camera"
    default_timeout_s: float = 2.0

    @abc.abstractmethod
    def capture(self, *, timeout_s: float | None = None) -> Frame:
        """The next frame."""

    def capture_after(self, t_ns: int, *, timeout_s: float | None = None) -> Frame:
        """A frame captured at or after ``t_ns``: stale buffered frames (taken before a
        move ended) are read and dropped. ``DeviceTimeoutError`` if none comes in time."""
        limit = timeout_s if timeout_s is not None else self.default_timeout_s
        deadline = time.monotonic() + limit
        while True:
            frame = self.capture(timeout_s=max(deadline - time.monotonic(), 1e-3))
            if frame.t_ns >= t_ns:
                return frame
            if time.monotonic() >= deadline:
                raise DeviceTimeoutError(self.name, f"no fresh frame within {limit:g} s")
