"""The shipped ONNX knob segmenter: loading, a real held-out frame, edge cases, shapes.

The shape checks use a rendered frame (``sim.eif_render``), so they run without the data.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from eif_exec.errors import PerceptionError
from perception.camera import CameraConfig
from perception.labels import list_labelled, load_yolo_polygons, split_by_source
from perception.metrics import match_masks
from perception.segment.onnx_model import OnnxKnobSegmenter, default_model_path
from sim.eif_render import render
from sim.eif_scene import BRICK_COLOURS, EifScene, SceneBrick, ToolView

DATASETS = Path(__file__).resolve().parents[3] / "shared" / "datasets"
STUDS = DATASETS / "legoscope-studs"


@pytest.fixture(scope="module")
def segmenter() -> OnnxKnobSegmenter:
    return OnnxKnobSegmenter(threads=1)


def test_shipped_model_loads(segmenter: OnnxKnobSegmenter) -> None:
    assert segmenter.path == default_model_path()
    assert segmenter.path.stat().st_size < 3_000_000


@pytest.mark.skipif(not STUDS.is_dir(), reason="shared datasets absent")
def test_held_out_real_frame_matches_its_label(segmenter: OnnxKnobSegmenter) -> None:
    _, val = split_by_source(list_labelled(STUDS), 0.25, 0)
    frame = next(f for f in val if f.label.read_text(encoding="utf-8").strip())
    image = np.asarray(cv2.imread(str(frame.image)), dtype=np.uint8)
    truth = load_yolo_polygons(frame.label, image.shape[1], image.shape[0])
    masks = segmenter.segment(image)
    assert masks
    assert max(iou for _, _, iou in match_masks(masks, truth)) > 0.5


def test_black_frame_gives_a_list(segmenter: OnnxKnobSegmenter) -> None:
    masks = segmenter.segment(np.zeros((480, 640, 3), dtype=np.uint8))
    assert isinstance(masks, list)


@pytest.mark.parametrize(("height", "width"), [(480, 640), (640, 640)])
def test_masks_have_the_frame_shape(segmenter: OnnxKnobSegmenter, height: int, width: int) -> None:
    brick = SceneBrick("2x4", 10, 10, colour=BRICK_COLOURS["yellow"])
    x, y = brick.pair_midpoint_mm(1)
    rendered = render(EifScene((brick,)), ToolView(x, y), CameraConfig()).image
    image = np.asarray(cv2.resize(rendered, (width, height)), dtype=np.uint8)
    masks = segmenter.segment(image)
    assert masks
    for mask in masks:
        assert mask.shape == (height, width)
        assert mask.dtype == np.bool_


def test_missing_model_file(tmp_path: Path) -> None:
    with pytest.raises(PerceptionError, match="not found"):
        OnnxKnobSegmenter(tmp_path / "absent.onnx")


def test_garbage_model_file(tmp_path: Path) -> None:
    path = tmp_path / "garbage.onnx"
    path.write_bytes(b"not an onnx model")
    with pytest.raises(PerceptionError, match="not a loadable ONNX model"):
        OnnxKnobSegmenter(path)


def test_wrong_frame_type(segmenter: OnnxKnobSegmenter) -> None:
    with pytest.raises(ValueError, match="uint8"):
        segmenter.segment(np.zeros((480, 640), dtype=np.uint8))
