"""What ``eif-exec adapt`` reads and reports, without torch: the two label formats detected
from the files, the source frames it trains on, a model's readings and the report files;
and the command's clear refusal where torch is missing."""

from __future__ import annotations

import importlib.util
import io
import json
from pathlib import Path

import numpy as np
import pytest

from eif_exec.app.adapt_cli import NO_TORCH
from eif_exec.app.cli import main
from eif_exec.core.errors import PerceptionError
from perception.adapt import (
    CellFrame,
    agreed_with,
    calibration_readings,
    load_cell_frames,
    read_frames,
    report_paths,
    training_sources,
    write_report,
)
from perception.camera import CameraConfig
from perception.knob_fit import fit_knobs
from perception.labels import label_format, load_pose_keypoints, pose_masks
from perception.pair import locate_pair
from perception.pipeline import Perception
from sim.experiments.new_look import camera, write_recording

CAMERA = camera()


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("rec")
    write_recording(root, 5)
    return root


def pose_labels(recording: Path, out: Path) -> None:
    """The recording's labels as pose keypoints: each frame's pair's facing edge points."""
    out.mkdir()
    config = CAMERA
    for f in load_cell_frames(recording / "images", recording / "labels", config):
        if f.truth is None:
            continue
        (a, b) = locate_pair(f.masks, fit_knobs(f.masks, config), config)[0].knobs[:2]
        d = ((b.u - a.u) ** 2 + (b.v - a.v) ** 2) ** 0.5
        ux, uy = (b.u - a.u) / d, (b.v - a.v) / d
        p1 = (a.u + ux * a.r, a.v + uy * a.r)
        p2 = (b.u - ux * b.r, b.v - uy * b.r)
        cx, cy = (p1[0] + p2[0]) / 2, (p1[1] + p2[1]) / 2
        line = (
            f"0 {cx / 640:.5f} {cy / 480:.5f} 0.5 0.5 {p1[0] / 640:.5f} {p1[1] / 480:.5f} 2 "
            f"{p2[0] / 640:.5f} {p2[1] / 480:.5f} 2\n"
        )
        (out / f"{Path(f.name).stem}.txt").write_text(line)


def test_polygon_and_pose_labels_are_told_apart_and_give_a_pair(
    recording: Path, tmp_path: Path
) -> None:
    config = CAMERA
    frames = load_cell_frames(recording / "images", recording / "labels", config)
    assert [f.label_format for f in frames] == ["polygon"] * 5
    assert all(f.region is None for f in frames)
    pose = tmp_path / "pose"
    pose_labels(recording, pose)
    posed = load_cell_frames(recording / "images", pose, config)
    assert posed
    assert all(f.label_format == "pose" and f.region is not None for f in posed)
    by_name = {f.name: f for f in frames}
    for f in posed:
        truth = by_name[f.name].truth
        assert f.truth is not None
        assert truth is not None
        # the facing points' middle is the pair midpoint, within the fit's own spread
        assert abs(f.truth[0] - truth[0]) < 1.5
        assert abs(f.truth[1] - truth[1]) < 1.5
        assert len(f.masks) == 2
    # both formats in one folder: refused, naming one of each
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for i, src in enumerate(sorted((recording / "labels").iterdir())):
        chosen = pose / src.name if i % 2 and (pose / src.name).exists() else src
        (mixed / src.name).write_text(chosen.read_text())
    with pytest.raises(PerceptionError, match="both formats"):
        load_cell_frames(recording / "images", mixed, config)


def test_an_empty_label_file_is_of_its_folders_format(recording: Path, tmp_path: Path) -> None:
    """Roboflow writes an empty file for a frame without labels: with pose keypoints that is
    a frame without a labelled pair (left out), with polygons a frame of no knob."""
    pose = tmp_path / "pose"
    pose_labels(recording, pose)
    empty = sorted(pose.iterdir())[0]
    empty.write_text("")
    assert label_format(empty) == "none"
    posed = load_cell_frames(recording / "images", pose, CAMERA)
    assert posed
    assert all(f.label_format == "pose" for f in posed)
    assert empty.stem not in {Path(f.name).stem for f in posed}
    polygons = tmp_path / "polygons"
    polygons.mkdir()
    for src in sorted((recording / "labels").iterdir()):
        (polygons / src.name).write_text(src.read_text())
    (polygons / empty.name).write_text("")
    frames = load_cell_frames(recording / "images", polygons, CAMERA)
    (none,) = [f for f in frames if Path(f.name).stem == empty.stem]
    assert none.label_format == "polygon"
    assert none.masks == []
    assert none.truth is None


def test_a_pose_label_implies_two_knobs_one_stud_apart(tmp_path: Path) -> None:
    label = tmp_path / "a.txt"
    label.write_text("0 0.5 0.5 0.3 0.4 0.5 0.45 2 0.5 0.55 2\n0 0.5 0.5 0.3 0.4 0 0 0 0 0 0\n")
    assert label_format(label) == "pose"
    (pair,) = load_pose_keypoints(label, 640, 480)  # the second pair is not labelled (v 0)
    assert pair == ((320.0, 216.0), (320.0, 264.0))
    masks, region = pose_masks(pair, 640, 480)
    r = 48 * 0.75  # the facing points 3.2 mm apart, the knobs 4.8 mm wide
    for m, centre in zip(masks, (216 - r, 264 + r), strict=True):
        vv, _ = m.nonzero()
        assert abs(vv.mean() - centre) < 0.5
        assert abs(m.sum() - 3.14159 * r * r) < 0.03 * m.sum()
    assert region.sum() > 3 * sum(m.sum() for m in masks)
    bad = tmp_path / "b.txt"
    bad.write_text("0 0.5 0.5 0.3 0.4 0.5 0.45 2 0.5 0.55 2\n0 0.1 0.2 0.3 0.4 0.5 0.6\n")
    assert label_format(bad) == "polygon"  # not every line is a pose line


class _Masks:
    """A segmenter that returns fixed masks: what the base model saw, for ``agreed_with``."""

    def __init__(self, masks: list[np.ndarray]) -> None:
        self.masks = masks

    def segment(self, image: np.ndarray) -> list[np.ndarray]:
        return self.masks


def test_pose_labels_train_only_where_the_base_model_agrees() -> None:
    masks, region = pose_masks(((320.0, 216.0), (320.0, 264.0)), 640, 480)
    image = np.zeros((480, 640, 3), np.uint8)
    pose = CellFrame("a.png", "a", image, masks, region, (320.0, 240.0), "pose")
    polygon = CellFrame("b.png", "b", image, masks, None, (320.0, 240.0), "polygon")
    seen = np.roll(masks[0], 10, axis=1)  # the upper knob seen 10 px right; the lower not
    (agreed, kept), share = agreed_with([pose, polygon], Perception(CAMERA, _Masks([seen])))
    assert kept is polygon  # polygons say which pixels are knob: left as they are
    assert agreed.region is not None
    both = masks[0] & seen
    assert agreed.region[both].all()  # knob by both: trained
    assert not agreed.region[masks[0] & ~seen].any()  # the disc's edge the model did not see
    assert not agreed.region[seen & ~masks[0]].any()  # what the model saw outside the disc
    assert agreed.region[masks[1]].all()  # a disc the model does not see: as drawn
    outside = region & ~masks[0] & ~masks[1] & ~seen
    assert agreed.region[outside].all()  # not knob by both: still teaches the background
    assert share == pytest.approx((both.sum() + masks[1].sum()) / (masks[0].sum() + masks[1].sum()))
    hardly = np.roll(masks[0], 60, axis=1)  # under half of the upper disc: it stays as drawn
    (agreed,), _ = agreed_with([pose], Perception(CAMERA, _Masks([hardly])))
    assert agreed.region is not None
    assert agreed.region[masks[0]].all()
    assert not agreed.region[hardly & ~masks[0]].any()
    _, none = agreed_with([polygon], Perception(CAMERA, _Masks([seen])))
    assert none is None


def test_the_sources_trained_on_spread_over_the_recording_and_leave_some(
    recording: Path,
) -> None:
    frames = load_cell_frames(recording / "images", recording / "labels", CameraConfig())
    assert training_sources(frames, 3) == ["0000", "0002", "0004"]
    assert training_sources(frames, 1) == ["0002"]
    with pytest.raises(PerceptionError, match="label more than --train 5"):
        training_sources(frames, 5)
    with pytest.raises(PerceptionError, match="1-10"):
        training_sources(frames, 11)


def test_readings_calibration_and_the_report(recording: Path, tmp_path: Path) -> None:
    config = CAMERA
    frames = load_cell_frames(recording / "images", recording / "labels", config)
    perception = Perception(config)
    readings = read_frames(frames, perception, "shipped")
    assert readings.summary()["frames"] == sum(f.truth is not None for f in frames)
    calibration = calibration_readings(frames[:1], perception)
    assert len(calibration) >= 5  # most of the nine changes read a pair
    model = tmp_path / "m.onnx"
    json_path, png_path = write_report(model, readings, readings, {"mode": "labels"}, [])
    assert (json_path, png_path) == report_paths(model)
    doc = json.loads(json_path.read_text())
    assert doc["mode"] == "labels"
    assert doc["before"]["found"] == readings.found
    assert png_path.stat().st_size > 0


@pytest.mark.skipif(importlib.util.find_spec("torch") is not None, reason="torch is installed here")
def test_adapt_without_torch_says_how_to_get_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["adapt", "--frames", str(tmp_path), "--labels", str(tmp_path), "--out", "m.onnx"]
    assert main(args, io.StringIO()) == 1
    assert NO_TORCH in capsys.readouterr().err
    assert "make train-env" in NO_TORCH
