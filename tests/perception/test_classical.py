"""The classical knob segmenter on the real legoscope-studs frames and on synthetic input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from perception.labels import list_labelled, load_yolo_polygons
from perception.metrics import match_masks, mean_matched_iou
from perception.segment.base import Segmenter
from perception.segment.classical import ClassicalSegmenter

DATASETS = Path(__file__).resolve().parents[3] / "shared" / "datasets"
DATASET_ASPECT = 1.2
"""Vertical / horizontal knob radius in these frames (640x480 stretched to 640x640)."""
MIN_HIT_FRACTION = 0.8
"""Measured 58/63 = 0.92 of the frames with labelled knobs (benchmarks/bench_classical.py)."""
MIN_MEAN_IOU = 0.55
"""Measured 0.663."""


def test_satisfies_protocol_and_default_radius_scales_with_width() -> None:
    segmenter: Segmenter = ClassicalSegmenter()
    assert isinstance(segmenter, ClassicalSegmenter)
    assert segmenter.radius_for(640) == pytest.approx(79.68, abs=0.01)
    assert segmenter.radius_for(320) == pytest.approx(39.84, abs=0.01)
    assert ClassicalSegmenter(50.0).radius_for(320) == 50.0
    with pytest.raises(ValueError, match="radius"):
        ClassicalSegmenter(0.0)


def test_grey_frame_has_no_knobs() -> None:
    assert ClassicalSegmenter().segment(np.full((480, 640, 3), 128, dtype=np.uint8)) == []


def test_synthetic_knob_with_rim_is_found() -> None:
    image = np.full((480, 640, 3), 200, dtype=np.uint8)  # grey tool
    cv2.rectangle(image, (150, 20), (490, 460), (40, 80, 200), -1)  # brick top
    cv2.circle(image, (300, 240), 80, (30, 60, 150), 3)  # the knob's darker rim
    truth = np.zeros((480, 640), dtype=np.uint8)
    cv2.circle(truth, (300, 240), 80, 1, -1)
    masks = ClassicalSegmenter().segment(image)
    assert masks
    assert masks[0].shape == (480, 640)
    assert mean_matched_iou(masks[:1], [truth.astype(bool)]) > 0.9


def test_real_frames_mostly_match_a_labelled_knob() -> None:
    if not DATASETS.is_dir():
        pytest.skip(f"{DATASETS} is absent")
    segmenter = ClassicalSegmenter(aspect=DATASET_ASPECT)
    hits = labelled = 0
    ious = []
    for frame in list_labelled(DATASETS / "legoscope-studs"):
        read = cv2.imread(str(frame.image))
        assert read is not None
        image = np.asarray(read, dtype=np.uint8)
        truth = load_yolo_polygons(frame.label, image.shape[1], image.shape[0])
        pred = segmenter.segment(image)
        assert all(m.shape == image.shape[:2] and m.dtype == np.bool_ for m in pred)
        ious.append(mean_matched_iou(pred, truth))
        if truth:
            labelled += 1
            hits += any(iou > 0.5 for _, _, iou in match_masks(pred, truth))
    assert hits / labelled >= MIN_HIT_FRACTION
    assert np.mean(ious) >= MIN_MEAN_IOU
