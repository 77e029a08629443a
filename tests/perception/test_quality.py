"""A reading's confidence: high for a clean pair, low when a mask is not the knob it fits."""

from __future__ import annotations

import numpy as np
import pytest

from eif_exec.core.errors import PerceptionError
from perception.camera import CameraConfig
from perception.knob_fit import fit_knobs
from perception.pair import locate_pair
from perception.quality import pair_quality
from perception.segment.base import Mask

CONFIG = CameraConfig()
PITCH = CONFIG.intrinsics.fx * 8.0 / CONFIG.peek_height_mm
R = CONFIG.knob_radius_px()


def disc(u: float, v: float, r: float) -> Mask:
    vv, uu = np.mgrid[0:480, 0:640]
    return np.asarray((uu - u) ** 2 + (vv - v) ** 2 <= r * r, dtype=np.bool_)


def quality_of(masks: list[Mask]) -> float:
    pair, _ = locate_pair(masks, fit_knobs(masks, CONFIG), CONFIG)
    q = pair_quality(pair, masks, CONFIG)
    assert 0.0 <= q.confidence <= 1.0
    return q.confidence


def test_whole_knobs_one_stud_apart_are_trusted() -> None:
    masks = [disc(330, 240 - PITCH / 2, R), disc(330, 240 + PITCH / 2, R)]
    assert quality_of(masks) > 0.95


def test_a_knob_mostly_cut_away_or_bleeding_into_glare_is_trusted_less() -> None:
    whole = [disc(330, 240 - PITCH / 2, R), disc(330, 240 + PITCH / 2, R)]
    cut = whole[1].copy()
    cut[:, :300] = False  # only a sliver on the far side of the trusted corner survives
    cut[int(240 + PITCH / 2) + 10 :, :] = False
    bled = whole[1] | disc(330 + 1.2 * R, 240 + PITCH / 2, 0.8 * R)  # a glare blob merged
    clean = quality_of(whole)
    assert quality_of([whole[0], cut]) < 0.6 * clean
    assert quality_of([whole[0], bled]) < 0.8 * clean


def test_a_pair_whose_knobs_are_not_the_size_their_spacing_says_is_refused() -> None:
    # two small blobs one stud apart: their facing edges say a camera far nearer than the
    # fitted knobs' size does; the pair is no reading at all
    masks = [disc(330, 240 - PITCH / 2, 0.6 * R), disc(330, 240 + PITCH / 2, 0.6 * R)]
    with pytest.raises(PerceptionError, match=r"outside 16\.7-50\.0 mm"):
        locate_pair(masks, fit_knobs(masks, CONFIG), CONFIG, spacing_tolerance=0.45)
