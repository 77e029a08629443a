"""Knobs cut by the frame edge or the tool before their widest row: the centre from the
visible arc; the tool's opening as a calibrated mask."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from eif_exec.core.errors import PerceptionError
from perception import opening
from perception.camera import CameraConfig, Intrinsics
from perception.knob_fit import fit_knob, fit_knobs, from_visible_edge, refine_lines
from perception.pair import locate_pair
from perception.pipeline import Perception
from sim.eif_render import render
from sim.eif_scene import BRICK_COLOURS, EifScene, SceneBrick, ToolView

CAMERA = CameraConfig()


def _cut_frame(
    dx_mm: float, rows: int
) -> tuple[CameraConfig, list[np.ndarray], list[tuple[float, float]]]:
    """A rendered aligned pair seen 1 mm off in x, its masks cut to the first ``rows`` rows
    (the frame edge there), with a config of that frame (the same principal point)."""
    brick = SceneBrick("2x4", 20, 20, rot=90, colour=BRICK_COLOURS["red"])
    x, y = brick.pair_midpoint_mm(1)
    frame = render(EifScene((brick,)), ToolView(x + dx_mm, y, seed=1), CAMERA)
    assert frame.target is not None
    knobs = [frame.knobs[i] for i in frame.target.knobs]
    cx, cy = CAMERA.intrinsics.centre
    intr = Intrinsics(width=640, height=rows, cx=cx, cy=cy)
    config = CAMERA.model_copy(update={"intrinsics": intr})
    masks = [np.ascontiguousarray(k.mask[:rows]) for k in knobs]
    return config, masks, [k.centre_px for k in knobs]


@pytest.mark.parametrize("dx_mm", [-1.0, 1.0])
def test_a_knob_cut_before_its_widest_row_is_fitted_from_its_visible_arc(dx_mm: float) -> None:
    config, masks, truth = _cut_frame(dx_mm, rows=330)
    lower = max(range(2), key=lambda i: truth[i][1])
    assert truth[lower][1] > 330 + 30  # the frame edge cuts it above its centre row
    knobs = sorted(fit_knobs(masks, config), key=lambda k: k.v)
    fitted = knobs[-1]
    assert math.dist((fitted.u, fitted.v), truth[lower]) < 1.5
    # the bounding line alone (Algorithm 1) puts it at the chord's end, px away
    centre = config.pair_reference_px
    raw = refine_lines(
        masks[lower], fit_knob(masks[lower], centre, config.expected_knob_area_px()), centre
    )
    assert abs(raw.u - truth[lower][0]) > 3 * abs(fitted.u - truth[lower][0])
    assert abs(raw.u - truth[lower][0]) > 2.0
    # the knob above, whole, is left as Algorithm 1 fits it
    upper = knobs[0]
    assert math.dist((upper.u, upper.v), truth[1 - lower]) < 1.5


def test_a_knob_whose_widest_row_is_visible_is_not_changed() -> None:
    config, masks, _ = _cut_frame(1.0, rows=480)
    for m in masks:
        knob = fit_knobs([m], config)[0]
        assert from_visible_edge(m, knob) == knob


def test_a_knob_cut_by_the_tool_is_fitted_away_from_the_opening_mask(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A knob whose centre row lies in the tool's bore: with the calibrated opening mask
    its centre comes from the arc visible through the opening; without it, from the chord
    the bore leaves (with a margin of 4 px: this centre row is 11 px from the frame's
    bottom, within ``opening.TOOL_MARGIN_PX``, so the frame's border alone now makes the
    arc read it too)."""
    brick = SceneBrick("2x4", 20, 20, rot=90, colour=BRICK_COLOURS["red"])
    x, y = brick.pair_midpoint_mm(1)
    frame = render(EifScene((brick,)), ToolView(x + 0.8, y + 2.9, seed=1), CAMERA)
    path = tmp_path / "opening.png"
    cv2.imwrite(str(path), frame.opening.astype(np.uint8) * 255)
    config = CAMERA.model_copy(update={"opening_mask": str(path)})
    lower = max(frame.knobs, key=lambda k: k.centre_px[1] if k.brick == 0 else -1)
    assert not frame.opening[round(lower.centre_px[1]), round(lower.centre_px[0] - lower.radius_px)]
    with_mask = fit_knobs([lower.mask], config)[0]
    # (the shipped opening is this tool's: the default config knows it as well)
    assert fit_knobs([lower.mask], CAMERA)[0] == with_mask
    monkeypatch.setattr(opening, "TOOL_MARGIN_PX", 4)
    without = fit_knobs([lower.mask], CAMERA.model_copy(update={"opening_mask": None}))[0]
    err = abs(with_mask.u - lower.centre_px[0])
    assert err < 1.5
    assert abs(without.u - lower.centre_px[0]) > 3 * err


def test_an_opening_mask_of_another_size_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "opening.png"
    cv2.imwrite(str(path), np.full((100, 120), 255, np.uint8))
    config = CAMERA.model_copy(update={"opening_mask": str(path)})
    with pytest.raises(PerceptionError, match=r"opening.png.*120x100 px, the frame 640x480"):
        Perception(config, segmenter=object())  # type: ignore[arg-type]
    missing = CAMERA.model_copy(update={"opening_mask": str(tmp_path / "none.png")})
    with pytest.raises(PerceptionError, match=r"none\.png: the tool's opening mask is missing"):
        fit_knobs([np.ones((480, 640), bool)], missing)


def test_the_pair_of_a_cut_knob_keeps_its_midpoint() -> None:
    """Through the pair (both knobs with one shared radius): the midpoint of a pair whose
    lower knob the frame edge cuts above its centre row."""
    config, masks, truth = _cut_frame(1.0, rows=330)
    pair, _ = locate_pair(masks, fit_knobs(masks, config), config)
    midpoint = ((truth[0][0] + truth[1][0]) / 2, (truth[0][1] + truth[1][1]) / 2)
    assert math.dist(pair.midpoint_px, midpoint) < 1.0  # 6.4 px from the bounding lines alone


def test_a_mask_ending_a_few_pixels_short_of_the_tool_is_not_read_as_the_knobs_edge(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The tool covers the knob's top (its trusted line there); the segmenter's mask ends
    3 px short of the tool's edge, as a model's does at its soft edge. Read 2 px from the
    tool (``opening.CUT_MARGIN_PX`` alone) that flat edge passes for the knob's arc and puts
    the centre low; with ``opening.TOOL_MARGIN_PX`` more it is not used, and the arc that
    is the knob's gives the centre (the simulated tooth did this: a pair read 17.8 mm high)."""

    u, v, r = 400.0, 262.0, CAMERA.knob_radius_px()
    vv, uu = np.mgrid[0:480, 0:640]
    tool_edge = 200
    path = tmp_path / "opening.png"
    cv2.imwrite(str(path), (vv >= tool_edge).astype(np.uint8) * 255)
    config = CAMERA.model_copy(update={"opening_mask": str(path)})
    mask = ((uu - u) ** 2 + (vv - v) ** 2 <= r * r) & (vv >= tool_edge + 3)
    knob = fit_knobs([mask], config)[0]
    assert knob.sv == 1  # the top line is the trusted one, and the tool covers it
    assert knob.v == pytest.approx(v, abs=0.6)
    monkeypatch.setattr(opening, "TOOL_MARGIN_PX", 0)
    assert abs(fit_knobs([mask], config)[0].v - v) > 2.0
