"""Accuracy of the perception pipeline on labelled real frames, and the per-axis error
statistics of the paper's measurement-accuracy protocol.

``evaluate_labelled``: over a folder in the ``images/`` + ``labels/`` layout (YOLO polygons,
``perception.labels``), the mean matched mask IoU, how many frames give a knob pair, and the
median distance (px) between the pair midpoint from the predicted masks and from the
labelled masks (both through ``fit_knobs`` + ``pair_pose`` with the same config). A frame
whose size differs from the config's intrinsics is resized to it first (and its labels are
rasterised at that size), so a config with square pixels can evaluate stretched frames.

``axis_report``: one axis's errors (measured - commanded) as the protocol reports them (the
sample standard deviation, the mean, the largest absolute error, the frames that failed).
The protocol itself runs in the simulator: on rendered frames in
``sim.experiments.sweep``, through the drivers in ``sim.experiments.accuracy``.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from eif_exec.core.errors import PerceptionError
from perception.camera import CameraConfig
from perception.frames import conform
from perception.knob_fit import fit_knobs
from perception.labels import LabelledFrame, list_labelled, load_yolo_polygons
from perception.metrics import mean_matched_iou
from perception.pair import REFIT_BEYOND, PairPose, locate_pair
from perception.pipeline import Perception, read_frame
from perception.segment.base import Image, Mask, Segmenter

Transform = Callable[[Image, list[Mask]], tuple[Image, list[Mask]]]
"""A change of a frame and its labelled masks alike (exposure, scale, glare, ...)."""

AXES = ("x", "y", "yaw", "pitch", "roll")
UNITS = {"x": "mm", "y": "mm", "yaw": "deg", "pitch": "deg", "roll": "deg"}
LEGOSCOPE_ASPECT = 1.18
"""How much taller than wide knobs appear in the ``legoscope-studs`` frames (640x640 px,
stretched from the camera's video)."""


# --- labelled real frames ------------------------------------------------------------------


@dataclass(frozen=True)
class LabelledFrameResult:
    """One labelled frame: mask IoU, the pairs found, and the pipeline's timings (ms)."""

    image: str
    iou: float
    labelled_knobs: int
    predicted_knobs: int
    pair: tuple[float, float] | None
    """Midpoint (u, v) px of the pair from the predicted masks; None: no pair."""
    labelled_pair: tuple[float, float] | None
    """Midpoint (u, v) px of the pair from the labelled masks; None: no pair."""
    midpoint_error_px: float | None
    """Distance between the two midpoints, px; None when either pair is missing."""
    timings_ms: dict[str, float]
    confidence: float | None = None
    """The predicted pair's confidence (``perception.quality``); None: no pair."""
    accepted: bool | None = None
    """The reading is accepted at the config's threshold (``Perception.min_confidence``)."""


@dataclass(frozen=True)
class LabelledReport:
    """Summary of ``evaluate_labelled``; ``frames`` holds the per-frame results."""

    folder: str
    frame_size: tuple[int, int]
    """(width, height) px the frames were measured at."""
    mean_iou: float
    frames_with_pair: int
    frames_with_labelled_pair: int
    median_midpoint_error_px: float | None
    median_total_ms: float
    frames: list[LabelledFrameResult] = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def as_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["n_frames"] = self.n_frames
        return out


def legoscope_config(base: CameraConfig | None = None) -> CameraConfig:
    """``base`` (default: the default camera) sized for the ``legoscope-studs`` frames.

    The frames are 640x640 px with knobs ``LEGOSCOPE_ASPECT`` times taller than wide;
    ``evaluate_labelled`` resizes them to 640 x round(640 / 1.18) = 542 px, so pixels are
    square again and Algorithm 1's circle model and the default fx = fy hold. (The
    alternative, fy = 1.18 fx at 640x640, would leave the knobs elliptic, which the
    circle fit does not model.) ``frames: stretch`` makes ``perceive`` do the same resize.
    """
    config = base or CameraConfig()
    height = round(config.intrinsics.width / LEGOSCOPE_ASPECT)
    intrinsics = config.intrinsics.model_copy(update={"height": height, "cy": None})
    # another camera: ``base``'s opening mask is its own tool's
    update = {"intrinsics": intrinsics, "frames": "stretch", "opening_mask": None}
    return config.model_copy(update=update)


def _pair_or_none(masks: Sequence[Mask], config: CameraConfig) -> PairPose | None:
    try:
        return locate_pair(masks, fit_knobs(masks, config), config)[0]
    except PerceptionError:
        return None


def evaluate_labelled(
    folder: str | Path,
    segmenter: Segmenter,
    config: CameraConfig,
    frames: Sequence[LabelledFrame] | None = None,
    transform: Transform | None = None,
    *,
    pitch_range: float | None = None,
    refit_beyond: float = REFIT_BEYOND,
) -> LabelledReport:
    """Segmentation and pair accuracy of ``segmenter`` on a labelled folder (see the module),
    or on ``frames`` of it only (e.g. a held-out split); ``transform`` changes each frame
    and its labelled masks alike before they are measured (``benchmarks/bench_robust.py``).
    ``pitch_range`` and ``refit_beyond`` as ``Perception.measure`` takes them (the servo
    passes its own).

    Raises ``PerceptionError`` when the folder has no labelled frame or a frame is unreadable.
    """
    frames = list(frames) if frames is not None else list_labelled(folder)
    if not frames:
        raise PerceptionError(f"{folder}: no labelled frames (images/ + labels/)")
    size = (config.intrinsics.width, config.intrinsics.height)
    perception = Perception(config, segmenter)
    results: list[LabelledFrameResult] = []
    for frame in frames:
        image = conform(read_frame(frame.image), size, "stretch")
        truth = load_yolo_polygons(frame.label, *size)
        if transform is not None:
            image, truth = transform(image, truth)
        m = perception.measure(
            image, frame.image.name, pitch_range=pitch_range, refit_beyond=refit_beyond
        )
        labelled = _pair_or_none(truth, config)
        error = None
        if m.pair is not None and labelled is not None:
            (u, v), (lu, lv) = m.pair.midpoint_px, labelled.midpoint_px
            error = math.hypot(u - lu, v - lv)
        results.append(
            LabelledFrameResult(
                image=frame.image.name,
                iou=mean_matched_iou(m.masks, truth),
                labelled_knobs=len(truth),
                predicted_knobs=len(m.masks),
                pair=None if m.pair is None else m.pair.midpoint_px,
                labelled_pair=None if labelled is None else labelled.midpoint_px,
                midpoint_error_px=error,
                timings_ms=m.timings_ms,
                confidence=None if m.quality is None else m.quality.confidence,
                accepted=m.accepted if m.pair is not None else None,
            )
        )
    errors = [r.midpoint_error_px for r in results if r.midpoint_error_px is not None]
    return LabelledReport(
        folder=str(folder),
        frame_size=size,
        mean_iou=statistics.fmean(r.iou for r in results),
        frames_with_pair=sum(r.pair is not None for r in results),
        frames_with_labelled_pair=sum(r.labelled_pair is not None for r in results),
        median_midpoint_error_px=statistics.median(errors) if errors else None,
        median_total_ms=statistics.median(r.timings_ms["total"] for r in results),
        frames=results,
    )


# --- the protocol's per-axis statistics ----------------------------------------------------


@dataclass(frozen=True)
class AxisReport:
    """Error statistics of one axis; ``unit`` is mm (x, y) or deg (yaw, pitch, roll)."""

    axis: str
    unit: str
    commanded: int
    """Frames commanded on this axis."""
    failed: int
    """Frames that gave no measurement for this axis."""
    std: float | None
    """Sample standard deviation of the error (None with fewer than two measurements)."""
    mean: float | None
    """Mean error (a bias: what one aligned reading did not calibrate away)."""
    max_abs: float | None
    """Largest absolute error."""
    errors: list[float] = field(default_factory=list, repr=False)
    """Every measured error (measured - commanded), in sweep order."""


def axis_report(name: str, commanded: int, errors: Sequence[float]) -> AxisReport:
    """Statistics of one axis's errors (measured - commanded) over ``commanded`` frames."""
    n = len(errors)
    return AxisReport(
        axis=name,
        unit=UNITS[name],
        commanded=commanded,
        failed=commanded - n,
        std=statistics.stdev(errors) if n >= 2 else None,
        mean=statistics.fmean(errors) if n else None,
        max_abs=max(abs(e) for e in errors) if n else None,
        errors=list(errors),
    )
