"""Mask IoU, one-to-one matching and centroid errors."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from perception.metrics import (
    centroid_distance,
    mask_centroid,
    mask_iou,
    match_masks,
    matched_centroid_errors,
    mean_matched_iou,
)


def box(u0: int, v0: int, u1: int, v1: int, shape: tuple[int, int] = (40, 40)) -> NDArray[np.bool_]:
    mask = np.zeros(shape, dtype=bool)
    mask[v0:v1, u0:u1] = True
    return mask


def test_iou_basics() -> None:
    a = box(0, 0, 10, 10)
    assert mask_iou(a, a) == 1.0
    assert mask_iou(a, box(20, 20, 30, 30)) == 0.0
    assert mask_iou(a, box(5, 0, 15, 10)) == pytest.approx(50 / 150)
    empty = np.zeros((40, 40), dtype=bool)
    assert mask_iou(empty, empty) == 0.0
    with pytest.raises(ValueError, match="shapes"):
        mask_iou(a, np.zeros((4, 4), dtype=bool))


def test_matching_is_one_to_one_and_prefers_higher_iou() -> None:
    truth = [box(0, 0, 10, 10), box(20, 0, 30, 10)]
    # pred 0 overlaps truth 0 a little and truth 1 well; pred 1 overlaps truth 1 best.
    pred = [box(0, 0, 30, 10), box(20, 0, 30, 10), box(0, 30, 5, 35)]
    matches = match_masks(pred, truth)
    assert matches == [(0, 0, pytest.approx(1 / 3)), (1, 1, 1.0)]
    assert mean_matched_iou(pred, truth) == pytest.approx((1 / 3 + 1) / 2)


def test_unmatched_truth_counts_as_zero() -> None:
    truth = [box(0, 0, 10, 10), box(20, 20, 30, 30)]
    assert mean_matched_iou([truth[0]], truth) == pytest.approx(0.5)
    assert mean_matched_iou([], truth) == 0.0
    assert mean_matched_iou([], []) == 1.0
    assert mean_matched_iou([truth[0]], []) == 0.0


def test_centroids() -> None:
    assert mask_centroid(box(0, 0, 3, 5)) == (1.0, 2.0)
    assert centroid_distance(box(0, 0, 2, 2), box(3, 4, 5, 6)) == pytest.approx(5.0)
    truth = [box(0, 0, 10, 10)]
    assert matched_centroid_errors([box(1, 0, 11, 10)], truth) == [pytest.approx(1.0)]
    with pytest.raises(ValueError, match="empty"):
        mask_centroid(np.zeros((3, 3), dtype=bool))
