"""The ``yolo`` backend: Ultralytics YOLOv8-seg / YOLO11-seg models exported to ONNX.

Export with ``yolo export model=yolo11n-seg.pt format=onnx``; the model runs with onnxruntime
on the CPU.

Model layout
------------
- input: one float32 NCHW tensor, e.g. ``images`` of shape (1, 3, 640, 640), RGB in [0, 1],
  letterboxed as below. Dynamic height/width fall back to ``DEFAULT_INPUT_SIZE``.
- ``output0`` (1, 4 + nc + nm, N): one column per candidate: cx, cy, w, h (input pixels),
  nc class scores (already sigmoid), nm mask coefficients.
- ``output1`` (1, nm, mh, mw): mask prototypes (usually 32 x 160 x 160).

The two outputs are told apart by rank (3 vs 4), not by name or order; nm is the prototypes'
channel count and nc = rows - 4 - nm.

Letterbox
---------
As Ultralytics' ``LetterBox(auto=False, center=True)``: gain = min(H_in / h, W_in / w), the
frame is resized (``cv2.INTER_LINEAR``) to round(w * gain) x round(h * gain), padded centred
with ``PAD_VALUE`` to the input size (an odd leftover pixel goes to the bottom/right), converted
BGR -> RGB, HWC -> CHW, float32 / 255, batch 1. An input pixel edge X is frame edge
x * scale + pad per axis (``Letterbox``); boxes and masks are mapped back through that.

Decoding
--------
Best class per candidate, kept if its score > confidence (and its class is in ``classes``),
class-aware greedy NMS, at most ``MAX_DETECTIONS``. Mask = sigmoid(coefficients @ prototypes),
bilinearly resampled to the frame (one resampling, the composition of the upsample to the
input size, the removal of the padding and the resize to the frame), zero outside the box (as
Ultralytics' ``process_mask`` crops), > ``mask_threshold``. Only the kept detections' masks are
computed, and only inside their boxes.

Failure modes
-------------
``PerceptionError`` for a missing model file, a file onnxruntime cannot load, an input that is
not one 4-D float tensor with 3 channels, outputs without the seg layout (the message lists
what was found), and a frame that is not an H x W x 3 uint8 array. ``ValueError`` for settings
out of range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
from numpy.typing import NDArray

from eif_exec.core.errors import PerceptionError
from perception.segment.base import Image, Mask

PAD_VALUE = 114
"""Grey the letterbox pads with (Ultralytics' value)."""
DEFAULT_INPUT_SIZE = 640
"""Input height/width used when the model declares them dynamic."""
MAX_DETECTIONS = 300
"""Detections kept per frame after NMS (Ultralytics' ``max_det``)."""
MAX_NMS_CANDIDATES = 30_000
"""Highest-scoring candidates NMS considers (Ultralytics' ``max_nms``)."""
CLASS_OFFSET = 7680.0
"""Per-class shift of the boxes so NMS never compares two classes (Ultralytics' ``max_wh``)."""
BOX_ROWS = 4
"""Leading rows of ``output0``: cx, cy, w, h."""
INPUT_CHANNELS = 3
INPUT_RANK = 4
FLOAT_TENSOR = "tensor(float)"
PRED_RANK = 3
PROTO_RANK = 4

FloatArray = NDArray[np.float32]
Box = tuple[float, float, float, float]
Dim = int | str | None


@dataclass(frozen=True)
class Letterbox:
    """How a frame was fitted into the model input: input edge = frame edge * scale + pad."""

    scale_x: float
    scale_y: float
    pad_left: int
    pad_top: int

    def to_frame(self, boxes: FloatArray) -> FloatArray:
        """Boxes (n, 4: x1, y1, x2, y2) from input pixels to frame pixels (not clipped)."""
        scale = np.array([self.scale_x, self.scale_y, self.scale_x, self.scale_y], np.float32)
        pad = np.array([self.pad_left, self.pad_top, self.pad_left, self.pad_top], np.float32)
        frame: FloatArray = (boxes - pad) / scale
        return frame


@dataclass(frozen=True, eq=False)
class Detection:
    """One instance: box (x1, y1, x2, y2, frame pixels), score, class id and H x W mask."""

    box: Box
    score: float
    class_id: int
    mask: Mask


def letterbox(image: Image, input_hw: tuple[int, int]) -> tuple[FloatArray, Letterbox]:
    """The model input (1, 3, H_in, W_in) for a BGR frame, and the fit to map results back."""
    h, w = image.shape[:2]
    in_h, in_w = input_hw
    gain = min(in_h / h, in_w / w)
    new_w, new_h = round(w * gain), round(h * gain)
    left, top = round((in_w - new_w) / 2 - 0.1), round((in_h - new_h) / 2 - 0.1)
    canvas = np.full((in_h, in_w, INPUT_CHANNELS), PAD_VALUE, np.uint8)
    canvas[top : top + new_h, left : left + new_w] = (
        image
        if (new_w, new_h) == (w, h)
        else cv2.resize(image, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    )
    blob = np.ascontiguousarray(canvas[:, :, ::-1].transpose(2, 0, 1)[np.newaxis], np.float32)
    blob /= 255
    return blob, Letterbox(new_w / w, new_h / h, left, top)


class YoloSegmenter:
    """Knob instances from a YOLOv8/YOLO11 seg model in ONNX form (see the module docstring)."""

    def __init__(
        self,
        model_path: str | Path,
        *,
        confidence: float = 0.25,
        iou: float = 0.5,
        classes: Sequence[int] | None = None,
        mask_threshold: float = 0.5,
        threads: int | None = None,
    ) -> None:
        if not 0 <= confidence < 1:
            raise ValueError(f"confidence must be in [0, 1), got {confidence}")
        if not 0 < iou <= 1:
            raise ValueError(f"iou must be in (0, 1], got {iou}")
        if not 0 < mask_threshold < 1:
            raise ValueError(f"mask_threshold must be in (0, 1), got {mask_threshold}")
        if threads is not None and threads < 1:
            raise ValueError(f"threads must be at least 1, got {threads}")
        self.confidence = confidence
        self.iou = iou
        self.classes = None if classes is None else np.array(sorted(set(classes)), np.int64)
        self.mask_threshold = mask_threshold
        self._path = Path(model_path)
        if not self._path.is_file():
            raise PerceptionError(f"YOLO model {self._path}: no such file")
        options = ort.SessionOptions()
        if threads is not None:
            options.intra_op_num_threads = threads
        try:
            self._session = ort.InferenceSession(
                str(self._path), options, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own exception types, all bare
            raise PerceptionError(
                f"YOLO model {self._path}: not an ONNX model onnxruntime can load ({exc})"
            ) from exc
        self._input_name, self.input_size = self._read_input()
        self._layout([tuple(o.shape) for o in self._session.get_outputs()])

    def segment(self, image: Image) -> list[Mask]:
        """Instance masks at the frame's resolution, highest score first."""
        return [d.mask for d in self.detect(image)]

    def detect(self, image: Image) -> list[Detection]:
        """Detections with boxes, scores, classes and masks, highest score first."""
        if image.ndim != 3 or image.shape[2] != INPUT_CHANNELS or image.dtype != np.uint8:
            raise PerceptionError(
                f"expected an H x W x 3 uint8 BGR frame, got shape {image.shape} {image.dtype}"
            )
        if image.shape[0] == 0 or image.shape[1] == 0:
            raise PerceptionError(f"empty frame of shape {image.shape}")
        blob, fit = letterbox(image, self.input_size)
        outputs: list[FloatArray] = self._session.run(None, {self._input_name: blob})
        pred_index, proto_index = self._layout([o.shape for o in outputs])
        preds, protos = outputs[pred_index][0], outputs[proto_index][0]
        nm = protos.shape[0]
        class_scores = preds[BOX_ROWS:-nm]

        scores = class_scores.max(axis=0)
        candidates = np.flatnonzero(scores > self.confidence)
        class_ids = class_scores[:, candidates].argmax(axis=0)
        if self.classes is not None:
            allowed = np.isin(class_ids, self.classes)
            candidates, class_ids = candidates[allowed], class_ids[allowed]
        order = np.argsort(-scores[candidates], kind="stable")[:MAX_NMS_CANDIDATES]
        candidates, class_ids = candidates[order], class_ids[order]
        boxes = _xywh_to_xyxy(preds[:BOX_ROWS, candidates].T)
        kept = _nms(boxes + (class_ids * CLASS_OFFSET)[:, np.newaxis], self.iou)
        candidates, class_ids, boxes = candidates[kept], class_ids[kept], boxes[kept]

        h, w = image.shape[:2]
        frame_boxes = fit.to_frame(boxes).clip(0, [w, h, w, h])
        return [
            Detection(
                box=(float(box[0]), float(box[1]), float(box[2]), float(box[3])),
                score=float(scores[index]),
                class_id=int(class_id),
                mask=self._frame_mask(preds[-nm:, index], protos, box, fit, (h, w)),
            )
            for index, class_id, box in zip(candidates, class_ids, frame_boxes, strict=True)
        ]

    def _frame_mask(
        self,
        coefficients: FloatArray,
        protos: FloatArray,
        box: FloatArray,
        fit: Letterbox,
        frame_hw: tuple[int, int],
    ) -> Mask:
        """One detection's mask at the frame's resolution, zero outside its (frame) ``box``.

        The pixels whose centres lie in the box sample sigmoid(coefficients @ protos)
        bilinearly; frame pixel x maps to prototype coordinate
        ((x + 0.5) * scale + pad) * proto_size / input_size - 0.5 (half-pixel centres, as
        ``cv2.resize`` and ``F.interpolate(align_corners=False)`` use). Only the window of
        prototype pixels those samples read is decoded.
        """
        mask = np.zeros(frame_hw, np.bool_)
        x0, y0, x1, y1 = (math.ceil(float(v) - 0.5) for v in box)
        if x1 <= x0 or y1 <= y0:
            return mask
        (in_h, in_w), (nm, mh, mw) = self.input_size, protos.shape
        ax, ay = fit.scale_x * mw / in_w, fit.scale_y * mh / in_h
        bx = (0.5 * fit.scale_x + fit.pad_left) * mw / in_w - 0.5
        by = (0.5 * fit.scale_y + fit.pad_top) * mh / in_h - 0.5
        c0, c1 = _window(ax * x0 + bx, ax * (x1 - 1) + bx, mw)
        r0, r1 = _window(ay * y0 + by, ay * (y1 - 1) + by, mh)
        logits = coefficients @ protos[:, r0:r1, c0:c1].reshape(nm, -1)
        probabilities = (0.5 * (1 + np.tanh(0.5 * logits))).reshape(r1 - r0, c1 - c0)
        to_window = np.array([[ax, 0, bx + ax * x0 - c0], [0, ay, by + ay * y0 - r0]])
        sampled = cv2.warpAffine(
            probabilities,
            to_window,
            (x1 - x0, y1 - y0),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )
        mask[y0:y1, x0:x1] = sampled > self.mask_threshold
        return mask

    def _read_input(self) -> tuple[str, tuple[int, int]]:
        """The input's name and (height, width); dynamic dims become ``DEFAULT_INPUT_SIZE``."""
        inputs = self._session.get_inputs()
        found = ", ".join(f"{i.name} {i.type} {_shape_text(i.shape)}" for i in inputs)
        if len(inputs) != 1:
            raise PerceptionError(f"YOLO model {self._path}: expected one input, found {found}")
        (entry,) = inputs
        shape: list[Dim] = list(entry.shape)
        if (
            entry.type != FLOAT_TENSOR
            or len(shape) != INPUT_RANK
            or (isinstance(shape[1], int) and shape[1] != INPUT_CHANNELS)
        ):
            raise PerceptionError(
                f"YOLO model {self._path}: expected a float32 NCHW input with 3 channels, "
                f"found {found}"
            )
        height, width = (
            d if isinstance(d, int) and d > 0 else DEFAULT_INPUT_SIZE for d in shape[2:]
        )
        return entry.name, (height, width)

    def _layout(self, shapes: Sequence[Sequence[Dim]]) -> tuple[int, int]:
        """Indices of the predictions and the prototypes among the outputs, checked.

        Dims that are not known (dynamic, in the session's metadata) are not checked.
        """
        ranks = [len(s) for s in shapes]
        if sorted(ranks) == [PRED_RANK, PROTO_RANK]:
            pred_index, proto_index = ranks.index(PRED_RANK), ranks.index(PROTO_RANK)
            rows, nm = shapes[pred_index][1], shapes[proto_index][1]
            if not (isinstance(rows, int) and isinstance(nm, int)):
                return pred_index, proto_index
            if nm >= 1 and rows - BOX_ROWS - nm >= 1:
                return pred_index, proto_index
        found = ", ".join(_shape_text(s) for s in shapes)
        raise PerceptionError(
            f"YOLO model {self._path}: not a segmentation model: expected outputs "
            f"(1, 4 + nc + nm, N) and (1, nm, mh, mw) with nc, nm >= 1, found {found or 'none'}"
        )


def _xywh_to_xyxy(boxes: FloatArray) -> FloatArray:
    """Centre/size boxes (n, 4) to corner boxes."""
    half = boxes[:, 2:] / 2
    return np.concatenate([boxes[:, :2] - half, boxes[:, :2] + half], axis=1)


def _window(first: float, last: float, size: int) -> tuple[int, int]:
    """Prototype pixels [start, stop) that bilinear samples at ``first``..``last`` read.

    Samples outside [0, size - 1] read the edge pixel, as border replication does; the
    window is never empty.
    """
    start = min(max(math.floor(first), 0), size - 1)
    return start, max(min(math.floor(last) + 2, size), start + 1)


def _nms(boxes: FloatArray, iou: float) -> NDArray[np.intp]:
    """Greedy NMS over boxes sorted by descending score: indices kept, at most MAX_DETECTIONS.

    A box is dropped when its IoU with a kept, higher-scoring box exceeds ``iou``.
    """
    x1, y1, x2, y2 = boxes.T
    areas = (x2 - x1).clip(0) * (y2 - y1).clip(0)
    remaining = np.arange(len(boxes))
    kept: list[int] = []
    while remaining.size and len(kept) < MAX_DETECTIONS:
        best, rest = remaining[0], remaining[1:]
        kept.append(int(best))
        inter = (np.minimum(x2[best], x2[rest]) - np.maximum(x1[best], x1[rest])).clip(0) * (
            np.minimum(y2[best], y2[rest]) - np.maximum(y1[best], y1[rest])
        ).clip(0)
        union = areas[best] + areas[rest] - inter
        overlap = np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)
        remaining = rest[overlap <= iou]
    return np.array(kept, np.intp)


def _shape_text(shape: Sequence[Dim]) -> str:
    return "(" + ", ".join(str(d) for d in shape) + ")"
