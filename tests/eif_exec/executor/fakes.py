"""In-process fake devices acting directly on a ``sim.world.World``: ``FakeArm``,
``FakeTool`` and ``FakeCamera`` implement ``drivers.base`` without sockets, peers or a time
scale, and ``fake_cell`` puts them in an executor ``Cell``. Each can be told to fail at
its Nth call (``fail``), so the executor's fault handling runs deterministically.

Tests only: production code never imports ``tests/``.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass
from typing import Literal

from drivers.base import Arm, Camera, Device, Frame, PressReason, PressStop, Tool, ToolStatus
from drivers.errors import (
    DeviceFault,
    DeviceNotConnectedError,
    DeviceTimeoutError,
    ProtectiveStopError,
    ProtocolError,
)
from drivers.tool.registers import CONTACT_THRESHOLD_N
from eif_exec.core.geometry import Pose, wrap_deg
from eif_exec.executor.cell import Cell
from eif_exec.executor.config import ExecutorConfig
from perception.camera import CameraConfig
from perception.pipeline import Perception
from sim.world import World
from sim.world_view import CameraOffError, render_world

FailureKind = Literal["timeout", "silent", "disconnect", "protective_stop", "stale"]
"""What a scheduled failure does, from the call it is scheduled at:

* ``timeout``: that one call raises ``DeviceTimeoutError``; the device then works again.
* ``silent``: the device stops answering: that call and every later one raise
  ``DeviceTimeoutError`` (at once: a fake does not wait out a timeout).
* ``disconnect``: the connection drops: ``DeviceNotConnectedError`` from then on, until
  ``connect()``.
* ``protective_stop`` (arm only): the controller stops the arm: ``ProtectiveStopError``,
  and every later move raises it too until ``unlock_protective_stop()``.
* ``stale`` (camera only): the stream freezes: ``capture`` keeps giving the last frame
  with its old stamp, so ``capture_after`` drops it and times out on its own
  (``FakeCamera.default_timeout_s``, wall clock, short).
"""


@dataclass(frozen=True)
class Failure:
    kind: FailureKind
    at: int
    """The 1-based number of the counted call that fails."""
    method: str | None = None
    """Count only this method's calls (``move_linear``, ``force_n``...); None: every call."""


class FakeDevice(Device):
    """The lifecycle and the failure schedule shared by the fakes.

    ``calls`` counts every call by method name (``connect``/``disconnect`` not included);
    ``fail`` schedules a ``Failure``. Connection state is the fake's own: the world does
    not know about it.
    """

    kinds: tuple[FailureKind, ...] = ("timeout", "silent", "disconnect")
    """The failure kinds this device can be told to fail with."""

    def __init__(self) -> None:
        self.connected = False
        self.calls: Counter[str] = Counter()
        self.failures: list[Failure] = []
        self.silent = False
        self.unreachable = False
        """Set by a test: ``connect`` is refused (a device that is gone, not just dropped)."""
        self.connects = 0

    def connect(self) -> None:
        self.connects += 1
        if self.unreachable:
            raise DeviceNotConnectedError(self.name, "connect refused (unreachable)")
        self.connected = True
        self.silent = False

    def disconnect(self) -> None:
        self.connected = False

    @property
    def is_connected(self) -> bool:
        return self.connected

    def fail(self, kind: FailureKind, *, at: int = 1, method: str | None = None) -> None:
        """Make the ``at``-th call (of ``method``, or of any method) fail as ``kind``."""
        if at < 1:
            raise ValueError("calls are counted from 1")
        if kind not in self.kinds:
            raise ValueError(f"{type(self).__name__} cannot fail as {kind!r}")
        self.failures.append(Failure(kind, at, method))

    def _call(self, method: str) -> None:
        """Count a call and raise what it must: not connected, silent, or a failure
        scheduled at this count."""
        self.calls[method] += 1
        self.calls["*"] += 1
        self.require_connected()
        if self.silent:
            raise DeviceTimeoutError(self.name, f"{method}: no answer (silent)")
        for f in self.failures:
            count = self.calls[f.method or "*"]
            if (f.method is None or f.method == method) and count == f.at:
                self._trigger(f, method)

    def _trigger(self, f: Failure, method: str) -> None:
        if f.kind == "timeout":
            raise DeviceTimeoutError(self.name, f"{method}: no answer (call {f.at})")
        if f.kind == "silent":
            self.silent = True
            raise DeviceTimeoutError(self.name, f"{method}: no answer (silent from call {f.at})")
        if f.kind == "disconnect":
            self.connected = False
            raise DeviceNotConnectedError(self.name, f"{method}: connection lost")


def _interpolate(a: Pose, b: Pose, step_mm: float, step_deg: float) -> list[Pose]:
    """Poses from ``a`` (excluded) to ``b`` (included) no more than ``step_mm`` and
    ``step_deg`` apart (linear in position and in each angle, yaw the short way round)."""
    dpos = math.dist((a.x_mm, a.y_mm, a.z_mm), (b.x_mm, b.y_mm, b.z_mm))
    dangles = (
        b.roll_deg - a.roll_deg,
        b.pitch_deg - a.pitch_deg,
        wrap_deg(b.yaw_deg - a.yaw_deg),
    )
    n = max(1, math.ceil(dpos / step_mm), *(math.ceil(abs(d) / step_deg) for d in dangles))
    out = []
    for i in range(1, n + 1):
        f = i / n
        out.append(
            Pose(
                x_mm=a.x_mm + f * (b.x_mm - a.x_mm),
                y_mm=a.y_mm + f * (b.y_mm - a.y_mm),
                z_mm=a.z_mm + f * (b.z_mm - a.z_mm),
                roll_deg=a.roll_deg + f * dangles[0],
                pitch_deg=a.pitch_deg + f * dangles[1],
                yaw_deg=wrap_deg(a.yaw_deg + f * dangles[2]),
            )
        )
    out[-1] = b  # land exactly where asked
    return out


class FakeArm(FakeDevice, Arm):
    """An arm whose TCP is the world's (``World.set_tcp``), moved in steps.

    A waited move walks the whole line at once in steps of ``step_mm``/``step_deg`` (so
    the contact physics sees the way, a twist's tilt included). A move with ``wait=False``
    advances ``poll_step_mm`` per ``is_moving()`` call: the executor's press polls
    ``is_moving`` once per force reading, so it sees the force rise step by step and its
    ``stop()`` holds the arm where the force was reached. ``wait_motion`` walks the rest.

    Like the controller, the arm stops itself (``ProtectiveStopError`` from a waited move;
    ``is_moving`` just turns False) when the load cell exceeds ``force_limit_n``.
    """

    kinds = (*FakeDevice.kinds, "protective_stop")

    def __init__(
        self,
        world: World,
        *,
        step_mm: float = 2.0,
        step_deg: float = 1.0,
        poll_step_mm: float = 0.05,
        force_limit_n: float = 150.0,
    ) -> None:
        super().__init__()
        self.world = world
        self.step_mm, self.step_deg, self.poll_step_mm = step_mm, step_deg, poll_step_mm
        self.force_limit_n = force_limit_n
        self.protective_stopped = False
        self.moves: list[Pose] = []
        """Every target ``move_linear`` took, in order."""
        self._pending: list[Pose] = []
        self._press: tuple[float, float] | None = None
        """The running press: (bottom z, force limit)."""
        self.press_stop: PressStop | None = None

    def _trigger(self, f: Failure, method: str) -> None:
        if f.kind == "protective_stop":
            self._protective_stop()
            raise ProtectiveStopError(self.name, f"protective stop ({method}, call {f.at})")
        super()._trigger(f, method)

    def _protective_stop(self) -> None:
        self.protective_stopped = True
        self._pending = []

    def unlock_protective_stop(self) -> None:
        self.protective_stopped = False

    def _check_ready(self) -> None:
        if self.protective_stopped:
            raise ProtectiveStopError(self.name, "protective stop")

    def _step_to(self, pose: Pose) -> bool:
        """Put the TCP at ``pose``; False (and stopped) if that overloads the load cell."""
        self.world.set_tcp(pose)
        if self.world.force_n() > self.force_limit_n:
            self._protective_stop()
            return False
        return True

    def move_linear(
        self,
        pose: Pose,
        *,
        speed_mm_s: float | None = None,
        accel_mm_s2: float | None = None,
        wait: bool = True,
        timeout_s: float | None = None,
    ) -> None:
        self._call("move_linear")
        self._check_ready()
        if (speed_mm_s is not None and speed_mm_s <= 0) or (
            accel_mm_s2 is not None and accel_mm_s2 <= 0
        ):
            raise ValueError("speed and acceleration must be positive")
        self.moves.append(pose)
        here = self.world.tcp()
        if not wait:  # superseding whatever was pending, as a new controller program does
            self._pending = _interpolate(here, pose, self.poll_step_mm, self.step_deg)
            return
        self._pending = []
        for p in _interpolate(here, pose, self.step_mm, self.step_deg):
            if not self._step_to(p):
                raise ProtectiveStopError(self.name, "protective stop: force limit")

    def wait_motion(self, timeout_s: float | None = None) -> None:
        self._call("wait_motion")
        self._check_ready()
        while self._pending:
            if not self._step_to(self._pending.pop(0)):
                raise ProtectiveStopError(self.name, "protective stop: force limit")

    def is_moving(self) -> bool:
        self._call("is_moving")
        if self._press is not None:
            return self._press_step()
        if self._pending:
            self._step_to(self._pending.pop(0))
        return bool(self._pending)

    def stop(self) -> None:
        self._call("stop")
        self._pending = []
        self._end_press("revoked")

    def tcp_pose(self) -> Pose:
        self._call("tcp_pose")
        return self.world.tcp()

    # -- the press the controller runs (``Arm.press``) ------------------------------------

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
        """Down ``poll_step_mm`` per ``is_moving()`` call (all at once with ``wait``),
        stopping at ``force_n`` on the world's load cell or at ``bottom_z_mm``."""
        self._call("press")
        self._check_ready()
        if speed_mm_s <= 0:
            raise ValueError("speed must be positive")
        self._pending = []
        self._press = (bottom_z_mm, force_n)
        self.press_stop = None
        return self.wait_press() if wait else None

    def _press_step(self) -> bool:
        """One step of the running press; False once it has stopped."""
        if self._press is None:
            return False
        bottom, limit = self._press
        here = self.world.tcp()
        if self.world.force_n() >= limit:
            self._end_press("force")
            return False
        if here.z_mm <= bottom:
            self._end_press("bottom")
            return False
        z = max(bottom, here.z_mm - self.poll_step_mm)
        if not self._step_to(here.model_copy(update={"z_mm": z})):
            self._end_press("force")
            return False
        return True

    def _end_press(self, reason: PressReason) -> None:
        if self._press is not None:
            self._press = None
            self.press_stop = PressStop(reason, self.world.tcp(), self.world.force_n())

    def wait_press(self, timeout_s: float | None = None) -> PressStop:
        self._call("wait_press")
        while self._press_step():
            pass
        if self.press_stop is None:
            raise ValueError("no press was started")
        return self.press_stop

    def abort(self) -> bool:
        self._pending = []
        self._end_press("revoked")
        return self.connected and not self.silent

    def responsive(self) -> bool:
        return self.connected and not self.silent


class FakeTool(FakeDevice, Tool):
    """The EiF tool's registers and load cell, read from and written to the world
    (``World.tool``, ``World.force_n``): the state the Modbus and CANopen peers serve."""

    def __init__(self, world: World) -> None:
        super().__init__()
        self.world = world

    def set_led(self, on: bool, brightness_pct: int = 100) -> None:
        self._call("set_led")
        if not 0 <= brightness_pct <= 100:
            # the device's answer to an out-of-range write (Modbus exception 3)
            raise DeviceFault(self.name, f"brightness {brightness_pct} out of range", 3)
        with self.world.lock:
            self.world.tool.led_on = on
            self.world.tool.led_brightness_pct = brightness_pct

    def set_camera_power(self, on: bool) -> None:
        self._call("set_camera_power")
        with self.world.lock:
            self.world.tool.camera_on = on

    def status(self) -> ToolStatus:
        self._call("status")
        with self.world.lock:
            t, force = self.world.tool, self.world.force_n()
            return ToolStatus(
                ready=not t.fault,
                led_on=t.led_on,
                led_brightness_pct=t.led_brightness_pct,
                camera_on=t.camera_on,
                contact=force >= CONTACT_THRESHOLD_N,
                fault=t.fault,
                fault_code=t.fault_code,
                force_n=force,
                firmware=".".join(str(part) for part in t.firmware),
            )

    def force_n(self) -> float:
        self._call("force_n")
        return self.world.force_n()

    def clear_fault(self) -> None:
        self._call("clear_fault")
        with self.world.lock:
            self.world.tool.fault_code = 0


class FakeCamera(FakeDevice, Camera):
    """The endoscope: ``sim.world_view.render_world`` from the true TCP, at the camera
    config's resolution, stamped ``time.time_ns()`` (strictly increasing, so a frame taken
    after a move always counts as fresh). With the tool's camera powered off there is no
    frame: ``ProtocolError``, as the HTTP camera reports the peer's error answer."""

    default_timeout_s = 0.05  # only a "stale" failure waits it out
    kinds = (*FakeDevice.kinds, "stale")

    def __init__(self, world: World, config: CameraConfig) -> None:
        super().__init__()
        self.world, self.config = world, config
        self.frames = 0
        self._last: Frame | None = None
        self._stale = False

    def _trigger(self, f: Failure, method: str) -> None:
        if f.kind == "stale":
            self._stale = True
            return
        super()._trigger(f, method)

    def connect(self) -> None:
        super().connect()
        self._stale = False  # a new connection streams fresh frames again

    def capture(self, *, timeout_s: float | None = None) -> Frame:
        self._call("capture")
        if self._stale and self._last is not None:
            return self._last
        try:
            image = render_world(self.world, self.config, self.frames + 1)
        except CameraOffError as exc:
            raise ProtocolError(self.name, str(exc)) from exc
        self.frames += 1
        last_t = self._last.t_ns if self._last is not None else 0
        self._last = Frame(image, max(time.time_ns(), last_t + 1), self.frames)
        return self._last


_PERCEPTION: dict[str, Perception] = {}


def perception_for(config: CameraConfig) -> Perception:
    """One ``Perception`` per camera config, shared by the tests: loading the segmenter's
    model costs more than the frames of a one-brick job (it keeps no state per frame)."""
    key = config.model_dump_json()
    if key not in _PERCEPTION:
        _PERCEPTION[key] = Perception(config)
    return _PERCEPTION[key]


def fake_cell(
    world: World,
    *,
    camera_config: CameraConfig | None = None,
    executor: ExecutorConfig | None = None,
    arm: FakeArm | None = None,
    tool: FakeTool | None = None,
    camera: FakeCamera | None = None,
    name: str = "fake cell",
) -> Cell:
    """A cell of fakes on ``world`` (not yet connected), calibrated to the plates' nominal
    poses (what a cell config would say; the world's true poses carry the error). Pass
    your own fakes to schedule their failures."""
    cam_config = camera_config or CameraConfig()
    return Cell(
        name=name,
        arm=arm or FakeArm(world),
        tool=tool or FakeTool(world),
        camera=camera or FakeCamera(world, cam_config),
        perception=perception_for(cam_config),
        board=world.plates["board"].nominal,
        stock=world.plates["stock"].nominal,
        executor=executor or ExecutorConfig(),
        device_types={"arm": "fake", "tool": "fake", "camera": "fake"},
    )
