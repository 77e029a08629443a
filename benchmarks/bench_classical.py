"""Latency and accuracy of the classical knob segmenter on the real legoscope-studs frames.

.venv/bin/python benchmarks/bench_classical.py [--frames 200] [--aspect 1.2]

Latency: median ms per ``segment`` call over ``--frames`` calls, on the real 640x640
frames and on the same frames resized to the camera's 640x480 (the project target is
under 5 ms for the whole classical pipeline). Accuracy: mean matched IoU (see
``perception.metrics``) and the fraction of labelled frames where some predicted mask
matches a labelled knob with IoU > 0.5.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
from results import write_result
from timing import median_ms

from perception.camera import CameraConfig
from perception.labels import list_labelled, load_yolo_polygons
from perception.metrics import match_masks, mean_matched_iou
from perception.pipeline import Perception
from perception.segment.classical import ClassicalSegmenter
from perception.tilt import find_reflection

DATASET = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "legoscope-studs"
DATASET_ASPECT = 1.2
"""Vertical / horizontal knob radius in these frames (640x480 video stretched to 640x640)."""
HIT_IOU = 0.5
CAMERA_SIZE = (640, 480)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200, help="segment calls timed")
    ap.add_argument("--aspect", type=float, default=DATASET_ASPECT)
    args = ap.parse_args()

    labelled = list_labelled(DATASET)
    segmenter = ClassicalSegmenter(aspect=args.aspect)
    images = []
    ious = []
    hits = 0
    with_knobs = 0
    for frame in labelled:
        read = cv2.imread(str(frame.image))
        if read is None:
            raise SystemExit(f"{frame.image}: unreadable")
        image = np.asarray(read, dtype=np.uint8)
        images.append(image)
        truth = load_yolo_polygons(frame.label, image.shape[1], image.shape[0])
        pred = segmenter.segment(image)
        ious.append(mean_matched_iou(pred, truth))
        if truth:
            with_knobs += 1
            hits += any(iou > HIT_IOU for _, _, iou in match_masks(pred, truth))

    camera_frames = [
        np.asarray(cv2.resize(im, CAMERA_SIZE, interpolation=cv2.INTER_AREA), dtype=np.uint8)
        for im in images
    ]
    camera_segmenter = ClassicalSegmenter(aspect=args.aspect * CAMERA_SIZE[1] / CAMERA_SIZE[0])
    print(f"frames: {len(labelled)} ({with_knobs} with labelled knobs)")
    print(f"mean matched IoU: {statistics.mean(ious):.3f}")
    print(f"frames with a knob matched at IoU > {HIT_IOU}: {hits}/{with_knobs}")
    square_ms = median_ms(segmenter, images, args.frames)
    camera_ms = median_ms(camera_segmenter, camera_frames, args.frames)
    print(f"median latency 640x640: {square_ms:.2f} ms")
    print(f"median latency 640x480: {camera_ms:.2f} ms")
    # the servo loop's work per frame: segment, fit (Algorithm 1 with sub-pixel lines), pair;
    # the tilt is read only when inspecting
    perception = Perception(CameraConfig(), camera_segmenter)
    timings: dict[str, list[float]] = {"pose": [], "tilt": []}
    for k in range(args.frames):
        image = camera_frames[k % len(camera_frames)]
        start = time.perf_counter()
        m = perception.measure(image, tilt=False)
        timings["pose"].append(time.perf_counter() - start)
        start = time.perf_counter()
        find_reflection(image, knob_masks=m.masks)
        timings["tilt"].append(time.perf_counter() - start)
    pose, tilt = (1000 * statistics.median(timings[k]) for k in ("pose", "tilt"))
    print(f"whole classical pose pipeline 640x480 (segment + fit + pair): {pose:.2f} ms")
    print(f"reflection search for the tilt (inspect only) 640x480: {tilt:.2f} ms")
    write_result(
        "classical",
        {
            "frames": len(labelled),
            "frames with labelled knobs": with_knobs,
            "mean matched IoU": round(statistics.mean(ious), 3),
            f"frames with a knob matched at IoU > {HIT_IOU}": f"{hits}/{with_knobs}",
            "segment ms, 640x640": round(square_ms, 2),
            "segment ms, 640x480": round(camera_ms, 2),
            "pose pipeline ms, 640x480": round(pose, 2),
            "tilt reflection search ms, 640x480": round(tilt, 2),
        },
        targets={"pose pipeline ms, 640x480": "<= 5 ms (issue 14)"},
    )


if __name__ == "__main__":
    main()
