"""A pair knob's coordinate across the pair from its chords (``perception.chords``): the
radius drops out; chords the frame or the tool cut are not used."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception.camera import CameraConfig
from perception.chords import across_from_chords
from perception.knob_fit import Knob, fit_knobs
from perception.opening import TOOL_MARGIN_PX, blocked_within
from perception.pair import pair_pose
from tests.perception.test_knob_fit import CONFIG, H, R, W, disc

SPACING = CONFIG.intrinsics.fx * 8.0 / CONFIG.peek_height_mm
NEAR_SIDE = CONFIG.model_copy(
    update={"knob_fit": CONFIG.knob_fit.model_copy(update={"across": "near_side"})}
)


def vertical_pair(u: float, r: float) -> list[np.ndarray]:
    cv = CONFIG.pair_reference_px[1]
    return [disc(u, cv - SPACING / 2, r), disc(u + 1.3, cv + SPACING / 2, r)]


def test_a_pair_nearer_than_the_peek_height_is_centred_whatever_the_radius() -> None:
    # knobs 8 % smaller than a knob top at the peek height (the camera ~2 mm farther),
    # fitted at the peek height: every radius covering the mask fits it, so the area term
    # takes the peek height's, and the near side puts each centre at its trusted line plus
    # that radius; the chords' middles do not depend on the radius
    u = CONFIG.pair_reference_px[0] + 60.0
    masks = vertical_pair(u, 0.92 * R)
    knobs = fit_knobs(masks, CONFIG)
    chords = pair_pose(knobs, CONFIG, masks=masks)
    near = pair_pose(knobs, NEAR_SIDE, masks=masks)
    truth = u + 0.65
    assert chords.midpoint_px[0] == pytest.approx(truth, abs=0.15)
    assert abs(near.midpoint_px[0] - truth) > 4.0  # about the radius's error
    # along the pair the trusted lines face each other: the same for both rules
    assert chords.midpoint_px[1] == pytest.approx(near.midpoint_px[1])
    assert chords.height_mm == pytest.approx(near.height_mm)


def _behind_a_bump(tmp_path: Path, mask: np.ndarray, bump: np.ndarray) -> tuple[CameraConfig, Knob]:
    """A config whose opening is all but ``bump``, and ``mask``'s knob with a wrong u."""
    opening = tmp_path / "opening.png"
    cv2.imwrite(str(opening), (~bump).astype(np.uint8) * 255)
    config = CONFIG.model_copy(update={"opening_mask": str(opening)})
    knob = fit_knobs([mask], config)[0]
    return config, replace(knob, u=knob.u - 5.0, mask_index=0)


def test_chords_the_tool_cuts_are_not_used(tmp_path: Path) -> None:
    # a bump of the tool cuts the knob's far side over a few rows near its centre row
    u, v = 420.0, 240.0
    bump = disc(u + R + 4, v + 10, 22)
    mask = disc(u, v, R) & ~bump
    config, shifted = _behind_a_bump(tmp_path, mask, bump)
    fixed = across_from_chords(mask, shifted, blocked_within(config, (H, W), TOOL_MARGIN_PX), True)
    assert fixed.u == pytest.approx(u, abs=0.2)
    # with no opening known the cut rows are off the circle the others fit: dropped, or too
    # many of them for the rest to count, when the knob keeps Algorithm 1's centre
    unknown = CONFIG.model_copy(update={"opening_mask": None})
    plain = across_from_chords(mask, shifted, blocked_within(unknown, (H, W), TOOL_MARGIN_PX), True)
    assert plain == shifted or plain.u == pytest.approx(u, abs=0.6)


def test_chords_that_end_short_of_the_tool_are_not_used(tmp_path: Path) -> None:
    # a bump of the tool over the knob's rim, and the segmenter's mask ending 9 px short of
    # it all round (the sliver between the bump and the rim, narrower than a few of the
    # model's input pixels): the rendered sweep's corner jogs showed it, a knob 12 px off
    u, v = 420.0, 240.0
    bump = disc(u - R - 6, v + 15, 30)
    near = cv2.dilate(bump.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (19, 19)))
    mask = disc(u, v, R) & ~near.astype(bool)
    config, shifted = _behind_a_bump(tmp_path, mask, bump)
    fixed = across_from_chords(mask, shifted, blocked_within(config, (H, W), TOOL_MARGIN_PX), True)
    assert fixed.u == pytest.approx(u, abs=0.2)
    # with the margin of before (4 px) the short chords count, and pull the middle off
    before = across_from_chords(mask, shifted, blocked_within(config, (H, W), 4), True)
    assert abs(before.u - u) > 3.0


def test_a_knob_the_frame_edge_cuts_across_keeps_algorithm_1s_centre() -> None:
    # the right frame edge cuts the knob's far side: every chord ends at the border
    u, v = W - R + 20.0, 240.0
    mask = disc(u, v, R)
    knob = fit_knobs([mask], CONFIG)[0]
    again = across_from_chords(mask, knob, blocked_within(CONFIG, (H, W), TOOL_MARGIN_PX), True)
    assert again == knob


def test_the_shipped_opening_is_the_simulated_tools_and_only_at_its_size(
    tmp_path: Path,
) -> None:
    from perception.opening import blocked
    from sim.eif_render import simulated_opening

    calibrated = tmp_path / "opening.png"
    tool = ~simulated_opening(CONFIG)
    cv2.imwrite(str(calibrated), (~tool).astype(np.uint8) * 255)
    own = CONFIG.model_copy(update={"opening_mask": str(calibrated)})
    assert CONFIG.opening_mask == "shipped"
    assert np.array_equal(blocked(CONFIG, (H, W)), blocked(own, (H, W)))
    assert tool.any()
    assert not (tool & ~blocked(CONFIG, (H, W))).any()
    # another camera's frames: no opening known, only the frame's border
    none = CONFIG.model_copy(update={"opening_mask": None})
    assert np.array_equal(blocked(CONFIG, (542, 640)), blocked(none, (542, 640)))
    assert not blocked(none, (H, W))[10:-10, 10:-10].any()
    # nor for a camera of the size whose principal point is elsewhere
    off = CONFIG.model_copy(
        update={"intrinsics": CONFIG.intrinsics.model_copy(update={"cx": 300.0})}
    )
    assert np.array_equal(blocked(off, (H, W)), blocked(none, (H, W)))


def test_the_chord_rule_is_a_setting() -> None:
    assert CameraConfig().knob_fit.across == "chords"
    with pytest.raises(ValueError, match="across"):
        CameraConfig.model_validate({"knob_fit": {"across": "both"}})
