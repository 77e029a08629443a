"""YOLOv8 polygon labels of knob frames, rasterised to instance masks, and a leak-free split.

Label format (one knob per line): ``CLASS x1 y1 x2 y2 ...`` with the vertices normalised to
[0, 1] by the image width (x) and height (y). Blank lines are ignored. Dataset layout::

    FOLDER/images/NAME.jpg     FOLDER/labels/NAME.txt

Augmented copies of one recording frame share the part of the file name before
``_jpg.rf.`` (Roboflow's export suffix); ``split_by_source`` keeps all copies of a source
frame on the same side, since the copies are near-duplicates and would leak otherwise.
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from eif_exec.core.errors import PerceptionError

ROBOFLOW_SUFFIX = "_jpg.rf."
"""What Roboflow inserts between a source frame's name and an augmented copy's hash."""
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
MIN_POLYGON_VERTICES = 3
COORD_SLACK = 1e-3
"""Normalised coordinates may exceed [0, 1] by this much (exporter rounding)."""


def _parse_line(text: str, where: str) -> NDArray[np.float64]:
    """The (N, 2) normalised vertices of one label line; ``PerceptionError`` naming ``where``."""
    fields = text.split()
    try:
        values = [float(f) for f in fields]
    except ValueError as exc:
        raise PerceptionError(f"{where}: non-numeric field in polygon label: {exc}") from exc
    if not values[0].is_integer() or values[0] < 0:
        raise PerceptionError(f"{where}: class id must be a non-negative integer, got {fields[0]}")
    coords = values[1:]
    if len(coords) % 2:
        raise PerceptionError(f"{where}: odd number of coordinates ({len(coords)})")
    if len(coords) < 2 * MIN_POLYGON_VERTICES:
        raise PerceptionError(
            f"{where}: a polygon needs at least {MIN_POLYGON_VERTICES} vertices, "
            f"got {len(coords) // 2}"
        )
    pts = np.asarray(coords, dtype=np.float64).reshape(-1, 2)
    if not np.isfinite(pts).all() or pts.min() < -COORD_SLACK or pts.max() > 1 + COORD_SLACK:
        raise PerceptionError(f"{where}: coordinates must be normalised to [0, 1]")
    return pts


def load_yolo_polygons(label_path: str | Path, width: int, height: int) -> list[NDArray[np.bool_]]:
    """One boolean ``height x width`` mask per polygon line of a YOLO label file.

    Each polygon is scaled to pixels (x * width, y * height) and filled with
    ``cv2.fillPoly`` (the class id is checked but not returned: the data has one class).
    Raises ``PerceptionError`` naming ``file:line`` for a malformed line, and naming the
    file when it cannot be read.
    """
    path = Path(label_path)
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise PerceptionError(f"{path}: cannot read label file: {exc}") from exc
    scale = np.array([width, height], dtype=np.float64)
    masks: list[NDArray[np.bool_]] = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        pts = _parse_line(line, f"{path}:{number}")
        canvas = np.zeros((height, width), dtype=np.uint8)
        cv2.fillPoly(canvas, [np.round(pts * scale).astype(np.int32)], 1)
        masks.append(canvas.astype(bool))
    return masks


def source_frame(image_path: str | Path) -> str:
    """The recording frame an image was derived from: the name before ``_jpg.rf.``, or the stem."""
    name = Path(image_path).name
    head, sep, _ = name.partition(ROBOFLOW_SUFFIX)
    return head if sep else Path(name).stem


@dataclass(frozen=True)
class LabelledFrame:
    """An image and its YOLO polygon label file."""

    image: Path
    label: Path

    @property
    def source(self) -> str:
        """The source frame this image is a copy of (see ``source_frame``)."""
        return source_frame(self.image)


def list_labelled(folder: str | Path) -> list[LabelledFrame]:
    """Every image under ``folder/images`` that has ``folder/labels/STEM.txt``, sorted by name.

    Images without a label file are skipped (they are unlabelled, not negatives); a missing
    ``images`` folder raises ``PerceptionError``.
    """
    root = Path(folder)
    images = root / "images"
    if not images.is_dir():
        raise PerceptionError(f"{root}: no images/ folder")
    frames = []
    for image in sorted(images.iterdir()):
        label = root / "labels" / f"{image.stem}.txt"
        if image.suffix.lower() in IMAGE_SUFFIXES and label.is_file():
            frames.append(LabelledFrame(image, label))
    return frames


def split_by_source(
    frames: Sequence[LabelledFrame], val_fraction: float, seed: int = 0
) -> tuple[list[LabelledFrame], list[LabelledFrame]]:
    """Deterministic (train, validation) split that never separates copies of a source frame.

    The sorted source-frame names are shuffled with ``random.Random(seed)`` and the first
    ``round(val_fraction * n_sources)`` go to validation (at least one when
    ``val_fraction > 0`` and there are two or more sources). The result depends only on the
    set of frames, ``val_fraction`` and ``seed``, not on the input order; both lists keep
    the frames sorted by image path.
    """
    if not 0 <= val_fraction < 1:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    sources = sorted({f.source for f in frames})
    random.Random(seed).shuffle(sources)
    n_val = round(val_fraction * len(sources))
    if val_fraction > 0 and len(sources) > 1:
        n_val = max(n_val, 1)
    val_sources = set(sources[:n_val])
    ordered = sorted(frames, key=lambda f: str(f.image))
    train = [f for f in ordered if f.source not in val_sources]
    val = [f for f in ordered if f.source in val_sources]
    return train, val


SELECTION_SEED = 1
"""``selection_split``'s seed (the held-out split's is 0)."""


def selection_split(
    frames: Sequence[LabelledFrame], val_fraction: float = 0.25, seed: int = 0
) -> tuple[list[LabelledFrame], list[LabelledFrame]]:
    """The split a training recipe is chosen on: the training part of
    ``split_by_source(frames, val_fraction, seed)`` split again the same way with
    ``SELECTION_SEED``. Models trained on its first part and compared on its second leave
    the held-out frames for the figures alone (``perception.train.train --selection``,
    ``benchmarks/bench_robust.py --selection``)."""
    train, _ = split_by_source(frames, val_fraction, seed)
    return split_by_source(train, val_fraction, SELECTION_SEED)


# --- pose keypoints (LegoScope's studs-v3 format) ------------------------------------------

POSE_FIELDS = 11
"""``CLASS cx cy w h x1 y1 v1 x2 y2 v2``: a box and the two facing edge points of the target
knob pair, each with a visibility flag (0 not labelled, 1 occluded, 2 visible)."""
LabelFormat = str
"""``"polygon"`` (one knob top per line), ``"pose"`` (one knob pair per line) or ``"none"``
(an empty file)."""


def _is_pose_line(fields: Sequence[str]) -> bool:
    if len(fields) != POSE_FIELDS:
        return False
    try:
        values = [float(f) for f in fields]
    except ValueError:
        return False
    return all(values[i] in (0.0, 1.0, 2.0) for i in (7, 10))


def label_format(label_path: str | Path) -> LabelFormat:
    """Which YOLO format a label file is in, from its lines: ``"pose"`` when every line has
    the 11 fields of ``POSE_FIELDS`` with visibility flags in {0, 1, 2} where they belong,
    else ``"polygon"`` (whose lines ``load_yolo_polygons`` checks); ``"none"`` for a file
    without a line (no knob, or no pair: either format). ``PerceptionError`` when it
    cannot be read."""
    path = Path(label_path)
    try:
        lines = [ln.split() for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise PerceptionError(f"{path}: cannot read label file: {exc}") from exc
    if not lines:
        return "none"
    return "pose" if all(_is_pose_line(f) for f in lines) else "polygon"


PairPoints = tuple[tuple[float, float], tuple[float, float]]


def load_pose_keypoints(label_path: str | Path, width: int, height: int) -> list[PairPoints]:
    """The labelled pairs' two facing edge points (px, at ``width`` x ``height``) of a pose
    label file; a pair with a point not labelled (visibility 0) is left out.
    ``PerceptionError`` naming ``file:line`` for a line that is not a pose line, or points
    outside [0, 1]."""
    path = Path(label_path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise PerceptionError(f"{path}: cannot read label file: {exc}") from exc
    pairs: list[PairPoints] = []
    for number, line in enumerate(lines, start=1):
        fields = line.split()
        if not fields:
            continue
        if not _is_pose_line(fields):
            raise PerceptionError(
                f"{path}:{number}: expected a pose line 'CLASS cx cy w h x1 y1 v1 x2 y2 v2', "
                f"got {len(fields)} fields"
            )
        v = [float(f) for f in fields]
        if min(v[1:]) < -COORD_SLACK or max(v[1:7] + v[8:10]) > 1 + COORD_SLACK:
            raise PerceptionError(f"{path}:{number}: coordinates must be normalised to [0, 1]")
        if v[7] == 0 or v[10] == 0:
            continue
        pairs.append(((v[5] * width, v[6] * height), (v[8] * width, v[9] * height)))
    return pairs


def pair_midpoint(points: PairPoints) -> tuple[float, float]:
    """The pair midpoint a pose label gives: the middle of its two facing edge points."""
    (x1, y1), (x2, y2) = points
    return ((x1 + x2) / 2, (y1 + y2) / 2)


def pose_masks(
    points: PairPoints, width: int, height: int
) -> tuple[list[NDArray[np.bool_]], NDArray[np.bool_]]:
    """The two knob tops a pose label implies, and the region their labels speak for.

    The facing edge points of knobs one stud apart are ``STUD_PITCH_MM - KNOB_DIAMETER_MM``
    (3.2 mm) apart, so the knobs' radius is 0.75 of their distance and each centre lies that
    far beyond its point, away from the other: two discs. The region (the discs grown by one
    radius) is where the labels say what is knob and what is not; other knobs in the frame
    are unlabelled, so training leaves the rest of the frame out."""
    from eif_exec.core.geometry import KNOB_DIAMETER_MM, STUD_PITCH_MM

    (x1, y1), (x2, y2) = points
    d = float(np.hypot(x2 - x1, y2 - y1))
    if d <= 0:
        raise PerceptionError(f"a pose label's two points coincide at ({x1:.1f}, {y1:.1f})")
    ux, uy = (x2 - x1) / d, (y2 - y1) / d
    r = d * (KNOB_DIAMETER_MM / 2) / (STUD_PITCH_MM - KNOB_DIAMETER_MM)
    centres = ((x1 - ux * r, y1 - uy * r), (x2 + ux * r, y2 + uy * r))
    masks, region = [], np.zeros((height, width), np.uint8)
    for cx, cy in centres:
        disc = np.zeros((height, width), np.uint8)
        cv2.circle(disc, (round(cx * 16), round(cy * 16)), round(r * 16), 1, -1, cv2.LINE_8, 4)
        masks.append(disc.astype(bool))
        cv2.circle(region, (round(cx * 16), round(cy * 16)), round(2 * r * 16), 1, -1, 8, 4)
    return masks, region.astype(bool)
