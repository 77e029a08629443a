"""Accuracy and latency of the ONNX knob segmenter, against the classical one, on held-out frames.

.venv/bin/python benchmarks/bench_onnx.py [--frames 200] [--model PATH]

Accuracy on the real ``legoscope-studs`` frames whose source frame is in the fixed
validation split (``split_by_source(frames, 0.25, seed 0)``, never trained on): mean
matched IoU (``perception.metrics.mean_matched_iou``, mean over the frames) and the
median centroid error in px (640 px wide frames) over all matched knobs, for
``OnnxKnobSegmenter`` and ``ClassicalSegmenter(aspect=1.2)``. Latency: median ms per
``segment`` call over ``--frames`` calls of the whole ONNX segmentation (preprocess,
inference, instances, upsampling) on the held-out frames resized to the camera's 640x480,
and of the whole pose pipeline the servo runs per frame (``Perception.measure`` without the
tilt: segment, Algorithm 1, pair).
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import time
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from results import write_result
from timing import median_ms

from perception.camera import CameraConfig
from perception.evaluate import evaluate_labelled, legoscope_config
from perception.labels import list_labelled, load_yolo_polygons, split_by_source
from perception.metrics import matched_centroid_errors, mean_matched_iou
from perception.pipeline import Perception
from perception.segment.base import Segmenter
from perception.segment.classical import ClassicalSegmenter
from perception.segment.onnx_model import OnnxKnobSegmenter, default_model_path

DATASET = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "legoscope-studs"
VAL_FRACTION = 0.25
VAL_SEED = 0
DATASET_ASPECT = 1.2
CAMERA_SIZE = (640, 480)

Frame = NDArray[np.uint8]
Masks = list[NDArray[np.bool_]]


def accuracy(
    segmenter: Segmenter, images: Sequence[Frame], truths: Sequence[Masks]
) -> tuple[float, float]:
    """(mean matched IoU over frames, median centroid error px over matched knobs)."""
    ious: list[float] = []
    errors: list[float] = []
    for image, truth in zip(images, truths, strict=True):
        pred = segmenter.segment(image)
        ious.append(mean_matched_iou(pred, truth))
        errors += matched_centroid_errors(pred, truth)
    return statistics.mean(ious), statistics.median(errors) if errors else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200, help="segment calls timed")
    ap.add_argument("--model", type=Path, default=None, help="ONNX file (default: shipped)")
    args = ap.parse_args()

    _, val = split_by_source(list_labelled(DATASET), VAL_FRACTION, VAL_SEED)
    images: list[Frame] = []
    truths: list[Masks] = []
    for frame in val:
        read = cv2.imread(str(frame.image))
        if read is None:
            raise SystemExit(f"{frame.image}: unreadable")
        images.append(np.asarray(read, dtype=np.uint8))
        truths.append(load_yolo_polygons(frame.label, read.shape[1], read.shape[0]))
    print(f"held-out: {len(val)} images of {len({f.source for f in val})} source frames")

    figures: dict[str, object] = {
        "held-out images": len(val),
        "held-out source frames": len({f.source for f in val}),
    }
    onnx = OnnxKnobSegmenter(args.model)
    for name, segmenter in (
        ("onnx", onnx),
        ("classical", ClassicalSegmenter(aspect=DATASET_ASPECT)),
    ):
        iou, error = accuracy(segmenter, images, truths)
        print(f"{name:9s} mean matched IoU {iou:.3f}  median centroid error {error:.2f} px")
        figures[f"{name} mean matched IoU"] = round(iou, 3)
        figures[f"{name} median centroid error px"] = round(error, 2)

    config = legoscope_config()
    for name, segmenter in (("onnx", onnx), ("classical", ClassicalSegmenter())):
        report = evaluate_labelled(DATASET, segmenter, config, frames=val)
        print(
            f"{name:9s} whole pipeline: pair in {report.frames_with_pair}/{len(val)} frames, "
            f"median pair midpoint error {report.median_midpoint_error_px or float('nan'):.2f} px "
            f"(frames at {config.intrinsics.width}x{config.intrinsics.height})"
        )
        figures[f"{name} pair found"] = f"{report.frames_with_pair}/{len(val)}"
        figures[f"{name} median pair midpoint error px"] = (
            None
            if report.median_midpoint_error_px is None
            else round(report.median_midpoint_error_px, 2)
        )

    camera = [
        np.asarray(cv2.resize(im, CAMERA_SIZE, interpolation=cv2.INTER_AREA), dtype=np.uint8)
        for im in images
    ]
    segment_ms = median_ms(onnx, camera, args.frames)
    print(f"onnx median latency 640x480: {segment_ms:.2f} ms")
    perception = Perception(CameraConfig(), onnx)
    times = []
    for k in range(args.frames):
        start = time.perf_counter()
        perception.measure(camera[k % len(camera)], tilt=False)
        times.append(time.perf_counter() - start)
    print(
        "onnx whole pose pipeline 640x480 (segment + fit + pair): "
        f"{1000 * statistics.median(times):.2f} ms"
    )
    model = args.model or default_model_path()
    figures["model"] = f"{model.name}, sha256 {hashlib.sha256(model.read_bytes()).hexdigest()[:16]}"
    figures["model MB"] = round(model.stat().st_size / 1e6, 2)
    figures["onnx segment ms, 640x480"] = round(segment_ms, 2)
    figures["onnx pose pipeline ms, 640x480"] = round(1000 * statistics.median(times), 2)
    write_result(
        "onnx" if args.model is None else f"onnx-{args.model.stem}",
        figures,
        targets={
            "onnx mean matched IoU": ">= 0.85 (issue 3)",
            "onnx median pair midpoint error px": "<= 3 px (issue 14; issue 3: 4 px)",
            "model MB": "<= 5 MB (issue 14)",
            "onnx pose pipeline ms, 640x480": "<= 20 ms (issue 14)",
        },
    )


if __name__ == "__main__":
    main()
