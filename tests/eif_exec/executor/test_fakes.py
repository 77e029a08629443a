"""The fake devices keep the contracts of ``drivers.base`` the unit tests rely on: not
connected, the failure schedule, a move's steps, a fresh frame after a move."""

from __future__ import annotations

import time

import pytest

from drivers.errors import DeviceNotConnectedError, DeviceTimeoutError, ProtectiveStopError
from eif_exec.core.geometry import Pose
from perception.camera import CameraConfig
from sim.cell import empty_world
from tests.eif_exec.executor.fakes import FakeArm, FakeCamera, FakeTool


def test_a_fake_that_is_not_connected_refuses_every_call() -> None:
    world = empty_world()
    arm, tool = FakeArm(world), FakeTool(world)
    with pytest.raises(DeviceNotConnectedError):
        arm.tcp_pose()
    with pytest.raises(DeviceNotConnectedError):
        tool.force_n()
    with arm, tool:
        assert arm.tcp_pose() == world.tcp()
        assert tool.force_n() == 0.0
    assert not arm.is_connected
    assert not tool.is_connected


def test_a_timeout_fails_one_call_and_silence_every_later_one() -> None:
    with FakeTool(empty_world()) as tool:
        tool.fail("timeout", at=2, method="force_n")
        tool.fail("silent", at=4)  # the 4th call of any method
        tool.force_n()
        with pytest.raises(DeviceTimeoutError):
            tool.force_n()
        tool.status()
        with pytest.raises(DeviceTimeoutError):
            tool.force_n()
        with pytest.raises(DeviceTimeoutError):
            tool.set_led(True)
        tool.disconnect()
        tool.connect()  # a reconnect ends the silence
        assert tool.status().ready


def test_a_dropped_connection_lasts_until_connect() -> None:
    with FakeArm(empty_world()) as arm:
        arm.fail("disconnect", at=1, method="tcp_pose")
        with pytest.raises(DeviceNotConnectedError):
            arm.tcp_pose()
        assert not arm.is_connected
        with pytest.raises(DeviceNotConnectedError):
            arm.move_linear(Pose(z_mm=100.0))
        arm.connect()
        arm.move_linear(Pose(z_mm=100.0))


def test_a_protective_stop_refuses_moves_until_unlocked() -> None:
    world = empty_world()
    with FakeArm(world) as arm:
        arm.fail("protective_stop", at=1, method="move_linear")
        with pytest.raises(ProtectiveStopError):
            arm.move_linear(Pose(z_mm=100.0))
        with pytest.raises(ProtectiveStopError):
            arm.move_linear(Pose(z_mm=100.0))
        assert world.tcp().z_mm == 200.0  # it did not move
        arm.unlock_protective_stop()
        arm.move_linear(Pose(z_mm=100.0))
        assert world.tcp().z_mm == 100.0


def test_a_move_without_wait_advances_one_step_per_poll() -> None:
    world = empty_world()
    with FakeArm(world, poll_step_mm=1.0) as arm:
        arm.move_linear(Pose(z_mm=195.0), wait=False)
        assert world.tcp().z_mm == 200.0
        assert arm.is_moving()
        assert world.tcp().z_mm == pytest.approx(199.0)
        arm.stop()
        assert not arm.is_moving()
        assert world.tcp().z_mm == pytest.approx(199.0)
        arm.move_linear(Pose(z_mm=195.0), wait=False)
        arm.wait_motion()
        assert world.tcp().z_mm == 195.0


def test_a_frozen_camera_gives_no_fresh_frame() -> None:
    config = CameraConfig()
    with FakeCamera(empty_world(), config) as camera:
        first = camera.capture_after(time.time_ns())
        assert first.image.shape == (config.intrinsics.height, config.intrinsics.width, 3)
        assert camera.capture().t_ns > first.t_ns
        camera.fail("stale", at=camera.calls["capture"] + 1, method="capture")
        with pytest.raises(DeviceTimeoutError, match="no fresh frame"):
            camera.capture_after(time.time_ns())


def test_a_failure_a_device_cannot_have_is_refused_when_scheduled() -> None:
    with pytest.raises(ValueError, match="cannot fail as 'stale'"):
        FakeTool(empty_world()).fail("stale")
    with pytest.raises(ValueError, match="cannot fail as 'protective_stop'"):
        FakeCamera(empty_world(), CameraConfig()).fail("protective_stop")
