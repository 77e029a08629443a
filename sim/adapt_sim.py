"""``eif-exec adapt --from-jogs --sim``: the robot labels its own frames, on the simulated
camera.

The jog protocol of ``perception.jog_labels`` at a known knob pair: the tool is taught
over the pair (pair 1 of ``PAIR_BRICK``) with an error the robot does not know
(``taught_error``: up to ``TAUGHT_ERROR_MM`` in a seeded direction, as a servo's or an
operator's alignment leaves it), then moved by the protocol's known jogs under its LED
levels. The frames are rendered directly (the arm's motion is not simulated: on a cell,
``eif-exec adapt --from-jogs --cell`` moves the arm through its driver) and labelled by
``perception.jog_labels.label_jog_frames``: the pair's pose solved jointly over the
readings of the model the cell has, not any frame's own reading, and not the simulator's
truth, which ``jog_truth`` gives for checking the solve.

The renderer's axes: the camera at yaw 0 puts the scene's +x at image -u and +y at +v
(``sim.eif_render``); the pair of a brick at rot 90 lies along the image's v.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from perception.camera import CameraConfig
from perception.jog_labels import JOG_PLAN, Jog
from perception.segment.base import Image
from sim.eif_look import Look
from sim.eif_render import render
from sim.eif_scene import BRICK_COLOURS, EifScene, SceneBrick, ToolView

PAIR_BRICK = SceneBrick("2x4", 10, 10, layer=1, rot=90, colour=BRICK_COLOURS["red"])
PAIR = 1
"""The known pair: pair 1 of ``PAIR_BRICK`` (vertical in the image)."""
NEIGHBOURS = (
    SceneBrick("2x4", 10, 12, layer=1, rot=90, colour=BRICK_COLOURS["blue"]),
    SceneBrick("2x2", 14, 10, layer=1, colour=BRICK_COLOURS["yellow"]),
    SceneBrick("2x4", 8, 8, layer=1, colour=BRICK_COLOURS["white"]),
)
"""Bricks around the pair's, as on a board being built: other knobs near the bore's edge."""
TAUGHT_ERROR_MM = 0.4


def taught_error(seed: int) -> tuple[float, float]:
    """The taught pose's error (mm, scene axes): ``TAUGHT_ERROR_MM`` in a seeded direction."""
    a = float(np.random.default_rng(seed + 4242).uniform(0, 2 * math.pi))
    return TAUGHT_ERROR_MM * math.cos(a), TAUGHT_ERROR_MM * math.sin(a)


def jog_images(
    camera: CameraConfig, look: Look, seed: int = 0, plan: tuple[Jog, ...] = JOG_PLAN
) -> list[Image]:
    """The protocol's frames: the camera at the taught pose (the pair plus
    ``taught_error(seed)``) plus each jog, the pair's brick in each of the cell's colours
    in turn (the pair the robot jogs over is that of whichever brick it placed there)."""
    mx, my = PAIR_BRICK.pair_midpoint_mm(PAIR)
    ex, ey = taught_error(seed)
    colours = list(BRICK_COLOURS.values())
    images = []
    for i, jog in enumerate(plan):
        view = ToolView(
            mx + ex + jog.dx_mm, my + ey + jog.dy_mm, height_mm=camera.peek_height_mm + jog.dz_mm,
            exposure=jog.led, seed=seed * 1000 + i,
        )  # fmt: skip
        brick = replace(PAIR_BRICK, colour=colours[i % len(colours)])
        images.append(render(EifScene((brick, *NEIGHBOURS)), view, camera, look).image)
    return images


def jog_truth(camera: CameraConfig, jog: Jog, seed: int = 0) -> tuple[float, float]:
    """The true pair midpoint (px) of the frame at ``jog`` (the renderer's pinhole)."""
    intr = camera.intrinsics
    ex, ey = taught_error(seed)
    z = camera.peek_height_mm + jog.dz_mm
    cx, cy = intr.centre
    return cx - intr.fx * (ex + jog.dx_mm) / z, cy + intr.fy * (ey + jog.dy_mm) / z
