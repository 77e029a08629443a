"""YOLO polygon labels: rasterising, the dataset listing and the leak-free split."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from eif_exec.core.errors import PerceptionError
from perception.labels import (
    LabelledFrame,
    list_labelled,
    load_yolo_polygons,
    selection_split,
    source_frame,
    split_by_source,
)

DATASETS = Path(__file__).resolve().parents[3] / "shared" / "datasets"
STUDS = DATASETS / "legoscope-studs"
KNOB_RADIUS_PX = 80.0
"""Expected knob radius at 640 px wide (CameraConfig().knob_radius_px())."""


@pytest.fixture
def studs() -> Path:
    if not DATASETS.is_dir():
        pytest.skip(f"{DATASETS} is absent")
    return STUDS


def test_square_polygon_rasterises_to_its_area(tmp_path: Path) -> None:
    label = tmp_path / "a.txt"
    label.write_text("0 0.25 0.25 0.75 0.25 0.75 0.75 0.25 0.75\n\n", encoding="utf-8")
    (mask,) = load_yolo_polygons(label, 200, 100)
    assert mask.shape == (100, 200)
    assert mask.dtype == np.bool_
    assert mask[50, 100]
    assert not mask[10, 10]
    assert abs(int(mask.sum()) - 100 * 50) < 200


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("0 0.1 0.1 0.2", "odd number"),
        ("0 0.1 0.1 0.2 0.2", "at least 3 vertices"),
        ("0 0.1 0.1 0.2 x 0.3 0.3", "non-numeric"),
        ("0 0.1 0.1 0.2 0.2 1.5 0.3", "normalised"),
        ("0.5 0.1 0.1 0.2 0.2 0.3 0.3", "class id"),
    ],
)
def test_malformed_line_names_file_and_line(tmp_path: Path, text: str, fragment: str) -> None:
    label = tmp_path / "bad.txt"
    label.write_text(f"0 0.1 0.1 0.2 0.1 0.2 0.2\n{text}\n", encoding="utf-8")
    with pytest.raises(PerceptionError, match=fragment) as info:
        load_yolo_polygons(label, 64, 64)
    assert f"{label}:2:" in str(info.value)


def test_missing_label_file_is_a_perception_error(tmp_path: Path) -> None:
    with pytest.raises(PerceptionError, match="cannot read"):
        load_yolo_polygons(tmp_path / "none.txt", 64, 64)


def test_source_frame() -> None:
    assert source_frame("images/WIN_0001_Pro_mp4-0004_jpg.rf.abc123.jpg") == "WIN_0001_Pro_mp4-0004"
    assert source_frame(Path("x/plain.png")) == "plain"


def test_real_labels_have_plausible_knob_areas(studs: Path) -> None:
    frames = list_labelled(studs)
    assert len(frames) == 65
    expected = math.pi * KNOB_RADIUS_PX**2
    areas = [int(m.sum()) for f in frames for m in load_yolo_polygons(f.label, 640, 640)]
    assert len(areas) > 100
    full = sorted(areas)[len(areas) // 2 :]  # the larger half: knobs not cut off by the tool
    assert all(expected / 2 < a < expected * 2 for a in full)


def test_split_keeps_source_frames_together_and_is_deterministic(studs: Path) -> None:
    frames = list_labelled(studs)
    train, val = split_by_source(frames, 0.2, seed=3)
    assert sorted(train + val, key=lambda f: str(f.image)) == frames
    assert not {f.source for f in train} & {f.source for f in val}
    assert len({f.source for f in val}) == 7  # round(0.2 * 35)
    assert split_by_source(list(reversed(frames)), 0.2, seed=3) == (train, val)
    assert split_by_source(frames, 0.2, seed=4) != (train, val)


def test_selection_split_lies_inside_the_training_split() -> None:
    """The frames a recipe is chosen on are the held-out split's training frames only,
    split again by source: no held-out frame, no source on both sides."""
    frames = [
        LabelledFrame(Path(f"s{n:02d}_jpg.rf.{k}.jpg"), Path("l.txt"))
        for n in range(40)
        for k in "12"
    ]
    train, held_out = split_by_source(frames, 0.25, 0)
    first, second = selection_split(frames)
    assert sorted(first + second, key=lambda f: str(f.image)) == train
    assert not {f.source for f in first} & {f.source for f in second}
    assert not {f.source for f in second} & {f.source for f in held_out}
    assert len({f.source for f in second}) == round(0.25 * 30)


def test_split_edge_cases() -> None:
    frames = [LabelledFrame(Path(f"{n}_jpg.rf.{k}.jpg"), Path("l.txt")) for n in "ab" for k in "12"]
    _, val = split_by_source(frames, 0.01)
    assert len(val) == 2  # at least one source when asked for validation
    assert {f.source for f in val} in ({"a"}, {"b"})
    assert split_by_source(frames, 0.0) == (sorted(frames, key=lambda f: str(f.image)), [])
    with pytest.raises(ValueError, match="val_fraction"):
        split_by_source(frames, 1.0)


def test_list_labelled_needs_images_folder(tmp_path: Path) -> None:
    with pytest.raises(PerceptionError, match="images"):
        list_labelled(tmp_path)
