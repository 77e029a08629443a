"""The trained knob segmenter: a tiny U-Net (``perception/models/knobseg.onnx``) on onnxruntime.

Pipeline for one BGR frame of any size (640x480 from the camera, 640x640 in the
``legoscope-studs`` data set, which is the camera's video stretched vertically):

1. ``preprocess``: resize (``cv2.INTER_AREA``) to the model's fixed input size (the
   shipped model's is ``INPUT_SIZE``; a model of another size is read from its input shape)
   regardless of the aspect ratio (so a 640x480 frame is stretched exactly as the 640x640
   training frames are), scale to [0, 1] float32, NCHW. Training uses this same function.
2. The network gives per-pixel logits of ``CLASSES``: background, knob top, knob boundary
   (the outer ring of each knob top, ``boundary_px(size)`` input pixels wide).
3. ``instances_from_logits``: connected components (8-connected) of the pixels whose most
   likely class is the knob top are the knob cores (the boundary class cuts touching
   knobs apart); cores under ``min_core_px(size)`` input pixels are dropped; each core is
   grown back by ``boundary_px(size)`` pixels into the knob foreground (top or boundary
   more likely than background).
4. Each instance is upsampled to the frame's resolution (bilinear on the 0/1 mask grown by
   one more input pixel, threshold 0.5) and cut by ``edge_field``, the log-odds of knob
   (top or boundary) against background, interpolated bilinearly to the frame: a frame
   pixel belongs to the knob where the log-odds is positive (knob more likely than
   background). The log-odds changes about linearly across an edge, so its interpolated
   zero keeps where the edge lies inside an input pixel (4 px of a 640 px wide frame);
   the probability, which saturates within a pixel of the edge, puts it near the middle
   between two input pixels' centres. The masks are H x W like the frame.

Failure modes: a missing, unreadable or non-model file raises ``PerceptionError``, as does
a model whose input/output shapes are not ``(1, 3, h, w)`` / ``(1, 3, h, w)`` with a fixed
``h`` and ``w``; a frame that is not H x W x 3 uint8 raises ``ValueError``. A frame with
no knob (or a black frame) gives an empty list.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort
from numpy.typing import NDArray

from eif_exec.core.errors import PerceptionError
from perception.segment.base import Image, Mask

INPUT_SIZE = (160, 160)
"""Network input (width, height) in px of the shipped model and of training: every frame is
resized to it (4 x 3 px of a 640x480 frame per input pixel)."""
CLASSES = ("background", "knob_top", "knob_boundary")
BOUNDARY_FRACTION = 1 / 80
"""Width of the boundary ring as a share of the input width (2 input px at 160 wide: 8 px of
a 640 px wide frame)."""
MIN_CORE_FRACTION = 25 / (160 * 160)
"""Knob cores smaller than this share of the input area are noise (a whole knob top is about
4 % of it)."""
DEFAULT_THREADS = 2
MODEL_RESOURCE = "knobseg.onnx"


def default_model_path() -> Path:
    """The shipped model, ``perception/models/knobseg.onnx``."""
    return Path(__file__).resolve().parents[1] / "models" / MODEL_RESOURCE


def boundary_px(size: tuple[int, int]) -> int:
    """Width (input px) of the boundary ring at input ``size`` (width, height)."""
    return max(1, round(BOUNDARY_FRACTION * size[0]))


def min_core_px(size: tuple[int, int]) -> int:
    """Smallest knob core (input px) kept at input ``size`` (width, height)."""
    return max(1, round(MIN_CORE_FRACTION * size[0] * size[1]))


def preprocess(image: Image, size: tuple[int, int] = INPUT_SIZE) -> NDArray[np.float32]:
    """A BGR uint8 H x W x 3 frame as the network's ``(1, 3, h, w)`` float32 input in [0, 1]
    at ``size`` (w, h).

    ``ValueError`` for anything but a non-empty H x W x 3 uint8 array.
    """
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3 or image.size == 0:
        raise ValueError(f"expected an H x W x 3 uint8 BGR frame, got {image.dtype} {image.shape}")
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    chw = np.transpose(np.asarray(small, dtype=np.float32), (2, 0, 1)) * np.float32(1 / 255)
    return np.ascontiguousarray(chw[np.newaxis])


def instances_from_logits(logits: NDArray[np.float32]) -> list[NDArray[np.uint8]]:
    """0/1 uint8 instance masks at the input resolution from ``(3, h, w)`` logits.

    See step 3 of the module docstring. Ordered by component label (top to bottom scan).
    """
    size = (logits.shape[2], logits.shape[1])
    best = np.argmax(logits, axis=0)
    core = (best == 1).astype(np.uint8)
    foreground = (logits[0] < np.maximum(logits[1], logits[2])).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(core, connectivity=8)
    smallest = min_core_px(size)
    kept = [k for k in range(1, count) if stats[k, cv2.CC_STAT_AREA] >= smallest]
    if not kept:
        return []
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * boundary_px(size) + 1,) * 2)
    masks = []
    for k in kept:
        grown = cv2.dilate((labels == k).astype(np.uint8), kernel)
        masks.append(np.asarray(grown & foreground, dtype=np.uint8))
    return masks


def edge_field(logits: NDArray[np.float32]) -> NDArray[np.float32]:
    """The ``(h, w)`` log-odds of knob (top or boundary) against background from ``(3, h, w)``
    logits: positive where a knob is more likely, zero on the edge (module, step 4)."""
    return np.asarray(np.logaddexp(logits[1], logits[2]) - logits[0], dtype=np.float32)


class OnnxKnobSegmenter:
    """``Segmenter`` backed by the trained ONNX knob model (CPU onnxruntime)."""

    def __init__(
        self, model_path: str | Path | None = None, threads: int = DEFAULT_THREADS
    ) -> None:
        """Load ``model_path`` (default: the shipped model) with ``threads`` intra-op threads.

        Raises ``PerceptionError`` when the file is missing, is not a loadable ONNX model,
        or does not map ``(1, 3, h, w)`` to ``(1, 3, h, w)`` with a fixed ``h`` and ``w``
        (the input size the frames are resized to, ``input_size``).
        """
        path = Path(model_path) if model_path is not None else default_model_path()
        if not path.is_file():
            raise PerceptionError(f"{path}: knob segmentation model not found")
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.log_severity_level = 3
        try:
            self._session = ort.InferenceSession(
                str(path), sess_options=options, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own untyped exception classes
            raise PerceptionError(f"{path}: not a loadable ONNX model: {exc}") from exc
        inputs, outputs = self._session.get_inputs(), self._session.get_outputs()
        shape = list(inputs[0].shape) if len(inputs) == 1 else []
        fixed = len(shape) == 4 and all(isinstance(d, int) and d > 0 for d in shape)
        if (
            not fixed
            or shape[:2] != [1, 3]
            or len(outputs) != 1
            or list(outputs[0].shape) != [1, len(CLASSES), *shape[2:]]
        ):
            raise PerceptionError(
                f"{path}: expected a model mapping [1, 3, h, w] to [1, {len(CLASSES)}, h, w] "
                f"with a fixed h and w, got {[i.shape for i in inputs]} -> "
                f"{[o.shape for o in outputs]}"
            )
        self.metadata: dict[str, str] = dict(self._session.get_modelmeta().custom_metadata_map)
        """The model's ONNX metadata: what an adapted model learned besides its weights
        (``perception.train.adapt``: ``eif.min_confidence``, ``eif.adapted_from``, ...)."""
        self._input = str(inputs[0].name)
        self.input_size: tuple[int, int] = (int(shape[3]), int(shape[2]))
        """(width, height) of the model's input."""
        self.path = path

    def logits(self, image: Image) -> NDArray[np.float32]:
        """The network's ``(3, h, w)`` logits for ``image`` (see ``preprocess``)."""
        out = self._session.run(None, {self._input: preprocess(image, self.input_size)})
        return np.asarray(out[0][0], dtype=np.float32)

    def segment(self, image: Image) -> list[Mask]:
        """Knob-top instance masks, H x W bool like ``image`` (any order, maybe none)."""
        height, width = image.shape[:2]
        logits = self.logits(image)
        # edges come from the log-odds interpolated to the frame, not from the blocky
        # low-resolution labels nor the saturating probability (module, step 4)
        field = cv2.resize(edge_field(logits), (width, height), interpolation=cv2.INTER_LINEAR)
        room = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
        masks: list[Mask] = []
        for small in instances_from_logits(logits):
            region = cv2.dilate(small, room).astype(np.float32)
            up = cv2.resize(region, (width, height), interpolation=cv2.INTER_LINEAR) > 0.5
            masks.append(np.asarray(up & (field > 0), dtype=np.bool_))
        return masks
