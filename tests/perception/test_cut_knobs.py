"""Knobs cut by the frame edge or the tool before their widest row: the centre from the
visible arc; the tool's opening as a calibrated mask."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from eif_exec.core.errors import PerceptionError
from perception import knob_fit, opening
from perception.camera import CameraConfig, Intrinsics
from perception.knob_fit import fit_knob, fit_knobs, from_visible_edge, refine_lines
from perception.pair import locate_pair
from perception.pipeline import Perception
from perception.train.data import MIN_RENDERED_KNOB_PX, peek_view
from sim.eif_look import OTHER_CELL_LOOK, OTHER_CELL_PEEK_HEIGHT_MM
from sim.eif_render import RenderedFrame, render
from sim.eif_scene import BRICK_COLOURS, EifScene, SceneBrick, ToolView
from sim.experiments.new_look import SEED_BASE
from sim.experiments.new_look import camera as new_look_camera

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


def _other_cell_frame(index: int) -> RenderedFrame:
    """Frame ``index`` of ``sim.experiments.new_look``'s recording (seed 0): the other
    cell's look at its peek height, a ``peek_view`` scene."""
    rng = np.random.default_rng([SEED_BASE, 0, index])
    scene, view, _ = peek_view(rng, SEED_BASE + index)
    view = ToolView(
        view.x_mm, view.y_mm, yaw_deg=view.yaw_deg, height_mm=OTHER_CELL_PEEK_HEIGHT_MM,
        exposure=view.exposure, seed=view.seed,
    )  # fmt: skip
    return render(scene, view, new_look_camera(), OTHER_CELL_LOOK)


@pytest.mark.parametrize("index", [2, 4, 8])
def test_a_sliver_at_the_bore_is_fitted_to_its_own_arc(index: int) -> None:
    """A knob of the target pair of which the bore leaves a sliver (10-15 % of its top):
    its trusted corner (the sides facing the tool centre) is the bore's edge, and the
    bounding lines put its centre 85-105 px off; the circle of the height's radius through
    its own visible arc puts it within 2 px. Through the pair, the labelled masks give the
    renderer's target midpoint (they gave one 45-53 px off: the report's truth)."""
    frame = _other_cell_frame(index)
    config = new_look_camera()
    assert frame.target is not None
    target = [frame.knobs[i] for i in frame.target.knobs]
    sliver = min(target, key=lambda k: int(k.mask.sum()))
    assert int(sliver.mask.sum()) < 0.15 * math.pi * sliver.radius_px**2
    knob = fit_knobs([sliver.mask], config)[0]
    assert math.dist((knob.u, knob.v), sliver.centre_px) < 2.0
    centre = config.pair_reference_px
    area = config.expected_knob_area_px()
    raw = refine_lines(sliver.mask, fit_knob(sliver.mask, centre, area), centre)
    assert math.dist((raw.u, raw.v), sliver.centre_px) > 50.0
    masks = [k.mask for k in frame.knobs if int(k.mask.sum()) >= MIN_RENDERED_KNOB_PX]
    pair, _ = locate_pair(masks, fit_knobs(masks, config), config)
    assert math.dist(pair.midpoint_px, frame.target.midpoint_px) < 2.0


def test_knobs_whose_visible_edge_lies_on_their_circle_are_not_refitted(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The edge's circle replaces only a centre its visible edge lies far from: the
    recording's second frame (its pair whole, two knobs cut by the bore, one of them a
    sliver of a lower knob) fits exactly as without it."""
    frame = _other_cell_frame(1)
    config = new_look_camera()
    masks = [k.mask for k in frame.knobs if int(k.mask.sum()) >= MIN_RENDERED_KNOB_PX]
    blocked = opening.blocked_within(config, (480, 640), opening.TOOL_MARGIN_PX)
    with_circle = fit_knobs(masks, config)
    tangents = [((k.u - k.su * k.r, k.v), (k.u, k.v - k.sv * k.r)) for k in with_circle]
    cut = [t for t in tangents if any(knob_fit._is_blocked(blocked, u, v) for u, v in t)]
    assert len(cut) >= 2  # knobs the bore cuts, whose centres the arcs read
    assert min(int(m.sum()) for m in masks) < 0.15 * math.pi * config.knob_radius_px() ** 2
    monkeypatch.setattr(knob_fit, "_circle_of_edge", lambda mask, blocked, centre, r: centre)
    assert fit_knobs(masks, config) == with_circle
