"""``adapt --sim``'s labels come from geometry: the pinhole camera and the known jogs put the
pair where the renderer draws it, at every jog, height and LED level of the protocol."""

from __future__ import annotations

import numpy as np
import pytest

from sim.adapt_sim import HEIGHTS_MM, JOGS_MM, PAIR, PAIR_BRICK, geometry_masks, jog_frames
from sim.eif_look import OTHER_CELL_LOOK
from sim.eif_render import render
from sim.eif_scene import EifScene, ToolView
from sim.experiments.new_look import camera


@pytest.mark.parametrize(("dx", "dy", "dz"), [(0.0, 0.0, 0.0), (1.0, -0.5, 1.0), (-0.7, 0.9, -1.0)])
def test_the_geometry_labels_are_where_the_renderer_draws_the_pair(
    dx: float, dy: float, dz: float
) -> None:
    cam = camera()
    mx, my = PAIR_BRICK.pair_midpoint_mm(PAIR)
    z = cam.peek_height_mm + dz
    frame = render(EifScene((PAIR_BRICK,)), ToolView(mx + dx, my + dy, height_mm=z), cam)
    masks, region, midpoint = geometry_masks(cam, dx, dy, z)
    assert frame.target is not None
    assert np.hypot(*np.subtract(midpoint, frame.target.midpoint_px)) < 0.01
    ours = sorted((k for k in frame.knobs if k.brick == 0), key=lambda k: k.centre_px[1])
    for mask, knob in zip(sorted(masks, key=lambda m: m.nonzero()[0].mean()), ours, strict=True):
        # the disc is the whole top; the renderer's mask only what the tool leaves in view
        assert (knob.mask & ~mask).sum() < 0.01 * knob.mask.sum()
        assert region[knob.mask].all()


def test_the_protocol_frames_are_every_jog_at_every_height() -> None:
    frames = jog_frames(camera(), OTHER_CELL_LOOK)
    assert len(frames) == len(HEIGHTS_MM) * len(JOGS_MM) ** 2
    assert len({f.source for f in frames}) == len(frames)
    assert all(f.label_format == "geometry" and f.region is not None for f in frames)
