"""The camera's view of the world: where a pair appears as the tool moves and turns."""

from __future__ import annotations

import numpy as np
import pytest

from eif_exec.compiler import compile_plan
from eif_exec.core.geometry import Pose
from eif_exec.plan.expand import resolve
from eif_exec.plan.loader import load_plan_file
from perception.camera import CameraConfig
from sim.eif_render import render
from sim.populate import world_from_plan
from sim.world import Held, World
from sim.world_view import CameraOffError, capture_view, render_world
from tests.conftest import PLANS

CAMERA = CameraConfig()


def _tower() -> tuple[World, Pose]:
    rp = resolve(load_plan_file(PLANS / "tower.yaml"))
    world = world_from_plan(rp, seed=1)
    pick = next(s for s in compile_plan(rp).steps if s.kind == "pick")
    r = pick.target.robot
    peek = Pose(x_mm=r.x_mm, y_mm=r.y_mm, z_mm=r.z_mm + CAMERA.peek_height_mm, yaw_deg=r.yaw_deg)
    return world, peek


def _target(world: World) -> tuple[tuple[float, float], float]:
    v = capture_view(world)
    assert v.scene is not None
    assert v.view is not None
    frame = render(v.scene, v.view, CAMERA)
    assert frame.target is not None
    return frame.target.midpoint_px, frame.target.angle_deg


def test_aligned_tool_sees_its_pair_at_the_centre_and_vertical() -> None:
    world, peek = _tower()
    world.set_tcp(peek)
    (u, v), angle = _target(world)
    assert (u, v) == pytest.approx(CAMERA.intrinsics.centre, abs=0.05)
    assert abs(angle) == pytest.approx(90.0, abs=0.01)


@pytest.mark.parametrize("yaw", [0.0, 90.0, 30.0])
def test_image_axes_follow_the_tool(yaw: float) -> None:
    """Image +u is the tool's -y and +v its -x: a pair at tool (+x) appears at -v."""
    world, peek = _tower()
    peek = peek.model_copy(update={"yaw_deg": peek.yaw_deg + yaw})
    world.set_tcp(peek)
    (u0, v0), _ = _target(world)
    # move the tool 0.5 mm along its own -x: the pair is then 0.5 mm along tool +x
    c, s = np.cos(np.radians(peek.yaw_deg)), np.sin(np.radians(peek.yaw_deg))
    world.set_tcp(
        peek.model_copy(update={"x_mm": peek.x_mm - 0.5 * c, "y_mm": peek.y_mm - 0.5 * s})
    )
    (u1, v1), _ = _target(world)
    px = CAMERA.intrinsics.fx * 0.5 / CAMERA.peek_height_mm
    assert (u1 - u0, v1 - v0) == pytest.approx((0.0, -px), abs=0.3)


def test_held_brick_blocks_the_view_and_the_camera_can_be_off() -> None:
    world, peek = _tower()
    world.set_tcp(peek)
    clear = render_world(world, CAMERA)
    assert clear.shape == (480, 640, 3)
    with world.lock:
        world.held = Held(world.bricks[0], (0.0, -12.0), 0.0)
    blocked = render_world(world, CAMERA)
    assert blocked.std() < clear.std() / 2
    assert blocked.mean() < clear.mean()
    world.tool.camera_on = False
    with pytest.raises(CameraOffError):
        render_world(world, CAMERA)


def test_led_off_is_dark() -> None:
    world, peek = _tower()
    world.set_tcp(peek)
    world.tool.led_on = True
    lit = render_world(world, CAMERA)
    world.tool.led_on = False
    dark = render_world(world, CAMERA)
    assert dark.mean() < lit.mean() / 5
