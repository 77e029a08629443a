"""One frame to one measurement: segment the knobs, fit them, pose the pair (or a single
knob), read the tilt."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from eif_exec.core.errors import PerceptionError
from perception import opening
from perception.camera import CameraConfig
from perception.frames import conform
from perception.knob_fit import Knob, fit_knobs
from perception.knob_pose import KnobPose, knob_pose
from perception.overlay import draw, overlay
from perception.pair import (
    PAIR_SPACING_TOLERANCE,
    REFIT_BEYOND,
    PairOutOfRangeError,
    PairPose,
    locate_pair,
)
from perception.quality import DEFAULT_MIN_CONFIDENCE, Quality, model_threshold, pair_quality
from perception.report import KnobCircle, MeasurementReport
from perception.segment.base import Image, Mask, Segmenter
from perception.tilt import find_reflection, tilt_deg


def make_segmenter(config: CameraConfig) -> Segmenter:
    """The segmenter the config names (``PerceptionError`` when it cannot be built)."""
    seg = config.segmentation
    if seg.backend == "classical":
        from perception.segment.classical import ClassicalSegmenter

        intr = config.intrinsics
        return ClassicalSegmenter(config.knob_radius_px(), aspect=intr.fy / intr.fx)
    if seg.backend == "yolo":
        if seg.model is None:
            raise PerceptionError("the yolo backend needs segmentation.model: an ONNX export")
        from perception.segment.yolo import YoloSegmenter

        return YoloSegmenter(seg.model, confidence=seg.confidence, iou=seg.iou)
    from perception.segment.onnx_model import OnnxKnobSegmenter

    return OnnxKnobSegmenter(seg.model)  # None: the shipped model


def accept_threshold(config: CameraConfig, segmenter: Segmenter) -> float:
    """The confidence a reading needs to be accepted: the config's
    ``segmentation.min_confidence``, else the model's calibrated one (its ONNX metadata),
    else ``DEFAULT_MIN_CONFIDENCE``; ``PerceptionError`` for a malformed metadata value."""
    if config.segmentation.min_confidence is not None:
        return config.segmentation.min_confidence
    metadata = getattr(segmenter, "metadata", None)
    if isinstance(metadata, dict):
        try:
            value = model_threshold(metadata, str(getattr(segmenter, "path", "model")))
        except ValueError as exc:
            raise PerceptionError(str(exc)) from None
        if value is not None:
            return value
    return DEFAULT_MIN_CONFIDENCE


@dataclass
class Measurement:
    """What one frame shows. ``error`` says why a part is missing (no pair in view, ...)."""

    image: str
    knobs: list[Knob] = field(default_factory=list)
    pair: PairPose | None = None
    quality: Quality | None = None
    """How far the pair reading can be trusted (``perception.quality``; None: no pair)."""
    knob: KnobPose | None = None
    """The single knob's pose, when measured for one knob (``measure(knobs=1)``)."""
    reflection: tuple[float, float] | None = None
    tilt_deg: tuple[float, float] | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    error: str | None = None
    masks: list[Mask] = field(default_factory=list, repr=False)
    nearest_height_mm: float | None = None
    """No pair within the heights searched, but one at this camera height (``error`` says)."""
    nearer_pair: PairPose | None = None
    """That pair, when it puts the camera nearer than the heights searched (not the knobs
    of a brick lower, such as an empty stock slot's: a misread pitch), as measured."""
    accepted: bool | None = None
    """The reading is confident enough to move and press on (``Perception.min_confidence``;
    a single knob's reading, which has no quality, always is); None: nothing read."""

    @property
    def target(self) -> PairPose | KnobPose | None:
        """What the frame was measured for: the pair, or the single knob."""
        return self.pair if self.pair is not None else self.knob

    def report(self, config: CameraConfig | None = None) -> MeasurementReport:
        """This measurement as it travels (events, live view, recording, CLI); with
        ``config``, the references it was measured against. A non-finite value (which no
        fit should give) is left out rather than passed on. A single knob's pose reports
        as the pair's does (its centre as the midpoint; its yaw only when measured)."""
        p = self.target
        yaw = None if p is None else p.yaw_deg
        pair_ok = p is not None and all(
            math.isfinite(c) for c in (*p.midpoint_px, *p.offset_mm, yaw or 0.0)
        )
        return MeasurementReport(
            image=self.image,
            knobs=tuple(
                KnobCircle(u=round(k.u, 3), v=round(k.v, 3), r=round(k.r, 3))
                for k in self.knobs
                if math.isfinite(k.u) and math.isfinite(k.v) and math.isfinite(k.r) and k.r > 0
            ),
            pair_midpoint=_rounded(p.midpoint_px, 3) if p is not None and pair_ok else None,
            yaw_deg=round(yaw, 4) if yaw is not None and pair_ok else None,
            offset_mm=_rounded(p.offset_mm, 5) if p is not None and pair_ok else None,
            reflection=_finite_point(self.reflection, 3),
            tilt_deg=_finite_point(self.tilt_deg, 4),
            timings_ms={k: round(v, 3) for k, v in self.timings_ms.items()},
            error=self.error,
            reference_px=None if config is None else _finite_point(config.pair_reference_px, 3),
            reflection_reference_px=None
            if config is None
            else _finite_point(config.reflection_reference_px, 3),
            height_mm=round(self.pair.height_mm, 3)
            if self.pair is not None and pair_ok and math.isfinite(self.pair.height_mm)
            else None,
            confidence=None if self.quality is None else round(self.quality.confidence, 4),
            quality={} if self.quality is None else self.quality.parts(),
            accepted=self.accepted if pair_ok else None,
        )


def _rounded(p: tuple[float, float], digits: int) -> tuple[float, float]:
    return (round(p[0], digits), round(p[1], digits))


def _finite_point(p: tuple[float, float] | None, digits: int) -> tuple[float, float] | None:
    if p is None or not (math.isfinite(p[0]) and math.isfinite(p[1])):
        return None
    return _rounded(p, digits)


class Perception:
    """The perception pipeline for one camera and tool calibration."""

    def __init__(self, config: CameraConfig, segmenter: Segmenter | None = None) -> None:
        """``PerceptionError`` when the config's tool opening mask cannot be read or is not
        of the intrinsics' size (``perception.opening``)."""
        self.config = config
        intr = config.intrinsics
        opening.blocked(config, (intr.height, intr.width))
        self.segmenter = segmenter if segmenter is not None else make_segmenter(config)
        self.min_confidence = accept_threshold(config, self.segmenter)
        """A pair reading at or above this confidence is ``accepted``."""

    def conform(self, image: Image) -> Image:
        """``image`` at the intrinsics' size, or ``PerceptionError`` naming both sizes."""
        intr = self.config.intrinsics
        return conform(image, (intr.width, intr.height), self.config.frames)

    def measure(
        self,
        image: Image,
        name: str = "frame",
        *,
        tilt: bool = True,
        max_yaw_deg: float | None = None,
        spacing_tolerance: float = PAIR_SPACING_TOLERANCE,
        pitch_range: float | None = None,
        refit_beyond: float = REFIT_BEYOND,
        knobs: int = 2,
        spacing: int = 1,
    ) -> Measurement:
        """Measure one BGR frame; a frame without a knob pair gives ``error``, not a guess.

        A frame of another size than the intrinsics' is brought to it or refused (``error``
        naming both sizes) by ``config.frames`` (``perception.frames``); measure the frame
        ``conform`` returns when its pixels matter (drawing the measurement over it).
        ``max_yaw_deg``, ``spacing_tolerance``, ``pitch_range`` and ``refit_beyond``: which
        pairs qualify, at which heights, refitted when (``locate_pair``). A pair's reading
        carries its ``quality``. ``knobs=1``: the target is a single knob (``knob_pose``:
        ``m.knob``, not ``m.pair``), at the peek height. ``spacing``: the pair's knobs are
        that many studs apart (a spanning pair).
        """
        m = Measurement(image=name)
        t0 = time.perf_counter()
        try:
            image = self.conform(image)
        except PerceptionError as exc:
            m.error = str(exc)
            m.timings_ms = {"total": (time.perf_counter() - t0) * 1e3}
            return m
        m.masks = self.segmenter.segment(image)
        t1 = time.perf_counter()
        m.knobs = fit_knobs(m.masks, self.config)
        t2 = time.perf_counter()
        try:
            if knobs == 1:
                m.knob = knob_pose(
                    m.knobs, self.config, spacing_tolerance=spacing_tolerance, masks=m.masks
                )
            else:
                m.pair, fitted = locate_pair(
                    m.masks,
                    m.knobs,
                    self.config,
                    max_yaw_deg=max_yaw_deg,
                    spacing_tolerance=spacing_tolerance,
                    pitch_range=pitch_range,
                    refit_beyond=refit_beyond,
                    spacing=spacing,
                )
                # the pair's two as it measured them (one side, one radius, the chords), so
                # the knobs reported and drawn are those its midpoint is the middle of
                measured = {k.mask_index: k for k in m.pair.knobs if k.mask_index >= 0}
                m.knobs = [measured.get(k.mask_index, k) for k in fitted]
                m.quality = pair_quality(m.pair, m.masks, self.config)
            m.accepted = m.quality is None or m.quality.confidence >= self.min_confidence
        except PerceptionError as exc:
            m.error = str(exc)
            if isinstance(exc, PairOutOfRangeError):
                m.nearest_height_mm = exc.height_mm
                if exc.height_mm < exc.heights[0]:
                    m.nearer_pair = exc.pair
        t3 = time.perf_counter()
        m.timings_ms = {"segment": (t1 - t0) * 1e3, "fit": (t2 - t1) * 1e3, "pair": (t3 - t2) * 1e3}
        if tilt:
            m.reflection = find_reflection(image, knob_masks=m.masks)
            if m.reflection is not None:
                intr = self.config.intrinsics
                ref = self.config.reflection_reference_px
                m.tilt_deg = tilt_deg(m.reflection, ref, intr.fx, intr.fy)
            m.timings_ms["tilt"] = (time.perf_counter() - t3) * 1e3
        m.timings_ms["total"] = (time.perf_counter() - t0) * 1e3
        return m


def read_frame(path: str | Path) -> Image:
    """A frame from an image file (``PerceptionError`` if it cannot be read as one)."""
    if not Path(path).is_file():
        raise PerceptionError(f"{path}: no such image file")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise PerceptionError(f"{path}: not a readable image")
    return np.ascontiguousarray(image, dtype=np.uint8)


MASK_TINT = (255, 160, 0)
"""BGR tint of the segmented knob masks in ``annotate``."""


def annotate(image: Image, m: Measurement, config: CameraConfig) -> Image:
    """The frame with its knob masks tinted and the measurement's drawing
    (``perception.overlay``) over them."""
    out = image.copy()
    for mask in m.masks:
        out[mask] = (0.6 * out[mask] + 0.4 * np.array(MASK_TINT)).astype(np.uint8)
    return draw(out, overlay(m.report(config)))
