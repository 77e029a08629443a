"""Rendered EiF frames next to real endoscope frames, and the renderer's speed.

Writes ``docs/images/render_vs_real.png``: the top row holds three rendered frames (a red
2x4 at peek, a tilted yellow brick, a misplaced dark-grey brick), the bottom row three real
frames of the legoscope-studs set (640 x 640 resizes of 640 x 480 video, shown at 4:3).
Prints the mean render time per 640 x 480 frame.

    .venv/bin/python benchmarks/render_compare.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from results import write_result

from perception.camera import CameraConfig
from sim.eif_render import render
from sim.eif_scene import BRICK_COLOURS, EifScene, SceneBrick, ToolView

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "datasets" / "legoscope-studs"
OUT = REPO / "docs" / "images" / "render_vs_real.png"
THUMB = (288, 216)
TIMING_FRAMES = 30
REAL_FRAMES = ("sample.jpg", "images/*0010_jpg*", "sample_dark.jpg")


def rendered_scenes() -> list[tuple[EifScene, ToolView]]:
    red = SceneBrick("2x4", 10, 10, rot=90, colour=BRICK_COLOURS["red"])
    yellow = SceneBrick("2x4", 10, 10, rot=90, colour=BRICK_COLOURS["yellow"], pitch_deg=4)
    grey = SceneBrick("1x4", 10, 10, colour=BRICK_COLOURS["dark_grey"], dx_mm=1.2, dyaw_deg=6)
    return [
        (EifScene((red,)), ToolView(*red.pair_midpoint_mm(1))),
        (EifScene((yellow,)), ToolView(*yellow.pair_midpoint_mm(1), seed=1)),
        (EifScene((grey,)), ToolView(*grey.pair_midpoint_mm(1), yaw_deg=3, seed=2)),
    ]


def real_frames() -> list[NDArray[np.uint8]]:
    frames: list[NDArray[np.uint8]] = []
    for pattern in REAL_FRAMES:
        path = next(iter(sorted(REAL.glob(pattern))), None)
        image = None if path is None else cv2.imread(str(path))
        blank = np.zeros((THUMB[1], THUMB[0], 3), np.uint8)
        frames.append(blank if image is None else np.asarray(image, np.uint8))
    return frames


def main() -> int:
    camera = CameraConfig()
    scenes = rendered_scenes()
    renders = [render(scene, view, camera).image for scene, view in scenes]
    start = time.perf_counter()
    for k in range(TIMING_FRAMES):
        scene, view = scenes[k % len(scenes)]
        render(scene, view, camera)
    per_frame_ms = (time.perf_counter() - start) / TIMING_FRAMES * 1e3
    rows = [renders, real_frames()]
    grid = np.vstack(
        [np.hstack([cv2.resize(im, THUMB, interpolation=cv2.INTER_AREA) for im in r]) for r in rows]
    )
    OUT.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(OUT), grid, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    size = f"{camera.intrinsics.width}x{camera.intrinsics.height}"
    print(f"render: {per_frame_ms:.1f} ms per {size} frame")
    print(f"wrote {OUT} ({OUT.stat().st_size // 1024} KB)")
    write_result(
        "render_compare",
        {f"render ms per {size} frame": round(per_frame_ms, 1), "frames timed": TIMING_FRAMES},
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
