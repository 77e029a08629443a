"""What ``eif-exec adapt`` needs besides training: the labelled frames of a cell (YOLO
polygons or pose keypoints, detected from the files), which of them it trains on, how a
model reads the others (before and after), and the report written beside the model.

None of this imports torch: the fine-tune itself is ``perception.train.adapt``.

Frames: the images of ``--frames DIR`` that have a label file ``--labels DIR/STEM.txt``
(images without one are unlabelled and left out). Each is brought to the camera config's
size by its ``frames`` policy and its labels rasterised at that size, as
``perception.evaluate`` does. A frame's truth: the pair midpoint of its labelled masks
(polygons, through the same fit as the model's masks) or the middle of its two facing
edge points (pose). Copies of one source frame (Roboflow's ``_jpg.rf.`` suffix) stay
together: the frames trained on are whole source frames, spread evenly over the recording
(``training_sources``), and the report is on the other sources only.
"""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from eif_exec.core.errors import PerceptionError
from perception.camera import CameraConfig
from perception.frames import conform
from perception.knob_fit import fit_knobs
from perception.labels import (
    IMAGE_SUFFIXES,
    label_format,
    load_pose_keypoints,
    load_yolo_polygons,
    pair_midpoint,
    pose_masks,
    source_frame,
)
from perception.pair import locate_pair
from perception.pipeline import Perception, annotate, read_frame
from perception.quality import MAX_ACCEPTED_ERROR_PX
from perception.segment.base import Image, Mask

MIN_TRAINING_SOURCES = 1
MAX_TRAINING_SOURCES = 10


@dataclass(frozen=True)
class CellFrame:
    """One labelled frame of the cell at the camera config's size."""

    name: str
    source: str
    image: Image
    masks: list[Mask]
    """The labelled knob tops (polygons), or the two a pose label implies."""
    region: Mask | None
    """Where the labels speak (pose labels: around the pair); None: the whole frame."""
    truth: tuple[float, float] | None
    """The labelled pair midpoint (px); None: the labels give no pair."""
    label_format: str


OPENING_MAX_LABELLED_OUTSIDE = 0.05
"""A measured opening that leaves more than this share of the labelled knob pixels outside
it is not the tool's: a labelled knob top is seen, so it is inside the opening."""


def opening_contradicts(mask: NDArray[np.bool_], labelled: Sequence[CellFrame]) -> str | None:
    """How a measured opening ``mask`` contradicts what the ``labelled`` frames show (None:
    it does not): more than ``OPENING_MAX_LABELLED_OUTSIDE`` of the labelled knob pixels
    outside it. Only polygon labels say which pixels are seen (a knob's visible top); pose
    and geometry labels are whole discs, parts of them hidden by the tool, and a pair's
    midpoint may lie behind the tool's tooth."""
    knobs = outside = 0
    for f in labelled:
        if f.label_format != "polygon":
            continue
        for m in f.masks:
            if m.shape == mask.shape:
                knobs += int(np.count_nonzero(m))
                outside += int(np.count_nonzero(m & ~mask))
    if knobs and outside / knobs > OPENING_MAX_LABELLED_OUTSIDE:
        return f"leaves {outside / knobs:.0%} of the labelled knob pixels out"
    return None


AGREE_MIN_SEEN = 0.5
"""A pose label's disc is narrowed to the base model's mask only where that mask covers at
least this share of it; a knob the base model hardly sees keeps its disc as drawn."""


def agreed_with(
    frames: Sequence[CellFrame], base: Perception
) -> tuple[list[CellFrame], float | None]:
    """``frames`` with their pose labels trained only where they and ``base``'s masks agree.

    A pose label's discs are whole knobs drawn from two points: larger than the knob tops
    the tool lets the camera see, over a knob's side where it is seen at a slant and over
    the tool's tooth where it hides the knob. The base model's masks are knob tops, but in
    a new look they miss parts and spill over. So what ``base`` segments outside the discs
    (a spill, or another knob the label does not speak for) is left out of training (the
    frame's region), and so is what a disc holds that ``base`` does not, where ``base``
    sees at least ``AGREE_MIN_SEEN`` of that disc; a knob ``base`` hardly sees keeps its
    disc, so a look the base model cannot read still learns from the labels. Other labels
    (polygons, geometry, readings) are returned as they are. Also returns the share of the
    pose discs' pixels still trained as knob (None: no pose label)."""
    out = []
    kept = total = 0
    for f in frames:
        if f.label_format != "pose" or f.region is None:
            out.append(f)
            continue
        seen = np.zeros(f.region.shape, bool)
        for m in base.segmenter.segment(f.image):
            seen |= m
        discs = np.zeros_like(seen)
        for m in f.masks:
            discs |= m
        region = f.region & ~(seen & ~discs)
        for m in f.masks:
            if np.count_nonzero(m & seen) >= AGREE_MIN_SEEN * np.count_nonzero(m):
                region &= ~(m & ~seen)
        kept += int(np.count_nonzero(discs & region))
        total += int(np.count_nonzero(discs))
        out.append(replace(f, region=region))
    return out, (kept / total if total else None)


def _truth_of_masks(masks: Sequence[Mask], config: CameraConfig) -> tuple[float, float] | None:
    try:
        return locate_pair(masks, fit_knobs(masks, config), config)[0].midpoint_px
    except PerceptionError:
        return None


def load_cell_frames(
    frames_dir: str | Path, labels_dir: str | Path, config: CameraConfig
) -> list[CellFrame]:
    """Every labelled frame of ``frames_dir`` (sorted by name), at ``config``'s size.
    ``PerceptionError`` for a missing folder, no labelled frame, a frame of another size
    that ``config.frames`` refuses, or label files of both formats in one folder (naming
    one of each). An empty label file is of the folder's format: with polygons a frame of
    no knob, with pose keypoints a frame without a labelled pair (left out)."""
    root, labels = Path(frames_dir), Path(labels_dir)
    for folder in (root, labels):
        if not folder.is_dir():
            raise PerceptionError(f"{folder}: no such folder")
    intr = config.intrinsics
    size = (intr.width, intr.height)
    out: list[CellFrame] = []
    labelled = [
        (image_path, label, label_format(label))
        for image_path in sorted(root.iterdir())
        if image_path.suffix.lower() in IMAGE_SUFFIXES
        and (label := labels / f"{image_path.stem}.txt").is_file()
    ]
    formats: dict[str, str] = {}
    for _, label, kind in labelled:
        if kind != "none":
            formats.setdefault(kind, str(label))
    if len(formats) > 1:
        raise PerceptionError(
            f"{labels}: label files of both formats: {formats['polygon']} (polygons) "
            f"and {formats['pose']} (pose keypoints); use one"
        )
    folder_kind = next(iter(formats), "polygon")
    for image_path, label, kind in labelled:
        if kind == "none":  # an empty label file: no knob (polygons), no pair (pose)
            if folder_kind == "pose":
                continue
            kind = "polygon"
        try:
            image = conform(read_frame(image_path), size, config.frames)
        except PerceptionError as exc:
            raise PerceptionError(f"{image_path}: {exc}") from None
        region: Mask | None = None
        if kind == "pose":
            pairs = load_pose_keypoints(label, *size)
            if not pairs:
                continue
            masks, region = pose_masks(pairs[0], *size)
            truth: tuple[float, float] | None = pair_midpoint(pairs[0])
        else:
            masks = load_yolo_polygons(label, *size)
            truth = _truth_of_masks(masks, config)
        out.append(
            CellFrame(image_path.name, source_frame(image_path), image, masks, region, truth, kind)
        )
    if not out:
        raise PerceptionError(f"{root}: no image with a label file in {labels}")
    return out


def training_sources(frames: Sequence[CellFrame], count: int) -> list[str]:
    """``count`` source frames spread evenly over the recording (sorted by name: the first,
    the last and evenly between); ``PerceptionError`` when there are not more sources than
    that (some must be left for the report) or ``count`` is outside 1-10."""
    if not MIN_TRAINING_SOURCES <= count <= MAX_TRAINING_SOURCES:
        raise PerceptionError(
            f"--train: {count} source frames; adapt trains on "
            f"{MIN_TRAINING_SOURCES}-{MAX_TRAINING_SOURCES}"
        )
    sources = sorted({f.source for f in frames})
    if len(sources) <= count:
        raise PerceptionError(
            f"{len(sources)} labelled source frames: label more than --train {count} (the "
            "others are what the report measures the model on), or give --eval-frames"
        )
    if count == 1:
        return [sources[len(sources) // 2]]
    picks = {round(i * (len(sources) - 1) / (count - 1)) for i in range(count)}
    return [sources[i] for i in sorted(picks)]


@dataclass(frozen=True)
class FrameReading:
    name: str
    found: bool
    error_px: float | None
    confidence: float | None
    accepted: bool | None


@dataclass
class Readings:
    """How one model read a set of labelled frames (those whose labels give a pair)."""

    model: str
    min_confidence: float
    frames: list[FrameReading] = field(default_factory=list)

    @property
    def found(self) -> int:
        return sum(r.found for r in self.frames)

    @property
    def median_px(self) -> float | None:
        errors = [r.error_px for r in self.frames if r.error_px is not None]
        return statistics.median(errors) if errors else None

    @property
    def accepted(self) -> int:
        return sum(bool(r.accepted) for r in self.frames)

    @property
    def false_accepts(self) -> int:
        """Readings accepted more than the contract's ``MAX_ACCEPTED_ERROR_PX`` off."""
        return sum(
            bool(r.accepted) and r.error_px is not None and r.error_px > MAX_ACCEPTED_ERROR_PX
            for r in self.frames
        )

    @property
    def worst_accepted_px(self) -> float | None:
        errors = [r.error_px for r in self.frames if r.accepted and r.error_px is not None]
        return max(errors) if errors else None

    def summary(self) -> dict[str, Any]:
        n = len(self.frames)
        median, worst = self.median_px, self.worst_accepted_px
        return {
            "model": self.model,
            "frames": n,
            "found": self.found,
            "found_share": round(self.found / n, 4) if n else None,
            "median_px": None if median is None else round(median, 3),
            "min_confidence": round(self.min_confidence, 4),
            "accepted": self.accepted,
            "false_accepts": self.false_accepts,
            "false_accept_rate": round(self.false_accepts / self.accepted, 4)
            if self.accepted
            else None,
            "worst_accepted_px": None if worst is None else round(worst, 3),
        }

    def line(self) -> str:
        s = self.summary()
        median = "-" if s["median_px"] is None else f"{s['median_px']:.2f} px"
        worst = "-" if s["worst_accepted_px"] is None else f"{s['worst_accepted_px']:.1f} px"
        return (
            f"pair found {s['found']}/{s['frames']}, median midpoint error {median}, "
            f"accepted {s['accepted']} (at {s['min_confidence']:.2f}; worst {worst}, "
            f"{s['false_accepts']} over {MAX_ACCEPTED_ERROR_PX:g} px)"
        )


def read_frames(frames: Sequence[CellFrame], perception: Perception, model: str) -> Readings:
    """``perception``'s readings of ``frames`` against their labelled pair midpoints."""
    readings = Readings(model, perception.min_confidence)
    for f in frames:
        if f.truth is None:
            continue
        m = perception.measure(f.image, f.name, tilt=False)
        error = None
        if m.pair is not None:
            error = math.hypot(
                m.pair.midpoint_px[0] - f.truth[0], m.pair.midpoint_px[1] - f.truth[1]
            )
        readings.frames.append(
            FrameReading(
                f.name,
                m.pair is not None,
                error,
                None if m.quality is None else m.quality.confidence,
                m.accepted if m.pair is not None else None,
            )
        )
    return readings


def report_paths(model: str | Path) -> tuple[Path, Path]:
    """The report's JSON and PNG beside ``model`` (``M.onnx``: ``M.report.json``, ``.png``)."""
    path = Path(model)
    return path.with_suffix(".report.json"), path.with_suffix(".report.png")


def write_report(
    model: str | Path,
    before: Readings,
    after: Readings,
    extra: dict[str, Any],
    examples: Sequence[tuple[Image, Image]],
) -> tuple[Path, Path]:
    """The before/after report beside ``model``: JSON (both summaries, every frame, and
    ``extra``: the mode, the frames trained on, the steps, ...) and a PNG of ``examples``
    (each row a frame as the model before and after read it). Returns both paths."""
    json_path, png_path = report_paths(model)
    doc = {
        **extra,
        "before": {**before.summary(), "frames_read": [asdict(r) for r in before.frames]},
        "after": {**after.summary(), "frames_read": [asdict(r) for r in after.frames]},
    }
    json_path.write_text(json.dumps(doc, indent=2) + "\n")
    cv2.imwrite(str(png_path), montage(examples))
    return json_path, png_path


def montage(rows: Sequence[tuple[Image, Image]], width: int = 320) -> NDArray[np.uint8]:
    """``rows`` of (before, after) frames side by side, each scaled to ``width`` px wide,
    labelled; an empty list gives a small blank image."""
    if not rows:
        return np.zeros((16, 2 * width, 3), np.uint8)
    tiles = []
    for before, after in rows:
        pair = []
        for image, text in ((before, "before"), (after, "after")):
            h = round(image.shape[0] * width / image.shape[1])
            small = cv2.resize(image, (width, h), interpolation=cv2.INTER_AREA)
            cv2.putText(small, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
            pair.append(small)
        tiles.append(np.hstack(pair))
    return np.asarray(np.vstack(tiles), np.uint8)


def example_rows(
    frames: Sequence[CellFrame],
    before: Perception,
    after: Perception,
    count: int = 4,
) -> list[tuple[Image, Image]]:
    """Up to ``count`` frames (spread over ``frames``) annotated by each model."""
    if not frames:
        return []
    step = max(1, len(frames) // count)
    rows = []
    for f in list(frames)[::step][:count]:
        a = annotate(f.image, before.measure(f.image, f.name, tilt=False), before.config)
        b = annotate(f.image, after.measure(f.image, f.name, tilt=False), after.config)
        rows.append((a, b))
    return rows


def _affine(
    image: Image, truth: tuple[float, float], s: float
) -> tuple[Image, tuple[float, float]]:
    h, w = image.shape[:2]
    m = cv2.getRotationMatrix2D((w / 2, h / 2), 0.0, s)
    out = np.asarray(cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR), np.uint8)
    u, v = truth
    return out, (m[0, 0] * u + m[0, 1] * v + m[0, 2], m[1, 0] * u + m[1, 1] * v + m[1, 2])


def _photometric(image: Image, gain: float, g: float) -> Image:
    x = np.clip(image.astype(np.float32) / 255 * gain, 0, 1) ** g
    return np.asarray(x * 255 + 0.5, np.uint8)


CALIBRATION_CHANGES = (
    ("as recorded", 1.0, 1.0, 1.0, 0.0),
    ("exposure x0.5", 1.0, 0.5, 1.0, 0.0),
    ("exposure x2", 1.0, 2.0, 1.0, 0.0),
    ("gamma 0.6", 1.0, 1.0, 0.6, 0.0),
    ("gamma 1.6", 1.0, 1.0, 1.6, 0.0),
    ("scale 0.8", 0.8, 1.0, 1.0, 0.0),
    ("scale 1.25", 1.25, 1.0, 1.0, 0.0),
    ("blur 2 px", 1.0, 1.0, 1.0, 2.0),
    ("scale 1.15, exposure x1.6, blur", 1.15, 1.6, 1.0, 1.5),
)
"""(name, scale, exposure, gamma, blur sigma px): the changes of the training frames a
threshold is calibrated on (the cell's look a little off: another exposure, height, focus).
A scale stands for another height only where the camera has no tool opening mask: it
scales the tool with the scene, which a height change does not, and the mask no longer
fits (readings of the frames scaled by 0.8 came out 9-11 px off at confidence 0.93-0.97
on the simulated other cell: the scaled tool, not the model)."""


def calibration_readings(
    frames: Sequence[CellFrame], perception: Perception
) -> list[tuple[float, float]]:
    """(confidence, error px) of every pair ``perception`` reads in ``frames`` under each of
    ``CALIBRATION_CHANGES`` (those of another scale only without a tool opening mask):
    what ``perception.quality.calibrated_threshold`` is fitted on (the frames trained on,
    never those the report measures)."""
    from perception.opening import has_opening

    out: list[tuple[float, float]] = []
    for f in frames:
        if f.truth is None:
            continue
        tool = has_opening(perception.config, f.image.shape[:2])
        for _, s, gain, g, blur in CALIBRATION_CHANGES:
            if tool and s != 1.0:
                continue
            image, truth = _affine(f.image, f.truth, s) if s != 1.0 else (f.image, f.truth)
            image = _photometric(image, gain, g) if (gain, g) != (1.0, 1.0) else image
            if blur:
                image = np.asarray(cv2.GaussianBlur(image, (0, 0), blur), np.uint8)
            m = perception.measure(image, f.name, tilt=False)
            if m.pair is None or m.quality is None:
                continue
            u, v = m.pair.midpoint_px
            out.append((m.quality.confidence, math.hypot(u - truth[0], v - truth[1])))
    return out
