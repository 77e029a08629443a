"""Arm and tool moves of the manipulation process: travel, view, press, twist, lift.

Tool poses follow ``drivers.base``: the TCP is the tool's knob interface on its axis, the
camera looks down that axis from the TCP, and roll = pitch = 0 points the tool down. With
the tool pressed home the TCP sits on the brick's top surface, ``KNOB_HEIGHT_MM`` under the
target's knob tops, whether it picks that brick or presses a held one onto knobs below.

The camera sees the image axes turned with the tool: image +u is the tool's -y, +v its -x
(the tool's knob-pair axis appears vertical), so an offset measured in the image converts
to the robot frame through the tool's yaw (``image_to_robot``).
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass

from drivers.errors import DeviceFault, DeviceTimeoutError
from eif_exec.core.errors import EifError
from eif_exec.core.geometry import KNOB_HEIGHT_MM, Pose, tilted_about_tool_y, wrap_deg
from eif_exec.events import Offset
from eif_exec.executor.cell import Cell
from eif_exec.executor.config import MotionConfig
from eif_exec.program import RobotPose

PRESS_START_MM = 3.0
"""The press starts this far above seated: clear of the knobs (1.7 mm) with a margin."""
SAME_PLACE_MM = 1.0


def image_to_robot(offset_mm: tuple[float, float], tool_yaw_deg: float) -> tuple[float, float]:
    """Robot-frame (x, y) of a point seen ``offset_mm`` (image u, v; mm at the knob tops)
    from the image reference, for a tool pointing down at ``tool_yaw_deg``."""
    ou, ov = offset_mm
    tx, ty = -ov, -ou  # tool frame
    c, s = math.cos(math.radians(tool_yaw_deg)), math.sin(math.radians(tool_yaw_deg))
    return (c * tx - s * ty, s * tx + c * ty)


def target_pose(target: RobotPose, height_mm: float, offset: Offset | None = None) -> Pose:
    """The TCP ``height_mm`` above ``target`` (a surface point), corrected by ``offset``."""
    o = offset or Offset()
    return Pose(
        x_mm=target.x_mm + o.x_mm,
        y_mm=target.y_mm + o.y_mm,
        z_mm=target.z_mm + height_mm,
        roll_deg=target.roll_deg,
        pitch_deg=target.pitch_deg,
        yaw_deg=wrap_deg(target.yaw_deg + o.yaw_deg),
    )


def offset_between(nominal: Pose, actual: Pose) -> Offset:
    return Offset(
        x_mm=actual.x_mm - nominal.x_mm,
        y_mm=actual.y_mm - nominal.y_mm,
        yaw_deg=wrap_deg(actual.yaw_deg - nominal.yaw_deg),
    )


@dataclass(frozen=True)
class PressResult:
    """Where a press stopped (TCP z, robot frame) and the force there; ``contact`` is False
    when the tool went its whole way down without reaching the force."""

    z_mm: float
    force_n: float
    contact: bool
    seated_z_mm: float

    @property
    def high_mm(self) -> float:
        """How far above seated the press stopped (a tool standing on the knobs: ~1.7)."""
        return self.z_mm - self.seated_z_mm


class Motion:
    """The cell's moves with the job's travel height (``safe_z_mm``, robot frame). Before
    its first move the cell's pre-job checks run (``Cell.check_ready``): a cell that is not
    ready (local control, a safety stop, the speed slider at 0...) raises
    ``NotReadyError`` with what the operator must do, and nothing moves."""

    def __init__(self, cell: Cell, config: MotionConfig, safe_z_mm: float) -> None:
        self.cell = cell
        self.config = config
        self.safe_z_mm = safe_z_mm
        self._checked = False

    def move(self, pose: Pose, speed_mm_s: float | None = None) -> None:
        if not self._checked:
            self.cell.check_ready()
            self._checked = True
        self.cell.arm.move_linear(
            pose,
            speed_mm_s=speed_mm_s or self.config.speed_mm_s,
            accel_mm_s2=self.config.accel_mm_s2,
        )

    def travel_to(self, pose: Pose) -> None:
        """Go to ``pose`` by way of the travel height unless it is right above us."""
        here = self.cell.arm.tcp_pose()
        if math.hypot(pose.x_mm - here.x_mm, pose.y_mm - here.y_mm) > SAME_PLACE_MM:
            if here.z_mm < self.safe_z_mm:
                self.move(here.model_copy(update={"z_mm": self.safe_z_mm}))
            self.move(pose.model_copy(update={"z_mm": max(self.safe_z_mm, pose.z_mm)}))
        self.move(pose)

    def clear(self) -> None:
        """Lift straight up to the travel height (a safe point: clear of the structure)."""
        here = self.cell.arm.tcp_pose()
        if here.z_mm < self.safe_z_mm:
            self.move(here.model_copy(update={"z_mm": self.safe_z_mm}))

    def press(self, over: Pose, target: RobotPose, *, knobs: int = 2) -> PressResult:
        """Press down at ``over`` (x, y, yaw) onto ``target``'s knobs until the press force:
        ``press_force_n`` for a pair, ``press_force_single_n`` when the tool engages a single
        knob (``knobs`` 1, a 1x1).

        Two lines of defence: the controller runs the press (``Arm.press``) and stops it at
        the force on its own sensor, at ``press_overshoot_mm`` below seated, or when this
        process stops feeding its watchdog; here the tool's load cell is polled every
        ``force_poll_s`` and stops the arm if it reaches the force first. A tool that fails
        mid-press (no answer, garbage, a fault) stops the arm before the error goes on (the
        job then lifts clear), so nothing is left pressing."""
        seated = target.z_mm - KNOB_HEIGHT_MM
        start = over.model_copy(update={"z_mm": seated + PRESS_START_MM})
        self.move(start)
        cfg, arm = self.config, self.cell.arm
        limit = cfg.press_force_n if knobs == 2 else cfg.press_force_single_n
        arm.press(
            seated - cfg.press_overshoot_mm,
            force_n=limit,
            speed_mm_s=cfg.press_speed_mm_s,
            accel_mm_s2=cfg.accel_mm_s2,
            wait=False,
        )
        try:
            force, stopped_by_arm = self._watch_press(limit)
        except BaseException:
            with contextlib.suppress(EifError):
                arm.stop()
            raise
        contact = force >= limit
        if stopped_by_arm:
            stop = arm.wait_press()
            if stop.reason in ("watchdog", "revoked"):
                raise DeviceFault("arm", f"the controller stopped the press ({stop.reason})")
            contact = contact or stop.reason == "force"
        z = arm.tcp_pose().z_mm
        return PressResult(z, force, contact, seated)

    def _watch_press(self, limit_n: float) -> tuple[float, bool]:
        """Poll the tool while the controller presses: the last force read (N), and whether
        the controller stopped first (else the tool's reading reached ``limit_n`` and the
        arm was stopped here)."""
        cfg, arm, tool = self.config, self.cell.arm, self.cell.tool
        deadline = time.monotonic() + arm_timeout(cfg, PRESS_START_MM)
        force = tool.force_n()
        while force < limit_n:
            if not arm.is_moving():
                return tool.force_n(), True
            if time.monotonic() > deadline:
                arm.stop()
                raise DeviceTimeoutError("arm", "press did not finish")
            time.sleep(cfg.force_poll_s)
            force = tool.force_n()
        arm.stop()
        return force, False

    def twist(self) -> None:
        """Tilt the pressed tool and back: frees the brick under it, or releases the held one."""
        here = self.cell.arm.tcp_pose()
        self.move(
            tilted_about_tool_y(here, self.config.twist_deg), self.config.press_speed_mm_s * 4
        )
        self.move(here, self.config.press_speed_mm_s * 4)


def arm_timeout(config: MotionConfig, travel_mm: float) -> float:
    """A generous bound on a press's duration (wall clock, before any sim time scale)."""
    return 5.0 + 4 * (travel_mm + config.press_overshoot_mm) / config.press_speed_mm_s
