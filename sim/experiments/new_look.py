"""A cell the shipped model has never seen: the simulator's ``other-cell`` look
(``sim.eif_look.OTHER_CELL_LOOK``: a dark bore, saturated plastic, the LED dots standing
out, a warmer LED; the tool nearer the knobs, ``OTHER_CELL_PEEK_HEIGHT_MM``), written as a
labelled recording that ``eif-exec adapt`` takes, and how a model reads it.

    .venv/bin/python -m sim.experiments.new_look --out DIR [--frames 40] [--seed 0]
        [--model MODEL.onnx]

writes ``DIR/images/NNNN.png``, ``DIR/labels/NNNN.txt`` (YOLO polygons of the renderer's
true knob-top masks, each at least ``MIN_RENDERED_KNOB_PX``) and ``DIR/camera.yaml`` (the
camera at that height), then prints how ``--model`` (default: the shipped one) reads every
frame: the pair found and the median midpoint error against the renderer's truth. Frames:
``perception.train.data.peek_view`` scenes (seeds apart from the training renders') at the
look's height, each a source frame of its own.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path

import cv2
import numpy as np

from perception.camera import CameraConfig
from perception.pipeline import Perception
from perception.train.data import MIN_RENDERED_KNOB_PX, peek_view
from sim.eif_look import OTHER_CELL_LOOK, OTHER_CELL_PEEK_HEIGHT_MM, Look
from sim.eif_render import render
from sim.eif_scene import ToolView

SEED_BASE = 5_000_000
"""Render seeds of the recording (apart from the training renders' and benchmarks')."""


def camera() -> CameraConfig:
    """The other cell's camera: the default one at the look's peek height."""
    return CameraConfig(peek_height_mm=OTHER_CELL_PEEK_HEIGHT_MM)


def polygon_line(mask: np.ndarray, width: int, height: int) -> str | None:
    """One YOLO polygon line of a mask's outer contour (None: no contour of 3 points)."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    c = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    c = c[:: max(1, len(c) // 64)]
    if len(c) < 3:
        return None
    pts = " ".join(f"{(x + 0.5) / width:.5f} {(y + 0.5) / height:.5f}" for x, y in c)
    return f"0 {pts}"


def write_recording(
    out: str | Path, frames: int, seed: int = 0, look: Look = OTHER_CELL_LOOK
) -> list[tuple[str, tuple[float, float] | None]]:
    """Render the recording into ``out`` (see the module) in ``look``; (name, true pair
    midpoint) each."""
    root = Path(out)
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "labels").mkdir(parents=True, exist_ok=True)
    cam = camera()
    (root / "camera.yaml").write_text(f"peek_height_mm: {OTHER_CELL_PEEK_HEIGHT_MM}\n")
    truths = []
    for i in range(frames):
        rng = np.random.default_rng([SEED_BASE, seed, i])
        scene, view, _ = peek_view(rng, SEED_BASE + i)
        view = ToolView(
            view.x_mm, view.y_mm, yaw_deg=view.yaw_deg, height_mm=OTHER_CELL_PEEK_HEIGHT_MM,
            exposure=view.exposure, seed=view.seed,
        )  # fmt: skip
        frame = render(scene, view, cam, look)
        name = f"{i:04d}"
        cv2.imwrite(str(root / "images" / f"{name}.png"), frame.image)
        h, w = frame.image.shape[:2]
        lines = [
            line
            for k in frame.knobs
            if int(k.mask.sum()) >= MIN_RENDERED_KNOB_PX
            and (line := polygon_line(k.mask, w, h)) is not None
        ]
        (root / "labels" / f"{name}.txt").write_text("\n".join(lines) + "\n")
        truths.append((name, None if frame.target is None else frame.target.midpoint_px))
    return truths


def read_recording(
    root: str | Path, truths: list[tuple[str, tuple[float, float] | None]], model: str | None
) -> dict[str, object]:
    """How ``model`` (None: the shipped one) reads the recording against the true pairs."""
    cam = camera()
    if model is not None:
        seg = cam.segmentation.model_copy(update={"model": model})
        cam = cam.model_copy(update={"segmentation": seg})
    perception = Perception(cam)
    errors, found, accepted_off = [], 0, 0
    with_pair = [(n, t) for n, t in truths if t is not None]
    for name, truth in with_pair:
        image = cv2.imread(str(Path(root) / "images" / f"{name}.png"))
        m = perception.measure(np.asarray(image, np.uint8), name, tilt=False)
        if m.pair is None:
            continue
        found += 1
        e = math.hypot(m.pair.midpoint_px[0] - truth[0], m.pair.midpoint_px[1] - truth[1])
        errors.append(e)
        accepted_off += bool(m.accepted) and e > 8.0
    return {
        "model": model or "shipped",
        "frames": len(with_pair),
        "found": found,
        "median_px": round(statistics.median(errors), 3) if errors else None,
        "accepted_over_8_px": accepted_off,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", help="the model to read it with (default: the shipped one)")
    args = ap.parse_args()
    truths = write_recording(args.out, args.frames, args.seed)
    print(json.dumps(read_recording(args.out, truths, args.model)))


if __name__ == "__main__":
    main()
