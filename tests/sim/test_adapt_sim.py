"""``adapt --from-jogs --sim``: the protocol's frames on the simulated camera, taught with
an error the robot does not know, labelled from the known jogs and one pose solved over
the shipped model's readings (``perception.jog_labels``: no torch): the labels are where
the renderer draws the pair, in the frames the model misreads too."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.jog_labels import JOG_PLAN, Jog, label_jog_frames
from perception.pipeline import Perception
from sim.adapt_sim import PAIR, PAIR_BRICK, TAUGHT_ERROR_MM, jog_images, jog_truth, taught_error
from sim.eif_look import OTHER_CELL_LOOK
from sim.eif_render import render
from sim.eif_scene import EifScene, ToolView
from sim.experiments.new_look import camera


@pytest.mark.parametrize("jog", [Jog(0.0, 0.0, 0.0, 1.0), Jog(1.0, -0.5, 1.0, 0.7)])
def test_the_truth_is_where_the_renderer_draws_the_pair(jog: Jog) -> None:
    cam = camera()
    mx, my = PAIR_BRICK.pair_midpoint_mm(PAIR)
    ex, ey = taught_error(0)
    assert math.hypot(ex, ey) == pytest.approx(TAUGHT_ERROR_MM)
    view = ToolView(mx + ex + jog.dx_mm, my + ey + jog.dy_mm, height_mm=21.0 + jog.dz_mm)
    frame = render(EifScene((PAIR_BRICK,)), view, cam)
    assert frame.target is not None
    assert np.hypot(*np.subtract(jog_truth(cam, jog), frame.target.midpoint_px)) < 0.01


def test_the_jog_labels_are_the_truth_though_the_model_misreads_the_look() -> None:
    cam = camera()
    images = jog_images(cam, OTHER_CELL_LOOK, seed=0)
    assert len(images) == len(JOG_PLAN) == 83
    frames, pose = label_jog_frames(images, JOG_PLAN, Perception(cam))
    assert len({f.source for f in frames}) == len(frames)
    assert all(f.label_format == "geometry" and f.region is not None for f in frames)
    errors = [
        math.dist(f.truth, jog_truth(cam, jog))  # type: ignore[arg-type]
        for f, jog in zip(frames, JOG_PLAN, strict=True)
    ]
    assert max(errors) < 1.5  # px, every frame's label
    # the shipped model misreads a good part of them: the solve outvoted those
    assert len(pose.inliers) < 0.85 * len(frames)
