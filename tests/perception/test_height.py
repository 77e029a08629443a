"""The camera's height measured from the pair, and pairs found at heights the config did not
assume (rendered frames: the renderer's camera height is the truth)."""

from __future__ import annotations

import re

import pytest

from eif_exec.core.geometry import KNOB_DIAMETER_MM, STUD_PITCH_MM
from eif_exec.executor.config import ServoConfig
from perception.camera import CameraConfig
from perception.knob_fit import Knob
from perception.pair import pair_height_mm
from perception.pipeline import Perception
from perception.segment.base import Image
from sim.eif_render import RenderedFrame, render
from sim.eif_scene import BRICK_COLOURS, EifScene, SceneBrick, ToolView
from sim.experiments.sweep import PEEK_PAIR, SWEEP_BRICK, SWEEP_BRICK_AT, OracleSegmenter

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


def shoot_frame(height_mm: float, dx_mm: float = 0.0, colour: str = "red") -> RenderedFrame:
    brick = SceneBrick(SWEEP_BRICK, *SWEEP_BRICK_AT, rot=90, colour=BRICK_COLOURS[colour])
    px, py = brick.pair_midpoint_mm(PEEK_PAIR)
    view = ToolView(px + dx_mm, py, height_mm=height_mm, seed=1)
    return render(EifScene((brick,)), view, CONFIG)


def shoot(height_mm: float, dx_mm: float = 0.0, colour: str = "red") -> Image:
    return shoot_frame(height_mm, dx_mm, colour).image


HEIGHT_REL = ServoConfig().refit_beyond
"""How far a height reading may be off (a fraction): the servo's ``refit_beyond`` (0.03),
beyond which it takes a pair for one off the peek height and fits it again there, so a
reading off by more makes the servo refit pairs that are where it expects them. The bound
the test had when the height was first measured; not widened to what a model reads."""
OFFSET_MM = 0.05
"""How far the 0.7 mm offset read at the pair's own height may be off."""
MODEL_READS_HIGH = pytest.mark.xfail(
    strict=True,
    reason="the shipped model (sha256 303dc0c3...) reads +3.4 % high here (19.5 mm: "
    "20.16 mm, offset -0.649 mm; 31 mm: 32.04 mm), its facing edges about half a pixel "
    "outwards; the exact masks +0.45 % (test_the_exact_masks_give_the_height_and_offset). "
    "Reported (issue 26), not bent: passing again fails this mark, so it is removed then",
)


@pytest.mark.parametrize("height_mm", [19.5, 25.0, 31.0])
def test_a_pair_is_found_and_measured_at_heights_the_config_did_not_assume(
    height_mm: float,
) -> None:
    perception = Perception(CONFIG)
    m = perception.measure(shoot(height_mm, 0.7), tilt=False, max_yaw_deg=30.0)
    assert m.pair is not None
    # a pair off the peek height is fitted again at its own height, one at it is not
    assert (m.pair.fit_height_mm == CONFIG.peek_height_mm) == (height_mm == CONFIG.peek_height_mm)
    assert m.quality is not None
    assert m.quality.confidence > 0.5
    report = m.report(CONFIG)
    assert report.height_mm == pytest.approx(m.pair.height_mm, abs=1e-3)
    assert set(report.quality) == {"residual", "completeness", "radius_error"}


@pytest.mark.parametrize(
    "height_mm",
    [pytest.param(19.5, marks=MODEL_READS_HIGH), 25.0, pytest.param(31.0, marks=MODEL_READS_HIGH)],
)
def test_the_shipped_model_reads_the_height_and_offset(height_mm: float) -> None:
    m = Perception(CONFIG).measure(shoot(height_mm, 0.7), tilt=False, max_yaw_deg=30.0)
    assert m.pair is not None
    assert m.pair.height_mm == pytest.approx(height_mm, rel=HEIGHT_REL)
    # the offset (tool moved +x: the pair appears at -u) in mm at the pair's own height
    assert m.pair.offset_mm[0] == pytest.approx(-0.7, abs=OFFSET_MM)


@pytest.mark.parametrize("height_mm", [19.5, 25.0, 31.0])
def test_the_exact_masks_give_the_height_and_offset(height_mm: float) -> None:
    """The renderer's own knob masks through the same fit: the height from the trusted
    lines within 1 % (today +0.45 %) and the offset within 0.02 mm (0.016 at 19.5 mm), so
    what the shipped model's reading adds beyond is the model's."""
    frame = shoot_frame(height_mm, 0.7)
    exact = OracleSegmenter()
    exact.masks = [k.mask for k in frame.knobs]
    m = Perception(CONFIG, exact).measure(frame.image, tilt=False, max_yaw_deg=30.0)
    assert m.pair is not None
    assert m.pair.height_mm == pytest.approx(height_mm, rel=0.01)
    assert m.pair.offset_mm[0] == pytest.approx(-0.7, abs=0.02)


def test_without_a_pitch_range_only_the_peek_height_counts() -> None:
    fixed = CONFIG.model_copy(update={"pitch_range": 0.0})
    kept = Perception(fixed).measure(shoot(19.5, 0.7), tilt=False, max_yaw_deg=30.0)
    assert kept.pair is not None
    assert kept.pair.fit_height_mm == 25.0  # measured, but not fitted again there
    refit = Perception(CONFIG).measure(shoot(19.5, 0.7), tilt=False, max_yaw_deg=30.0)
    assert refit.pair is not None
    # fitted again at the height the peek height's fit measured (how close that is to the
    # truth is the test above's); the trusted lines give the same height from either fit
    assert refit.pair.fit_height_mm == pytest.approx(kept.pair.height_mm, rel=1e-9)
    assert refit.pair.height_mm == pytest.approx(kept.pair.height_mm, rel=0.01)
    assert abs(kept.pair.height_mm - 19.5) < 0.25 * abs(25.0 - 19.5)  # not the peek height
    # the peek height's fit reads the offset at the wrong scale (the chords keep the radius's
    # error out of the centre across the pair, so what is left is mostly the scale, 22 %)
    assert abs(kept.pair.offset_mm[0] + 0.7) > 2 * abs(refit.pair.offset_mm[0] + 0.7)
    near = Perception(CONFIG).measure(shoot(14.0), tilt=False, max_yaw_deg=30.0)
    assert near.pair is None  # beyond the range: refused, naming the range
    assert near.error is not None
    assert re.search(r"camera 14\.\d mm above its knob tops, outside 16\.7-50\.0 mm", near.error)
