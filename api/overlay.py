"""The live camera's overlay: a frame's measurement drawn on its JPEG with the one drawing of a
measurement (``perception.overlay``, as ``eif-exec perceive --annotate`` and the recording
draw it)."""

from __future__ import annotations

import cv2
import numpy as np

from perception.overlay import draw, overlay
from perception.report import MeasurementReport

JPEG_QUALITY = 85


def annotate_jpeg(jpeg: bytes, report: MeasurementReport | None) -> bytes:
    """``jpeg`` with the overlay drawn; the input unchanged if it does not decode or there
    is no measurement."""
    if report is None:
        return jpeg
    image = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        return jpeg
    drawn = draw(np.ascontiguousarray(image, dtype=np.uint8), overlay(report))
    ok, buf = cv2.imencode(".jpg", drawn, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    return buf.tobytes() if ok else jpeg
