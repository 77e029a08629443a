"""The training data helpers that need no torch: soft targets and the peek views."""

from __future__ import annotations

import numpy as np

from perception.train.data import (
    EDGE_BAND_WEIGHT,
    PEEK_HEIGHT_MM,
    PEEK_OFFSET_MM,
    PEEK_YAW_DEG,
    TRUSTED_EDGE_FACTOR,
    peek_view,
    soft_targets,
)


def test_soft_targets_keep_the_coverage_of_edge_pixels() -> None:
    coverage = np.zeros((1, 32, 32), dtype=np.float32)
    coverage[0, 8:24, 8:20] = 1.0
    coverage[0, 8:24, 20] = 0.3  # the edge lies 0.3 of a pixel into column 20
    coverage[0, 8:24, 7] = 0.8
    out = soft_targets(coverage)
    assert out.shape == (4, 32, 32)
    np.testing.assert_allclose(out[:3].sum(axis=0), 1.0, atol=1e-6)
    assert out[1, 16, 14] == 1.0  # interior: knob top
    np.testing.assert_allclose(out[2, 16, 20], 0.3)  # under half covered: still its share
    np.testing.assert_allclose(out[0, 16, 20], 0.7)
    np.testing.assert_allclose(out[2, 16, 7], 0.8)
    assert out[0, 0, 0] == 1.0
    # the knob is left of the centre: its right rim is the one Algorithm 1 reads
    assert out[3, 16, 20] == EDGE_BAND_WEIGHT * TRUSTED_EDGE_FACTOR
    assert out[3, 16, 7] == EDGE_BAND_WEIGHT
    assert out[3, 16, 14] == 1.0
    assert out[3, 0, 0] == 1.0


def test_soft_targets_of_no_knob_are_background() -> None:
    out = soft_targets(np.zeros((0, 16, 16), dtype=np.float32))
    assert (out[0] == 1).all()
    assert (out[1:3] == 0).all()
    assert (out[3] == 1).all()


def test_peek_views_are_seeded_and_near_a_pair() -> None:
    a = peek_view(np.random.default_rng([1, 5, 1]), 7)
    assert a == peek_view(np.random.default_rng([1, 5, 1]), 7)
    for i in range(20):
        scene, view, _ = peek_view(np.random.default_rng([1, i, 1]), i)
        target = scene.bricks[0]
        nearest = min(
            max(abs(view.x_mm - mx), abs(view.y_mm - my))
            for mx, my in (target.pair_midpoint_mm(p) for p in range(target.kind.pair_count))
        )
        assert nearest <= PEEK_OFFSET_MM + 1e-9
        assert abs(view.yaw_deg) <= PEEK_YAW_DEG
        assert PEEK_HEIGHT_MM[0] <= view.height_mm <= PEEK_HEIGHT_MM[1]
        assert view.seed == i


def test_the_trusted_rim_quarters_weigh_more() -> None:
    """A knob right of and below the frame centre: Algorithm 1 reads its left and upper
    bounding lines, so with a trusted factor the band there weighs that much more."""
    coverage = np.zeros((1, 64, 64), dtype=np.float32)
    vv, uu = np.mgrid[0:64, 0:64]
    coverage[0][(uu - 44) ** 2 + (vv - 40) ** 2 <= 81] = 1.0
    assert TRUSTED_EDGE_FACTOR == 2.0  # the shipped recipe
    assert (soft_targets(coverage, trusted_factor=1.0)[3] <= EDGE_BAND_WEIGHT).all()
    out = soft_targets(coverage)
    assert out[3, 40, 35] == EDGE_BAND_WEIGHT * 2.0  # left rim
    assert out[3, 31, 44] == EDGE_BAND_WEIGHT * 2.0  # upper rim
    assert out[3, 40, 53] == EDGE_BAND_WEIGHT  # right rim
    assert out[3, 49, 44] == EDGE_BAND_WEIGHT  # lower rim
    assert out[3, 40, 44] == 1.0
