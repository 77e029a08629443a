"""The EiF camera's view of the world: the renderer's scene and view from the true TCP.

The camera sits on the tool axis at the TCP and looks down it. Its image axes turn with
the tool: the tool's knob-pair axis (its yaw) appears vertical, as the default tool
calibration expects (``ToolCalibration.yaw_deg`` = 90): image +u is the tool's -y and
image +v its -x (for a tool pointing down). With a brick in the tool the camera sees only
the inside of that brick's top, close up and dark: a *blocked* frame. The LED ring's
brightness scales the exposure; with the LED off the frame is nearly black; with the
camera powered off there is no frame (``CameraOffError``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from eif_exec.core.geometry import STUD_PITCH_MM, knob_top_mm, wrap_deg
from perception.camera import CameraConfig
from sim.eif_look import Look
from sim.eif_render import render
from sim.eif_scene import EifScene, SceneBrick, ToolView
from sim.world import World, WorldBrick

Image = NDArray[np.uint8]

CAMERA_YAW_OFFSET_DEG = -90.0
"""Camera yaw (renderer convention) minus the tool's yaw: the pair axis appears vertical."""
MIN_HEIGHT_MM = 2.0
LED_OFF_EXPOSURE = 0.04
BLOCKED_GAIN = 0.22
BLOCKED_FALLOFF = 2.0
BLOCKED_NOISE_DN = 3.0


class CameraOffError(RuntimeError):
    """The tool's camera power is off: there is no frame to give."""


@dataclass(frozen=True)
class WorldView:
    """What the camera sees, captured under the world's lock and rendered outside it."""

    scene: EifScene | None
    view: ToolView | None
    blocked_bgr: tuple[int, int, int] | None = None
    exposure: float = 1.0
    look: Look | None = None


def scene_brick(b: WorldBrick) -> SceneBrick:
    x, y = b.corner
    rot = b.rot
    sx, sy = b.type.size(rot)
    return SceneBrick(
        type_name=b.type.name,
        x=x,
        y=y,
        layer=b.layer,
        rot=rot,
        colour=b.colour,
        roll_deg=b.roll_deg,
        pitch_deg=b.pitch_deg,
        dx_mm=b.cx_mm - (x + sx / 2) * STUD_PITCH_MM,
        dy_mm=b.cy_mm - (y + sy / 2) * STUD_PITCH_MM,
        dyaw_deg=wrap_deg(b.yaw_deg - rot, 180.0),
    )


def capture_view(world: World, seq: int = 0) -> WorldView:
    """The world as the camera sees it now (cheap; taken under the lock)."""
    with world.lock:
        if not world.tool.camera_on:
            raise CameraOffError("the tool's camera is powered off")
        exposure = world.tool.led_brightness_pct / 100 if world.tool.led_on else LED_OFF_EXPOSURE
        if world.held is not None:
            return WorldView(None, None, world.held.brick.colour, exposure)
        pose = world.tcp()
        found = world.plate_under(pose)
        plate, local = (
            found if found else (world.plates["board"], world.plates["board"].to_local(pose))
        )
        x, y, z, yaw = local
        scene = EifScene(
            bricks=tuple(scene_brick(b) for b in world.bricks_seen_from(plate)),
            plate_colour=plate.colour,
            plate_studs=plate.studs,
        )
        height = max(z - knob_top_mm(scene.top_layer_at(x, y)), MIN_HEIGHT_MM)
        view = ToolView(
            x, y, wrap_deg(yaw + CAMERA_YAW_OFFSET_DEG), height, max(exposure, 1e-3), seed=seq
        )
        return WorldView(scene, view, None, exposure, world.look)


def render_view(v: WorldView, camera: CameraConfig, seq: int = 0) -> Image:
    """The frame for a captured view (BGR uint8, the camera's resolution)."""
    intr = camera.intrinsics
    if v.scene is None or v.view is None:
        assert v.blocked_bgr is not None
        # the inside of the held brick's top, lit by the LED ring from a few mm: a dim glow
        h, w = intr.height, intr.width
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / float((w / 2) ** 2)
        glow = np.exp(-BLOCKED_FALLOFF * r2) * (BLOCKED_GAIN * v.exposure)
        base = glow[..., None] * np.array(v.blocked_bgr, np.float32)
        noise = np.random.default_rng(seq).normal(0.0, BLOCKED_NOISE_DN, base.shape)
        return np.asarray(np.clip(base + noise, 0, 255), np.uint8)
    return render(v.scene, v.view, camera, v.look).image


def render_world(world: World, camera: CameraConfig, seq: int = 0) -> Image:
    """Capture and render in one call."""
    return render_view(capture_view(world, seq), camera, seq)
