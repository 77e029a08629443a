"""The shipped ONNX knob segmenter: loading, a real held-out frame, edge cases, shapes.

The shape checks use a rendered frame (``sim.eif_render``), so they run without the data.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from numpy.typing import NDArray
from onnx import TensorProto, helper, numpy_helper

from eif_exec.core.errors import PerceptionError
from perception.camera import CameraConfig
from perception.evaluate import evaluate_labelled, legoscope_config
from perception.labels import list_labelled, load_yolo_polygons, split_by_source
from perception.metrics import match_masks
from perception.pipeline import Perception
from perception.segment.onnx_model import (
    INPUT_SIZE,
    OnnxKnobSegmenter,
    boundary_px,
    default_model_path,
    min_core_px,
)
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
    assert segmenter.input_size == INPUT_SIZE


def test_post_processing_scales_with_the_input_size() -> None:
    assert boundary_px((160, 160)) == 2
    assert boundary_px((320, 240)) == 4
    assert min_core_px((160, 160)) == 25
    assert min_core_px((320, 240)) == 75


@pytest.mark.skipif(not STUDS.is_dir(), reason="shared datasets absent")
def test_held_out_real_frame_matches_its_label(segmenter: OnnxKnobSegmenter) -> None:
    _, val = split_by_source(list_labelled(STUDS), 0.25, 0)
    frame = next(f for f in val if f.label.read_text(encoding="utf-8").strip())
    image = np.asarray(cv2.imread(str(frame.image)), dtype=np.uint8)
    truth = load_yolo_polygons(frame.label, image.shape[1], image.shape[0])
    masks = segmenter.segment(image)
    assert masks
    assert max(iou for _, _, iou in match_masks(masks, truth)) > 0.5


@pytest.mark.skipif(not STUDS.is_dir(), reason="shared datasets absent")
def test_the_pair_is_found_on_a_held_out_real_frame(segmenter: OnnxKnobSegmenter) -> None:
    """The shipped model through the whole pose pipeline (``evaluate_labelled``) on the first
    held-out frame with a labelled pair: a pair, within 3 px of the labelled masks' pair
    (the held-out median is 2.14 px; ``test_shipped_accuracy.py`` guards all of them)."""
    _, val = split_by_source(list_labelled(STUDS), 0.25, 0)
    config = legoscope_config()
    for frame in val:
        (result,) = evaluate_labelled(STUDS, segmenter, config, [frame]).frames
        if result.labelled_pair is not None:
            break
    else:
        pytest.fail("no held-out frame has a labelled pair")
    assert result.pair is not None, f"{result.image}: no pair found"
    assert result.midpoint_error_px is not None
    assert result.midpoint_error_px < 3.0, result


@pytest.mark.parametrize("level", [0, 128, 255])
def test_a_frame_without_knobs_gives_no_mask(segmenter: OnnxKnobSegmenter, level: int) -> None:
    """The module's contract: a frame with no knob (black, grey, white) gives an empty list,
    so the pipeline finds no pair rather than a pair of phantom knobs."""
    frame = np.full((480, 640, 3), level, dtype=np.uint8)
    assert segmenter.segment(frame) == []
    measured = Perception(CameraConfig(), segmenter).measure(frame, tilt=False)
    assert measured.pair is None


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


def write_constant_model(
    path: Path, output: NDArray[np.float32], input_shape: list[int | str] | None = None
) -> Path:
    """An ONNX model with input ``image`` (1, 3, h, w) of the output's h and w (or
    ``input_shape``) whose output is ``output`` (added to 0 * mean(image), so the input
    stays part of the graph)."""
    nodes = [
        helper.make_node("ReduceMean", ["image"], ["mean"], keepdims=0),
        helper.make_node(
            "Constant", [], ["zero"], value=numpy_helper.from_array(np.array(0, np.float32))
        ),
        helper.make_node("Mul", ["mean", "zero"], ["nothing"]),
        helper.make_node("Constant", [], ["value"], value=numpy_helper.from_array(output)),
        helper.make_node("Add", ["value", "nothing"], ["logits"]),
    ]
    shape = input_shape or [1, 3, *output.shape[2:]]
    graph = helper.make_graph(
        nodes,
        "knobseg_stub",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, shape)],
        [helper.make_tensor_value_info("logits", TensorProto.FLOAT, list(output.shape))],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def straight_edge_logits(
    edge: float, slope: float, width: int = 160, height: int = 160
) -> NDArray[np.float32]:
    """(1, 3, height, width) logits of a knob top covering the input columns left of
    ``edge`` (input px, pixel centres at integers): top logit ``slope * (edge - u)``,
    background 0, boundary far below, so the log-odds is the top logit."""
    u = np.broadcast_to(np.arange(width, dtype=np.float32), (height, width))
    top = slope * (edge - u)
    return np.stack([np.zeros_like(top), top, np.full_like(top, -50.0)])[np.newaxis]


@pytest.mark.parametrize("edge", [80.1, 80.3, 80.6, 80.85])
def test_the_edge_lies_where_the_log_odds_is_zero(tmp_path: Path, edge: float) -> None:
    """A steep edge (the logit changes by 10 per input px, so the probability jumps from
    about 0 to 1 between two input pixels) at a fraction of an input pixel: in a 640 px
    wide frame (4 px per input px, pixel centres ``4 (u + 0.5) - 0.5``) the mask stops at
    the frame column of that fraction, to within the frame's own pixel; cutting at
    probability 0.5 would put every one of these edges at the middle, 322 px."""
    path = write_constant_model(tmp_path / "edge.onnx", straight_edge_logits(edge, 10.0))
    segmenter = OnnxKnobSegmenter(path, threads=1)
    assert segmenter.input_size == (160, 160)
    (mask,) = segmenter.segment(np.zeros((480, 640, 3), np.uint8))
    frame_edge = 4 * (edge + 0.5) - 0.5
    rows = mask[40:440]  # away from the top and bottom borders
    last = np.flatnonzero(rows.all(axis=0))[-1]
    assert not rows[:, last + 1 :].any()
    assert abs((last + 0.5) - frame_edge) <= 0.5


def test_a_model_with_another_output_shape_is_refused(tmp_path: Path) -> None:
    logits = straight_edge_logits(80.3, 10.0)
    path = write_constant_model(tmp_path / "four.onnx", np.concatenate([logits, logits[:, :1]], 1))
    with pytest.raises(PerceptionError, match=r"expected a model mapping"):
        OnnxKnobSegmenter(path, threads=1)


def test_a_model_without_a_fixed_input_size_is_refused(tmp_path: Path) -> None:
    logits = straight_edge_logits(80.3, 10.0)
    path = write_constant_model(tmp_path / "dyn.onnx", logits, [1, 3, "height", "width"])
    with pytest.raises(PerceptionError, match=r"with a fixed h and w"):
        OnnxKnobSegmenter(path, threads=1)


def test_a_model_of_another_input_size_drops_in(tmp_path: Path) -> None:
    """A 96x64 model (not the shipped 160x160): frames are resized to its input, and the
    edge lands where its log-odds is zero, 640/96 frame px per input px."""
    path = write_constant_model(tmp_path / "small.onnx", straight_edge_logits(48.3, 10.0, 96, 64))
    segmenter = OnnxKnobSegmenter(path, threads=1)
    assert segmenter.input_size == (96, 64) != INPUT_SIZE
    (mask,) = segmenter.segment(np.zeros((480, 640, 3), np.uint8))
    assert mask.shape == (480, 640)
    frame_edge = 640 / 96 * (48.3 + 0.5) - 0.5
    rows = mask[60:420]
    last = np.flatnonzero(rows.all(axis=0))[-1]
    assert not rows[:, last + 1 :].any()
    assert abs((last + 0.5) - frame_edge) <= 0.5
