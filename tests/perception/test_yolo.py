"""The ``yolo`` backend against tiny ONNX graphs with the YOLO seg output layout.

Each graph outputs constants: ``output0`` (1, 4 + nc + nm, N) with hand-made candidates and
``output1`` (1, nm, mh, mw) prototypes whose channel k is +10 inside a known rectangle and
-10 outside, so a candidate with coefficients e_k has that rectangle as its mask. Frames have
another aspect ratio than the square input, so every result goes back through the letterbox.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import pytest
from numpy.typing import NDArray
from onnx import TensorProto, helper, numpy_helper

from eif_exec.core.errors import PerceptionError
from perception.segment.base import Segmenter
from perception.segment.yolo import Detection, YoloSegmenter, letterbox

NC = 3
NM = 4
PROTO_STRIDE = 4
"""Input pixels per prototype pixel (Ultralytics: 640 -> 160)."""
LOGIT = 10.0

InputRect = tuple[int, int, int, int]
"""x1, y1, x2, y2 in input pixels of the 64 x 64 reference input (scaled for larger inputs)."""


@dataclass(frozen=True)
class Candidate:
    box: InputRect
    class_id: int
    score: float
    channel: int


def write_graph(
    path: Path, outputs: dict[str, NDArray[np.float32]], input_shape: Sequence[int | str]
) -> Path:
    """An ONNX model with input ``images`` whose outputs are the given constants.

    The constants are added to 0 * mean(images) so the input stays part of the graph.
    """
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["mean"], keepdims=0),
        helper.make_node(
            "Constant", [], ["zero"], value=numpy_helper.from_array(np.array(0, np.float32))
        ),
        helper.make_node("Mul", ["mean", "zero"], ["nothing"]),
    ]
    for name, value in outputs.items():
        nodes.append(
            helper.make_node(
                "Constant", [], [f"{name}_value"], value=numpy_helper.from_array(value)
            )
        )
        nodes.append(helper.make_node("Add", [f"{name}_value", "nothing"], [name]))
    graph = helper.make_graph(
        nodes,
        "yolo_seg_stub",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, list(input_shape))],
        [
            helper.make_tensor_value_info(n, TensorProto.FLOAT, list(v.shape))
            for n, v in outputs.items()
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 9
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def seg_outputs(
    candidates: Sequence[Candidate], rects: Sequence[InputRect], size: int
) -> dict[str, NDArray[np.float32]]:
    """output0 and output1 for candidates and per-channel prototype rectangles."""
    k = size / 64
    preds = np.zeros((4 + NC + NM, len(candidates)), np.float32)
    for column, c in enumerate(candidates):
        x1, y1, x2, y2 = (v * k for v in c.box)
        preds[:4, column] = [(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1]
        preds[4 + c.class_id, column] = c.score
        preds[4 + NC + c.channel, column] = 1.0
    side = size // PROTO_STRIDE
    protos = np.full((NM, side, side), -LOGIT, np.float32)
    for channel, rect in enumerate(rects):
        x1, y1, x2, y2 = (round(v * k / PROTO_STRIDE) for v in rect)
        protos[channel, y1:y2, x1:x2] = LOGIT
    return {"output0": preds[np.newaxis], "output1": protos[np.newaxis]}


def make_segmenter(
    tmp_path: Path,
    candidates: Sequence[Candidate],
    rects: Sequence[InputRect] = (),
    *,
    size: int = 64,
    confidence: float = 0.25,
    classes: Sequence[int] | None = None,
) -> YoloSegmenter:
    model = write_graph(
        tmp_path / "model.onnx", seg_outputs(candidates, rects, size), (1, 3, size, size)
    )
    return YoloSegmenter(model, confidence=confidence, classes=classes, threads=1)


def to_frame(rect: InputRect, size: int, frame_hw: tuple[int, int]) -> tuple[float, ...]:
    """A rectangle of the 64-px reference input in frame pixels (the test's own letterbox)."""
    h, w = frame_hw
    gain = min(size / h, size / w)
    left, top = (size - w * gain) / 2, (size - h * gain) / 2
    k = size / 64
    x1, y1, x2, y2 = (v * k for v in rect)
    return ((x1 - left) / gain, (y1 - top) / gain, (x2 - left) / gain, (y2 - top) / gain)


def region(box: Sequence[float], frame_hw: tuple[int, int]) -> NDArray[np.bool_]:
    """Frame pixels whose centres lie in ``box`` (clipped to the frame)."""
    ys, xs = np.mgrid[: frame_hw[0], : frame_hw[1]] + 0.5
    x1, y1, x2, y2 = box
    inside: NDArray[np.bool_] = (xs >= x1) & (xs < x2) & (ys >= y1) & (ys < y2)
    return inside


def classes_and_scores(found: Sequence[Detection]) -> list[tuple[int, float]]:
    return [(d.class_id, round(d.score, 4)) for d in found]


def iou(a: NDArray[np.bool_], b: NDArray[np.bool_]) -> float:
    return float((a & b).sum() / (a | b).sum())


def frame(frame_hw: tuple[int, int]) -> NDArray[np.uint8]:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (*frame_hw, 3), dtype=np.uint8)


WIDE, TALL = (480, 640), (640, 480)


@pytest.mark.parametrize("size", [64, 640])
@pytest.mark.parametrize("frame_hw", [WIDE, TALL])
def test_mask_and_box_map_back_through_the_letterbox(
    tmp_path: Path, size: int, frame_hw: tuple[int, int]
) -> None:
    rect = (20, 24, 40, 36)
    box = (16, 20, 44, 40)
    seg = make_segmenter(tmp_path, [Candidate(box, 2, 0.9, 1)], [(0, 0, 4, 4), rect], size=size)
    assert seg.input_size == (size, size)
    (found,) = seg.detect(frame(frame_hw))
    assert found.class_id == 2
    assert found.score == pytest.approx(0.9)
    assert found.box == pytest.approx(to_frame(box, size, frame_hw), abs=1)
    assert found.mask.shape == frame_hw
    assert found.mask.dtype == np.bool_
    assert iou(found.mask, region(to_frame(rect, size, frame_hw), frame_hw)) > 0.95


def test_masks_are_cropped_to_their_boxes(tmp_path: Path) -> None:
    box = (24, 24, 40, 36)
    seg = make_segmenter(tmp_path, [Candidate(box, 0, 0.8, 0)], [(8, 16, 56, 48)])
    (found,) = seg.detect(frame(WIDE))
    inside = region(to_frame(box, 64, WIDE), WIDE)
    assert not (found.mask & ~inside).any()
    assert iou(found.mask, inside) > 0.95


def test_low_scores_are_dropped_and_the_rest_sorted_by_score(tmp_path: Path) -> None:
    candidates = [
        Candidate((4, 12, 16, 24), 0, 0.6, 0),
        Candidate((20, 12, 32, 24), 1, 0.1, 1),
        Candidate((36, 12, 48, 24), 2, 0.9, 2),
    ]
    rects = [c.box for c in candidates]
    seg = make_segmenter(tmp_path, candidates, rects)
    found = seg.detect(frame(WIDE))
    assert classes_and_scores(found) == [(2, 0.9), (0, 0.6)]
    assert iou(found[0].mask, region(to_frame(rects[2], 64, WIDE), WIDE)) > 0.95
    masks = seg.segment(frame(WIDE))
    assert len(masks) == 2
    assert all(np.array_equal(m, d.mask) for m, d in zip(masks, found, strict=True))


def nms_candidates() -> list[Candidate]:
    return [
        Candidate((10, 10, 40, 40), 0, 0.7, 0),
        Candidate((12, 12, 42, 42), 0, 0.85, 1),
        Candidate((10, 10, 40, 40), 1, 0.6, 2),
    ]


def test_nms_keeps_the_best_of_overlapping_boxes_per_class(tmp_path: Path) -> None:
    seg = make_segmenter(tmp_path, nms_candidates(), [(12, 12, 42, 42), (12, 12, 42, 42)] * 2)
    found = seg.detect(frame(WIDE))
    assert classes_and_scores(found) == [(0, 0.85), (1, 0.6)]


def test_classes_filter_the_detections(tmp_path: Path) -> None:
    seg = make_segmenter(tmp_path, nms_candidates(), classes=[1, 2])
    assert classes_and_scores(seg.detect(frame(WIDE))) == [(1, 0.6)]


def test_nothing_above_the_confidence_gives_no_masks(tmp_path: Path) -> None:
    seg = make_segmenter(tmp_path, nms_candidates(), confidence=0.9)
    assert seg.detect(frame(TALL)) == []
    assert seg.segment(frame(TALL)) == []


def test_satisfies_the_segmenter_protocol(tmp_path: Path) -> None:
    segmenter: Segmenter = make_segmenter(tmp_path, nms_candidates())
    assert len(segmenter.segment(frame(WIDE))) == 2


def test_outputs_are_told_apart_by_rank_not_order(tmp_path: Path) -> None:
    outputs = seg_outputs([Candidate((8, 8, 24, 24), 1, 0.5, 0)], [(8, 8, 24, 24)], 64)
    swapped = {"protos": outputs["output1"], "preds": outputs["output0"]}
    seg = YoloSegmenter(write_graph(tmp_path / "m.onnx", swapped, (1, 3, 64, 64)))
    (found,) = seg.detect(frame(WIDE))
    assert found.class_id == 1
    assert iou(found.mask, region(to_frame((8, 8, 24, 24), 64, WIDE), WIDE)) > 0.95


def test_dynamic_input_dims_fall_back_to_640(tmp_path: Path) -> None:
    outputs = seg_outputs([Candidate((8, 8, 24, 24), 0, 0.5, 0)], [(8, 8, 24, 24)], 640)
    model = write_graph(tmp_path / "m.onnx", outputs, ("batch", 3, "height", "width"))
    seg = YoloSegmenter(model)
    assert seg.input_size == (640, 640)
    (found,) = seg.detect(frame(TALL))
    assert found.box == pytest.approx(to_frame((8, 8, 24, 24), 640, TALL), abs=1)


def test_letterbox_follows_ultralytics() -> None:
    image = np.zeros((100, 61, 3), np.uint8)
    image[..., 0] = 200  # blue
    blob, fit = letterbox(image, (64, 64))
    assert blob.shape == (1, 3, 64, 64)
    assert blob.dtype == np.float32
    # gain 0.64: 61 x 100 -> 39 x 64, 25 px of padding: 12 left, 13 right
    assert (fit.pad_left, fit.pad_top) == (12, 0)
    assert fit.scale_x == pytest.approx(39 / 61)
    assert fit.scale_y == pytest.approx(0.64)
    pad = 114 / 255  # Ultralytics' grey, spelled out rather than PAD_VALUE
    assert np.allclose(blob[0, :, :, :12], pad)
    assert np.allclose(blob[0, :, :, 51:], pad)
    assert np.allclose(blob[0, 2, :, 12:51], 200 / 255), "channel 2 is blue: RGB order"
    assert np.allclose(blob[0, :2, :, 12:51], 0)


def test_missing_model_file(tmp_path: Path) -> None:
    with pytest.raises(PerceptionError, match="no such file"):
        YoloSegmenter(tmp_path / "absent.onnx")


def test_file_that_is_not_onnx(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.onnx"
    garbage.write_bytes(b"definitely not a protobuf \x00\xff" * 10)
    with pytest.raises(PerceptionError, match="not an ONNX model"):
        YoloSegmenter(garbage)


@pytest.mark.parametrize(
    ("shapes", "found"),
    [
        ([(1, 7 + NM, 5)], r"found \(1, 11, 5\)$"),
        ([(1, 4 + NM, 5), (1, NM, 16, 16)], r"found \(1, 8, 5\), \(1, 4, 16, 16\)"),
        ([(1, 11, 5), (1, 11, 5)], r"found \(1, 11, 5\), \(1, 11, 5\)"),
    ],
    ids=["detection-only", "no-classes", "two-rank-3"],
)
def test_outputs_without_the_seg_layout(
    tmp_path: Path, shapes: list[tuple[int, ...]], found: str
) -> None:
    outputs = {f"output{i}": np.zeros(s, np.float32) for i, s in enumerate(shapes)}
    model = write_graph(tmp_path / "m.onnx", outputs, (1, 3, 64, 64))
    with pytest.raises(PerceptionError, match="not a segmentation model") as error:
        YoloSegmenter(model)
    error.match(found)


def test_frames_must_be_bgr_uint8(tmp_path: Path) -> None:
    seg = make_segmenter(tmp_path, nms_candidates())
    with pytest.raises(PerceptionError, match="H x W x 3 uint8"):
        seg.detect(np.zeros((48, 64), np.uint8))
    with pytest.raises(PerceptionError, match="H x W x 3 uint8"):
        seg.detect(np.zeros((48, 64, 3), np.float32))
    with pytest.raises(PerceptionError, match="empty frame"):
        seg.detect(np.zeros((0, 64, 3), np.uint8))


@pytest.mark.parametrize(
    "setting",
    [{"confidence": 1.0}, {"iou": 0.0}, {"mask_threshold": 1.0}, {"threads": 0}],
    ids=["confidence", "iou", "mask_threshold", "threads"],
)
def test_settings_out_of_range(tmp_path: Path, setting: dict[str, Any]) -> None:
    with pytest.raises(ValueError, match=next(iter(setting))):
        YoloSegmenter(tmp_path / "any.onnx", **setting)


def test_detection_holds_plain_python_numbers(tmp_path: Path) -> None:
    (found, _) = make_segmenter(tmp_path, nms_candidates()).detect(frame(WIDE))
    assert isinstance(found, Detection)
    assert all(type(v) is float for v in found.box)
    assert type(found.score) is float
    assert type(found.class_id) is int
