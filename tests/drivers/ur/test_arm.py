"""UrArm against the simulated controller over real sockets on 127.0.0.1."""

from __future__ import annotations

import math
import socket
import threading
import time

import pytest

from drivers.errors import (
    DeviceFault,
    DeviceNotConnectedError,
    DeviceTimeoutError,
    ProtectiveStopError,
)
from drivers.ur.arm import UrArm
from drivers.ur.states import RobotMode, RuntimeState, SafetyStatus
from eif_exec.core.geometry import Pose

from .conftest import Cell

TARGET = Pose(x_mm=120.0, y_mm=-40.0, z_mm=150.0, roll_deg=-5.0, pitch_deg=10.0, yaw_deg=30.0)
FAR = Pose(x_mm=400.0, y_mm=0.0, z_mm=200.0)  # 400 mm at 20 mm/s: 20 s sim, 1 s wall
SLOW_MM_S = 20.0


def assert_pose_close(a: Pose, b: Pose, tol: float = 1e-6) -> None:
    for name in ("x_mm", "y_mm", "z_mm", "roll_deg", "pitch_deg", "yaw_deg"):
        assert math.isclose(getattr(a, name), getattr(b, name), abs_tol=tol), (name, a, b)


def wait_until(cond: object, timeout_s: float = 2.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():  # type: ignore[operator]
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.005)


def test_connect_powers_on_and_reads_pose(cell: Cell) -> None:
    initial = cell.server.robot_mode
    assert initial == RobotMode.POWER_OFF
    with UrArm(cell.config()) as arm:
        assert arm.is_connected
        assert cell.server.robot_mode == RobotMode.RUNNING
        assert arm.controller_version is not None
        assert arm.controller_version.major == 5
        assert_pose_close(arm.tcp_pose(), cell.world.tcp())
        assert arm.dashboard("robotmode") == "Robotmode: RUNNING"
        assert not arm.is_moving()
    assert not arm.is_connected


def test_move_and_read_pose(arm: UrArm, cell: Cell) -> None:
    arm.move_linear(TARGET)
    assert not arm.is_moving()
    assert_pose_close(cell.world.tcp(), TARGET)
    assert_pose_close(arm.tcp_pose(), TARGET)
    arm.move_linear(Pose(z_mm=250.0), speed_mm_s=200.0, accel_mm_s2=1000.0)
    assert_pose_close(arm.tcp_pose(), Pose(z_mm=250.0))


def test_wait_false_then_wait_motion(arm: UrArm, cell: Cell) -> None:
    arm.move_linear(TARGET, wait=False)
    arm.wait_motion(timeout_s=5.0)
    assert_pose_close(arm.tcp_pose(), TARGET)
    arm.wait_motion()  # nothing pending: returns at once


def test_wait_false_then_stop(arm: UrArm, cell: Cell) -> None:
    start = arm.tcp_pose()
    arm.move_linear(FAR, speed_mm_s=SLOW_MM_S, wait=False)
    assert arm.is_moving()
    wait_until(lambda: arm.tcp_pose().x_mm > 5.0)
    arm.stop()
    assert not arm.is_moving()
    held = cell.world.tcp()
    assert start.x_mm < held.x_mm < FAR.x_mm
    time.sleep(0.05)
    assert cell.world.tcp() == held  # still
    arm.wait_motion()  # the stopped move is no longer pending
    arm.stop()  # idle: harmless


def test_motion_timeout_stops_the_arm(arm: UrArm, cell: Cell) -> None:
    with pytest.raises(DeviceTimeoutError, match="did not complete"):
        arm.move_linear(FAR, speed_mm_s=SLOW_MM_S, timeout_s=0.1)
    assert not arm.is_moving()
    assert cell.world.tcp().x_mm < FAR.x_mm
    arm.move_linear(TARGET)  # usable afterwards
    assert_pose_close(arm.tcp_pose(), TARGET)


def test_protective_stop_during_move_then_unlock(arm: UrArm, cell: Cell) -> None:
    def stop_once_moving() -> None:  # by the motion, not a delay: a loaded machine is slow
        deadline = time.monotonic() + 30.0
        while cell.world.tcp().x_mm <= 5.0 and time.monotonic() < deadline:
            time.sleep(0.001)
        cell.loop.call_soon(cell.server.protective_stop)

    stopper = threading.Thread(target=stop_once_moving, daemon=True)
    stopper.start()
    with pytest.raises(ProtectiveStopError) as info:
        arm.move_linear(FAR, speed_mm_s=SLOW_MM_S, timeout_s=30.0)
    stopper.join()
    assert info.value.code == SafetyStatus.PROTECTIVE_STOP
    stopped_at = cell.world.tcp()
    assert 0.0 < stopped_at.x_mm < FAR.x_mm
    assert cell.server.runtime_state == RuntimeState.STOPPED
    with pytest.raises(ProtectiveStopError):
        arm.move_linear(TARGET)  # refused until unlocked
    arm.unlock_protective_stop()
    assert cell.server.safety_status == SafetyStatus.NORMAL
    arm.move_linear(TARGET)
    assert_pose_close(arm.tcp_pose(), TARGET)


def test_force_over_limit_is_a_protective_stop(arm: UrArm, cell: Cell) -> None:
    arm.move_linear(FAR, speed_mm_s=SLOW_MM_S, wait=False)
    wait_until(lambda: arm.tcp_pose().x_mm > 5.0)
    with cell.world.lock:
        cell.world.force = cell.server.force_limit_n + 1.0
    with pytest.raises(ProtectiveStopError):
        arm.wait_motion(timeout_s=5.0)
    assert not arm.is_moving()
    with cell.world.lock:
        cell.world.force = 0.0
    arm.unlock_protective_stop()
    arm.move_linear(TARGET)


def test_connection_refused(cell: Cell) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free_port = s.getsockname()[1]
    services = r"refused the connection .*Settings > Security > Services"
    arm = UrArm(cell.config(dashboard_port=free_port))
    with pytest.raises(
        DeviceNotConnectedError, match=f"Dashboard 127.0.0.1:{free_port} {services}"
    ):
        arm.connect()
    arm = UrArm(cell.config(rtde_port=free_port))
    with pytest.raises(DeviceNotConnectedError, match=f"RTDE 127.0.0.1:{free_port} {services}"):
        arm.connect()
    arm = UrArm(cell.config(primary_port=free_port))
    with pytest.raises(DeviceNotConnectedError, match=f"primary 127.0.0.1:{free_port} {services}"):
        arm.connect()
    assert not arm.is_connected


def test_calls_need_a_connection(cell: Cell) -> None:
    arm = UrArm(cell.config())
    with pytest.raises(DeviceNotConnectedError):
        arm.tcp_pose()
    with pytest.raises(DeviceNotConnectedError):
        arm.move_linear(TARGET)
    arm.disconnect()  # idempotent, also when never connected


def test_server_drops_the_connection_mid_move(arm: UrArm, cell: Cell) -> None:
    arm.move_linear(FAR, speed_mm_s=SLOW_MM_S, wait=False)
    cell.server.drop_connections()
    with pytest.raises(DeviceNotConnectedError):
        arm.wait_motion(timeout_s=5.0)
    assert not arm.is_connected
    with pytest.raises(DeviceNotConnectedError):
        arm.tcp_pose()
    arm.disconnect()
    arm.connect()  # the listeners are still there: reconnect and carry on
    arm.stop()
    arm.move_linear(TARGET)
    assert_pose_close(arm.tcp_pose(), TARGET)


def test_move_refused_while_not_running(cell: Cell) -> None:
    with UrArm(cell.config(power_on_on_connect=False)) as arm:
        with pytest.raises(DeviceFault, match="not running"):
            arm.move_linear(TARGET)
        arm.ensure_ready()
        arm.move_linear(TARGET)


def test_a_program_refused_in_a_protective_stop_is_a_protective_stop(
    arm: UrArm, cell: Cell
) -> None:
    """The stop lands between the driver's last look at the state and its program: the
    controller refuses the program, and the driver says why (a ProtectiveStopError, which
    the recovery knows), not only that it was refused."""
    from drivers.ur.script import guarded_move_program, pose_to_ur

    arm.move_linear(TARGET)
    stopped = threading.Event()

    def stop() -> None:
        cell.server.protective_stop()
        stopped.set()

    cell.loop.call_soon(stop)
    assert stopped.wait(30.0)
    target, regs = pose_to_ur(FAR), arm.registers
    pid, seen = arm._send_program(  # as move_linear does, past its own look at the state
        lambda i: guarded_move_program(i, target, 0.5, 0.05, regs), move=True
    )
    with pytest.raises(ProtectiveStopError, match="protective stop"):
        arm._await_start(pid, seen)
    # it was the controller's refusal: its runtime exception comes on the primary interface,
    # which may be read after the RTDE state that already said "protective stop"
    deadline = time.monotonic() + 30.0
    while len(arm.runtime_exceptions) <= seen and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(arm.runtime_exceptions) > seen
    arm.unlock_protective_stop()
    arm.move_linear(TARGET)


def test_refused_program_is_a_device_fault(arm: UrArm, cell: Cell) -> None:
    # the driver never sends such a program; this exercises its refusal path
    pid, seen = arm._send_program(lambda i: 'popup("hello")\n', move=False)
    with pytest.raises(DeviceFault, match="unsupported statement"):
        arm._await_start(pid, seen)
    assert arm.runtime_exceptions[-1].line == 1
    arm.move_linear(TARGET)  # the connection is fine


def test_dashboard_stop_aborts_the_wait(arm: UrArm, cell: Cell) -> None:
    arm.move_linear(FAR, speed_mm_s=SLOW_MM_S, wait=False)
    assert arm.dashboard("stop") == "Stopped"
    with pytest.raises(DeviceFault, match="stopped before its end"):
        arm.wait_motion(timeout_s=5.0)


def test_reconnect_uses_fresh_ids(cell: Cell) -> None:
    done = cell.config().done_register
    with UrArm(cell.config()) as arm:
        arm.move_linear(TARGET)
    first = cell.server.output_int_register(done)
    with UrArm(cell.config()) as arm:
        arm.move_linear(Pose(z_mm=180.0))
    assert cell.server.output_int_register(done) > first


@pytest.mark.parametrize("frequency_hz", [125.0, 50.0])
def test_driver_receives_the_requested_rate(cell: Cell, frequency_hz: float) -> None:
    with UrArm(cell.config(rtde_frequency_hz=frequency_hz)) as arm:
        start, t0 = arm.packages_received, time.monotonic()
        time.sleep(0.3)
        got = (arm.packages_received - start) / (time.monotonic() - t0)
    assert 0.5 < got / frequency_hz < 1.5  # generous: a loaded machine may skip some


def test_driver_leaves_the_fieldbus_registers_alone(cell: Cell) -> None:
    """Registers 0-23 belong to the fieldbuses and PLCs on a real controller: by default the
    driver's programs write and its watchdog feeds only the upper range (24-47)."""
    with UrArm(cell.config()) as arm:
        arm.move_linear(TARGET)
        assert cell.server.output_int_register(24) != 0  # the done register
    assert all(cell.server.output_int_register(i) == 0 for i in range(24))
    written = [name for name in cell.server.inputs if name.startswith("input_int_register_")]
    assert written
    assert all(int(name.rsplit("_", 1)[1]) >= 24 for name in written)
