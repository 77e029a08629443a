"""No labels: ``eif-exec adapt --frames DIR_OR_VIDEO`` without ``--labels`` labels the
cell's frames with the model being adapted, keeping only the readings it can check.

Every frame (the images of a folder, or a video's frames) is read for the knob pair with
the servo's geometry: two knobs one stud apart (``SPACING_TOLERANCE``), at a height
within ``PITCH_RANGE`` of the peek height. A reading is kept only when

- each knob's radius agrees with the measured height (``Quality.radius_error`` at most
  ``MAX_RADIUS_ERROR``: a knob fitted to a part of a mask, or to two, does not);
- each knob's visible edge lies on its circle (``knob_fit.edge_residual_px`` at most
  ``MAX_EDGE_PX``: a mask that runs past the knob, into a shadow or the bore's edge, and a
  centre read off it, do not);
- it agrees with itself under ``AGREEMENT_CHANGES`` (another exposure, gamma, a blur, the
  frame shifted under the tool): each changed frame's pair midpoint, mapped back, within
  ``AGREE_PX`` of the frame's own. A reading the model is unsure of moves when the frame
  changes a little; one it knows does not.

A kept frame's label is its pair's two knobs as discs, in the pose labels' form
(``perception.labels.pose_masks``): training is supervised only around the pair, where the
reading was checked, and the rest of the frame (other knobs, read unchecked) is left out.
Its truth is the reading's midpoint, and the report on labelled frames (``adapt
--eval-frames --eval-labels``) is the only measure of the labels' own error.

The threshold (``agreement_readings``): with no labels to measure readings against, the
adapted model's readings are judged by the same checks, on every frame not trained on (the
kept ones held out and all those the checks dropped): a reading is taken as more than the
contract's 8 px off when the servo's geometry does not find it (no pair within its height
range, knobs whose radius disagrees with it or whose edge lies off their circle, or another
pair) or when the frame's readings
under ``AGREEMENT_CHANGES`` agree on a midpoint more than that from it; the threshold is
the lowest that accepts none of those (``perception.quality.calibrated_threshold``). A
misreading that fits the geometry and agrees with itself under every change is not seen:
no labels cannot tell it from a right one.

Numpy and OpenCV only (torch is the fine-tune's, ``perception.train.adapt``).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import TypeVar

import cv2
import numpy as np

from eif_exec.core.errors import PerceptionError
from perception import opening
from perception.adapt import CellFrame
from perception.camera import CameraConfig
from perception.frames import conform
from perception.knob_fit import edge_residual_px
from perception.labels import IMAGE_SUFFIXES, pose_masks
from perception.pair import PairPose
from perception.pipeline import Perception, read_frame
from perception.quality import MAX_ACCEPTED_ERROR_PX
from perception.segment.base import Image

T = TypeVar("T")
SPACING_TOLERANCE = 0.12
"""Two knobs are a pair within this fraction of one stud (the servo's
``pair_spacing_tolerance``)."""
PITCH_RANGE = 0.2
"""The heights a pair may be read at (the servo's ``pitch_range``)."""
REFIT_BEYOND = 0.03
MAX_YAW_DEG = 40.0
"""As the servo's ``refit_beyond`` and ``max_pair_yaw_deg``."""
MAX_RADIUS_ERROR = 0.1
"""A kept reading's knobs' radii within this fraction of the measured height's."""
MAX_EDGE_PX = 4.0
"""A kept reading's knobs' visible edges within this of their circles (the median): one
pixel of the model's input at 640 px wide, its masks' resolution. (On the other cell's
120 unlabelled frames the kept readings' knobs were 0.2-1.3 px off, but for the three
readings 5.8-11.8 px off the renderer's truth: 6.6-16.1 px.)"""
AGREE_PX = 1.5
"""A kept reading's midpoint moves at most this far under each of ``AGREEMENT_CHANGES``."""
AGREEMENT_CHANGES: tuple[tuple[str, float, float, float, float, float], ...] = (
    ("exposure x0.7", 0.0, 0.0, 0.7, 1.0, 0.0),
    ("exposure x1.4", 0.0, 0.0, 1.4, 1.0, 0.0),
    ("gamma 0.8", 0.0, 0.0, 1.0, 0.8, 0.0),
    ("blur 1 px", 0.0, 0.0, 1.0, 1.0, 1.0),
    ("shifted 6, 4 px", 6.0, 4.0, 1.0, 1.0, 0.0),
    ("shifted -5, -6 px", -5.0, -6.0, 1.0, 1.0, 0.0),
)
"""(name, shift u px, shift v px, exposure, gamma, blur sigma px)."""
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm")
MAX_FRAMES = 200
"""At most this many frames are read (a video's spread over it)."""


def read_unlabelled(path: str | Path, config: CameraConfig) -> list[tuple[str, Image]]:
    """The frames of ``path`` (a folder of images, sorted by name, or a video), at
    ``config``'s size; at most ``MAX_FRAMES``, spread evenly. ``PerceptionError`` for
    nothing readable."""
    p = Path(path)
    intr = config.intrinsics
    size = (intr.width, intr.height)
    named: list[tuple[str, Image]] = []
    if p.is_dir():
        files = [f for f in sorted(p.iterdir()) if f.suffix.lower() in IMAGE_SUFFIXES]
        for f in _spread(files, MAX_FRAMES):
            named.append((f.name, conform(read_frame(f), size, config.frames)))
    elif p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES:
        cap = cv2.VideoCapture(str(p))
        frames = []
        while True:
            ok, image = cap.read()
            if not ok:
                break
            frames.append(np.ascontiguousarray(image, dtype=np.uint8))
        cap.release()
        for i, image in _spread(list(enumerate(frames)), MAX_FRAMES):
            named.append((f"{p.stem}-{i:05d}", conform(image, size, config.frames)))
    else:
        raise PerceptionError(
            f"{p}: not a folder of frames or a video ({', '.join(VIDEO_SUFFIXES)})"
        )
    if not named:
        raise PerceptionError(f"{p}: no frames")
    return named


def _spread(items: list[T], most: int) -> list[T]:
    if len(items) <= most:
        return items
    return [items[round(i * (len(items) - 1) / (most - 1))] for i in range(most)]


NO_PAIR = "no pair that fits the geometry"
RADIUS_OFF = "a knob's radius off the height's"
EDGE_OFF = "a knob's edge off its circle"


def _read(perception: Perception, image: Image, name: str) -> PairPose | None:
    return _checked(perception, image, name)[0]


def _checked(perception: Perception, image: Image, name: str) -> tuple[PairPose | None, str]:
    """The frame's pair reading if it fits the geometry, or None and which check failed:
    ``NO_PAIR``, ``RADIUS_OFF`` (``MAX_RADIUS_ERROR``), ``EDGE_OFF`` (``MAX_EDGE_PX``)."""
    m = perception.measure(
        image,
        name,
        tilt=False,
        max_yaw_deg=MAX_YAW_DEG,
        spacing_tolerance=SPACING_TOLERANCE,
        pitch_range=PITCH_RANGE,
        refit_beyond=REFIT_BEYOND,
    )
    if m.pair is None or m.quality is None:
        return None, NO_PAIR
    if m.quality.radius_error > MAX_RADIUS_ERROR:
        return None, RADIUS_OFF
    blocked = opening.blocked_within(perception.config, image.shape[:2], opening.TOOL_MARGIN_PX)
    for k in m.pair.knobs:
        if not 0 <= k.mask_index < len(m.masks):
            continue
        edge = edge_residual_px(m.masks[k.mask_index], k, blocked)
        if edge is not None and edge > MAX_EDGE_PX:
            return None, EDGE_OFF
    return m.pair, "fits"


def _changed(image: Image, du: float, dv: float, gain: float, g: float, blur: float) -> Image:
    out = image
    if du or dv:
        h, w = image.shape[:2]
        m = np.array([[1, 0, du], [0, 1, dv]], np.float32)
        out = np.asarray(cv2.warpAffine(out, m, (w, h), flags=cv2.INTER_LINEAR), np.uint8)
    if (gain, g) != (1.0, 1.0):
        x = np.clip(out.astype(np.float32) / 255 * gain, 0, 1) ** g
        out = np.asarray(x * 255 + 0.5, np.uint8)
    if blur:
        out = np.asarray(cv2.GaussianBlur(out, (0, 0), blur), np.uint8)
    return out


def check_reading(perception: Perception, image: Image, name: str) -> tuple[PairPose | None, str]:
    """The frame's pair reading if it passes the checks (see the module), and why not."""
    pair, why = _checked(perception, image, name)
    if pair is None:
        return None, why
    u, v = pair.midpoint_px
    for what, du, dv, gain, g, blur in AGREEMENT_CHANGES:
        again = _read(perception, _changed(image, du, dv, gain, g, blur), name)
        if again is None:
            return None, f"no pair when {what}"
        au, av = again.midpoint_px
        if math.hypot(au - du - u, av - dv - v) > AGREE_PX:
            return None, f"moved when {what}"
    return pair, "kept"


def pair_label(pair: PairPose, width: int, height: int) -> tuple[list[np.ndarray], np.ndarray]:
    """``pair``'s two knobs as a pose label's discs and region (``pose_masks``)."""
    a, b = pair.knobs
    d = math.hypot(b.u - a.u, b.v - a.v)
    ux, uy = (b.u - a.u) / d, (b.v - a.v) / d
    points = ((a.u + ux * a.r, a.v + uy * a.r), (b.u - ux * b.r, b.v - uy * b.r))
    return pose_masks(points, width, height)


def pseudo_labels(
    frames: Sequence[tuple[str, Image]], perception: Perception
) -> tuple[list[CellFrame], Counter[str]]:
    """The frames whose readings pass the checks, labelled by them (pose form), and how
    many frames each reason dropped (``kept`` too)."""
    kept: list[CellFrame] = []
    reasons: Counter[str] = Counter()
    for name, image in frames:
        pair, why = check_reading(perception, image, name)
        reasons[why.split(" when ")[0] if pair is None else why] += 1
        if pair is None:
            continue
        h, w = image.shape[:2]
        masks, region = pair_label(pair, w, h)
        kept.append(CellFrame(name, name, image, masks, region, pair.midpoint_px, "pseudo"))
    return kept, reasons


def agreement_readings(
    frames: Sequence[tuple[str, Image]], perception: Perception
) -> list[tuple[float, float]]:
    """(confidence, estimated error px) of ``perception``'s reading of each of ``frames``
    as the report and ``accepted`` read it (``Perception.measure``'s own geometry), for
    ``perception.quality.calibrated_threshold`` without labels (see the module): the
    error is infinite when the servo's geometry finds no such pair (``_read``: none, or
    one more than ``MAX_ACCEPTED_ERROR_PX`` from it) or no changed frame of
    ``AGREEMENT_CHANGES`` gives a pair, else the distance of its midpoint from the changed
    frames' consensus (the median of their midpoints, mapped back: one change that
    misreads, a saturating exposure, does not make a right reading wrong). Frames with no
    pair read give nothing."""
    out: list[tuple[float, float]] = []
    for name, image in frames:
        m = perception.measure(image, name, tilt=False)
        if m.pair is None or m.quality is None:
            continue
        u, v = m.pair.midpoint_px
        checked = _read(perception, image, name)
        if checked is None or math.dist(checked.midpoint_px, (u, v)) > MAX_ACCEPTED_ERROR_PX:
            out.append((m.quality.confidence, math.inf))
            continue
        seen = []
        for _, du, dv, gain, g, blur in AGREEMENT_CHANGES:
            changed = _changed(image, du, dv, gain, g, blur)
            again = perception.measure(changed, name, tilt=False).pair
            if again is not None:
                seen.append((again.midpoint_px[0] - du, again.midpoint_px[1] - dv))
        if not seen:
            out.append((m.quality.confidence, math.inf))
            continue
        cu, cv = np.median(np.array(seen), axis=0)
        out.append((m.quality.confidence, math.hypot(float(cu) - u, float(cv) - v)))
    return out
