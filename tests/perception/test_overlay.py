"""The one drawing of a measurement, as the CLI, the live view and the recording use it."""

from __future__ import annotations

import math

import cv2
import numpy as np

from api.overlay import annotate_jpeg
from eif_exec.recorder.foxglove import image_annotations
from perception.camera import CameraConfig
from perception.knob_fit import Knob
from perception.overlay import ERROR, KNOB, Circle, Cross, Dot, Polyline, Text, draw, overlay
from perception.pipeline import Measurement
from perception.report import MeasurementReport

REPORT = MeasurementReport.model_validate(
    {
        "image": "f",
        "knobs": [{"u": 200.0, "v": 240.0, "r": 60.0}, {"u": 440.0, "v": 240.0, "r": 61.0}],
        "pair_midpoint": [320.0, 240.0],
        "yaw_deg": 0.25,
        "offset_mm": [0.012, -0.034],
        "reflection": [300.0, 200.0],
        "reference_px": [322.0, 238.0],
        "reflection_reference_px": [319.0, 241.5],
    }
)


def test_the_drawing_shows_knobs_pair_centre_reflection_and_offset() -> None:
    shapes = overlay(REPORT)
    assert [type(s) for s in shapes] == [Circle, Circle, Dot, Cross, Polyline, Circle, Cross, Text]
    assert shapes[0] == Circle((200.0, 240.0), 60.0, KNOB)
    text = shapes[-1]
    assert isinstance(text, Text)
    assert text.text == "dx +0.012 mm  dy -0.034 mm  yaw +0.25 deg"
    failed = overlay(MeasurementReport(image="f", error="no knob pair in view"))
    assert failed == [Text((8.0, 24.0), "no knob pair in view", ERROR)]


def test_the_recording_and_the_live_view_draw_the_same_shapes() -> None:
    shapes = overlay(REPORT)
    ann = image_annotations(0, REPORT)
    assert len(ann["circles"]) == sum(isinstance(s, Circle) for s in shapes)
    assert len(ann["points"]) == sum(isinstance(s, Dot | Cross | Polyline) for s in shapes)
    assert [t["text"] for t in ann["texts"]] == [s.text for s in shapes if isinstance(s, Text)]

    image = np.full((480, 640, 3), 80, np.uint8)
    ok, buf = cv2.imencode(".png", image)  # lossless, so the two drawings compare exactly
    assert ok
    live = cv2.imdecode(np.frombuffer(annotate_jpeg(buf.tobytes(), REPORT), np.uint8), 1)
    assert live is not None
    expected = draw(image, shapes)
    # the live view re-encodes as JPEG: equal up to its loss, and far from the bare frame
    assert np.abs(live.astype(int) - expected.astype(int)).mean() < 2.0
    assert np.abs(expected.astype(int) - image.astype(int)).mean() > 1.0
    assert tuple(expected[240, 200 - 60]) == (round(0.25 * 255), round(0.95 * 255), 26)


def test_the_report_leaves_out_what_is_not_finite() -> None:
    m = Measurement(
        image="f",
        knobs=[Knob(1.0, 2.0, 3.0), Knob(math.nan, 2.0, 3.0)],
        reflection=(math.inf, 1.0),
    )
    report = m.report(CameraConfig())
    assert [(k.u, k.v, k.r) for k in report.knobs] == [(1.0, 2.0, 3.0)]
    assert report.reflection is None
    assert report.reference_px == (320.0, 240.0)
    assert "reference_px" not in report.cli_json()
