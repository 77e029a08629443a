"""The camera's height measured from the pair, and pairs found at heights the config did not
assume (rendered frames: the renderer's camera height is the truth)."""

from __future__ import annotations

import re

import pytest

from eif_exec.core.geometry import KNOB_DIAMETER_MM, STUD_PITCH_MM
from perception.camera import CameraConfig
from perception.knob_fit import Knob
from perception.pair import pair_height_mm
from perception.pipeline import Perception
from perception.segment.base import Image
from sim.eif_render import render
from sim.eif_scene import BRICK_COLOURS, EifScene, SceneBrick, ToolView
from sim.experiments.sweep import PEEK_PAIR, SWEEP_BRICK, SWEEP_BRICK_AT

CONFIG = CameraConfig()


def test_the_height_follows_from_the_trusted_lines_whatever_radius_was_fitted() -> None:
    fx = CONFIG.intrinsics.fx
    for z in (18.0, 25.0, 33.0):
        r, s = fx * KNOB_DIAMETER_MM / 2 / z, fx * STUD_PITCH_MM / z
        for sides_b in ((1, -1), (1, 1)):  # facing each other along the pair, or one side
            a, b = Knob(320.0, 240.0 - s / 2, r, 1, 1), Knob(320.0, 240.0 + s / 2, r, *sides_b)
            # the same trusted lines with another radius (the fit's area term pulls it)
            wrong = (a.with_radius(0.8 * r), b.with_radius(0.8 * r))
            assert pair_height_mm(a, b, CONFIG) == pytest.approx(z, rel=1e-9)
            assert pair_height_mm(*wrong, CONFIG) == pytest.approx(z, rel=1e-9)
    # knobs of unknown sides: from the spacing of their centres
    assert pair_height_mm(Knob(0, 0, 1), Knob(0, fx * 8 / 20, 1), CONFIG) == pytest.approx(20)


def shoot(height_mm: float, dx_mm: float = 0.0, colour: str = "red") -> Image:
    brick = SceneBrick(SWEEP_BRICK, *SWEEP_BRICK_AT, rot=90, colour=BRICK_COLOURS[colour])
    px, py = brick.pair_midpoint_mm(PEEK_PAIR)
    view = ToolView(px + dx_mm, py, height_mm=height_mm, seed=1)
    return render(EifScene((brick,)), view, CONFIG).image


@pytest.mark.parametrize("height_mm", [19.5, 25.0, 31.0])
def test_a_pair_is_found_and_measured_at_heights_the_config_did_not_assume(
    height_mm: float,
) -> None:
    perception = Perception(CONFIG)
    m = perception.measure(shoot(height_mm, 0.7), tilt=False, max_yaw_deg=30.0)
    assert m.pair is not None
    # the shipped model reads these +3.4 / +1.4 / +3.4 % high (the exact masks +0.5 %; the
    # models before +3.1 and +2.4 % at 19.5 mm): its facing edges about half a pixel outwards
    assert m.pair.height_mm == pytest.approx(height_mm, rel=0.035)
    # the offset (tool moved +x: the pair appears at -u) in mm at the pair's own height: at
    # 19.5 mm the shipped model reads -0.649 mm, short by its height's bias (the model before
    # -0.656)
    assert m.pair.offset_mm[0] == pytest.approx(-0.7, abs=0.06)
    assert m.quality is not None
    assert m.quality.confidence > 0.5
    report = m.report(CONFIG)
    assert report.height_mm == pytest.approx(m.pair.height_mm, abs=1e-3)
    assert set(report.quality) == {"residual", "completeness", "radius_error"}


def test_without_a_pitch_range_only_the_peek_height_counts() -> None:
    fixed = CONFIG.model_copy(update={"pitch_range": 0.0})
    kept = Perception(fixed).measure(shoot(19.5, 0.7), tilt=False, max_yaw_deg=30.0)
    assert kept.pair is not None
    assert kept.pair.fit_height_mm == 25.0  # measured, but not fitted again there
    assert kept.pair.height_mm == pytest.approx(19.5, rel=0.035)  # the shipped model: +3.0 %
    refit = Perception(CONFIG).measure(shoot(19.5, 0.7), tilt=False, max_yaw_deg=30.0)
    assert refit.pair is not None
    assert refit.pair.fit_height_mm == pytest.approx(19.5, rel=0.035)  # the same reading
    # the peek height's fit reads the offset at the wrong scale (the chords keep the radius's
    # error out of the centre across the pair, so what is left is mostly the scale, 22 %)
    assert abs(kept.pair.offset_mm[0] + 0.7) > 2 * abs(refit.pair.offset_mm[0] + 0.7)
    near = Perception(CONFIG).measure(shoot(14.0), tilt=False, max_yaw_deg=30.0)
    assert near.pair is None  # beyond the range: refused, naming the range
    assert near.error is not None
    assert re.search(r"camera 14\.\d mm above its knob tops, outside 16\.7-50\.0 mm", near.error)
