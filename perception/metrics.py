"""Instance-mask quality: IoU, one-to-one matching, and centre errors (all in px).

``mean_matched_iou`` is the figure reported for segmenters: predictions are matched one
to one to ground-truth knobs greedily by IoU (only pairs with IoU > 0), each truth scores
the IoU of its match or 0 when unmatched, and the mean is over the truths. So a missing
knob costs as much as a wrong one; extra predictions are not penalised by this number
(see ``match_masks`` to count them).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

Mask = NDArray[np.bool_]


def _check_same_shape(a: Mask, b: Mask) -> None:
    if a.shape != b.shape:
        raise ValueError(f"mask shapes differ: {a.shape} vs {b.shape}")


def mask_iou(a: Mask, b: Mask) -> float:
    """|a n b| / |a u b| of two same-shape boolean masks; 0.0 when both are empty."""
    _check_same_shape(a, b)
    union = int(np.count_nonzero(a | b))
    if union == 0:
        return 0.0
    return int(np.count_nonzero(a & b)) / union


def match_masks(pred: Sequence[Mask], truth: Sequence[Mask]) -> list[tuple[int, int, float]]:
    """One-to-one matches ``(pred_index, truth_index, iou)``, greedy by decreasing IoU.

    Pairs with IoU 0 are never matched. Ties break by the lower (pred, truth) index, so
    the result is deterministic. Sorted by truth index.
    """
    pairs = sorted(
        (
            (-iou, i, j)
            for i, p in enumerate(pred)
            for j, t in enumerate(truth)
            if (iou := mask_iou(p, t)) > 0
        ),
    )
    used_pred: set[int] = set()
    used_truth: set[int] = set()
    matches: list[tuple[int, int, float]] = []
    for neg_iou, i, j in pairs:
        if i not in used_pred and j not in used_truth:
            used_pred.add(i)
            used_truth.add(j)
            matches.append((i, j, -neg_iou))
    return sorted(matches, key=lambda m: m[1])


def mean_matched_iou(pred: Sequence[Mask], truth: Sequence[Mask]) -> float:
    """Mean over the truths of their matched IoU (0 for an unmatched truth).

    With no truths the frame has nothing to find: 1.0 when there are no predictions
    either, else 0.0 (every prediction is a false positive).
    """
    if not truth:
        return 1.0 if not pred else 0.0
    return sum(iou for _, _, iou in match_masks(pred, truth)) / len(truth)


def mask_centroid(mask: Mask) -> tuple[float, float]:
    """The (u, v) centroid of a mask in px; ``ValueError`` for an empty mask."""
    vs, us = np.nonzero(mask)
    if us.size == 0:
        raise ValueError("centroid of an empty mask")
    return float(us.mean()), float(vs.mean())


def centroid_distance(a: Mask, b: Mask) -> float:
    """Euclidean distance between two masks' centroids, px; ``ValueError`` if either is empty."""
    (ua, va), (ub, vb) = mask_centroid(a), mask_centroid(b)
    return math.hypot(ua - ub, va - vb)


def matched_centroid_errors(pred: Sequence[Mask], truth: Sequence[Mask]) -> list[float]:
    """Centroid distance (px) of every matched pair of ``match_masks``, in truth order."""
    return [centroid_distance(pred[i], truth[j]) for i, j, _ in match_masks(pred, truth)]
