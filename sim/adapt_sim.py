"""``eif-exec adapt --sim``: the robot labels its own frames, on the simulated camera.

The paper's jog protocol at a known knob pair: the tool is aligned over the pair (the
hand-taught reading the tool calibration comes from: here the pair's known pose), then
moved by known jogs (x and y in ``JOGS_MM``, the height by ``HEIGHTS_MM``) under the LED
levels of ``LED_LEVELS``; every frame's labels come from geometry, not from any model's
reading: the pinhole camera (``CameraConfig.intrinsics``) puts a knob of the pair at
``u = cx - fx dx / z`` and ``v = cy + fy (dy +- 4 mm) / z`` (the pair along the image's v,
a brick at rot 90, camera yaw 0) with radius ``fx * 2.4 / z``, ``z`` the camera's height
above the knob tops: two discs, clipped to the tool's calibrated opening, trained on only
around them, as a pose label's.

Limits: the taught pose is taken as exact (the real protocol solves it jointly over the
frames; in the simulator the pose is known); the jogs are rendered directly, not moved
through the arm's driver.
"""

from __future__ import annotations

import itertools
from dataclasses import replace

import cv2
import numpy as np

from eif_exec.core.geometry import KNOB_DIAMETER_MM, STUD_PITCH_MM
from perception.adapt import CellFrame
from perception.camera import CameraConfig
from sim.eif_look import Look
from sim.eif_render import render
from sim.eif_scene import BRICK_COLOURS, EifScene, SceneBrick, ToolView

JOGS_MM = (-1.0, -0.5, 0.0, 0.5, 1.0)
HEIGHTS_MM = (-1.0, 0.0, 1.0)
"""Height jogs about the peek height (mm)."""
LED_LEVELS = (0.7, 1.0, 1.4)
"""Exposures the frames cycle through (the LED dimmed and brightened)."""
PAIR_BRICK = SceneBrick("2x4", 10, 10, layer=1, rot=90, colour=BRICK_COLOURS["red"])
PAIR = 1
"""The known pair: pair 1 of ``PAIR_BRICK`` (vertical in the image)."""


def geometry_masks(
    camera: CameraConfig, dx: float, dy: float, z: float
) -> tuple[list[np.ndarray], np.ndarray, tuple[float, float]]:
    """The pair's two knob tops, the region around them and the pair midpoint (px) with the
    camera jogged by (dx, dy) mm from the pair and ``z`` mm above its knob tops."""
    intr = camera.intrinsics
    cx, cy = intr.centre
    u = cx - intr.fx * dx / z
    v = cy + intr.fy * dy / z
    half = intr.fy * (STUD_PITCH_MM / 2) / z
    r = intr.fx * (KNOB_DIAMETER_MM / 2) / z
    h, w = intr.height, intr.width
    masks, region = [], np.zeros((h, w), np.uint8)
    for kv in (v - half, v + half):
        disc = np.zeros((h, w), np.uint8)
        cv2.circle(disc, (round(u * 16), round(kv * 16)), round(r * 16), 1, -1, cv2.LINE_8, 4)
        masks.append(disc.astype(bool))
        cv2.circle(region, (round(u * 16), round(kv * 16)), round(2 * r * 16), 1, -1, 8, 4)
    return masks, region.astype(bool), (u, v)


def jog_frames(camera: CameraConfig, look: Look, seed: int = 0) -> list[CellFrame]:
    """The protocol's frames (see the module), each its own source frame, labelled from
    geometry; the pair's brick in each of the cell's colours in turn (the pair the robot
    jogs over is that of whichever brick it placed there), the labels clipped to the
    camera's calibrated opening (``CameraConfig.opening_mask``)."""
    from perception.opening import blocked

    mx, my = PAIR_BRICK.pair_midpoint_mm(PAIR)
    intr = camera.intrinsics
    open_ = ~blocked(camera, (intr.height, intr.width))
    colours = list(BRICK_COLOURS.values())
    frames = []
    jogs = itertools.product(HEIGHTS_MM, JOGS_MM, JOGS_MM)
    for i, (dz, dx, dy) in enumerate(jogs):
        z = camera.peek_height_mm + dz
        view = ToolView(
            mx + dx, my + dy, height_mm=z, exposure=LED_LEVELS[i % len(LED_LEVELS)],
            seed=seed * 1000 + i,
        )  # fmt: skip
        brick = replace(PAIR_BRICK, colour=colours[i % len(colours)])
        image = render(EifScene((brick,)), view, camera, look).image
        masks, region, truth = geometry_masks(camera, dx, dy, z)
        masks = [m & open_ for m in masks]
        name = f"jog-{i:03d}"
        frames.append(CellFrame(name, name, image, masks, region, truth, "geometry"))
    return frames
