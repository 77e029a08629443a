"""Algorithm 1 speed: the fast fit against the reference optimiser, on the same masks.

Masks are knob discs of the default camera (radius ~80 px in a 640x480 frame) with the far
side occluded and segmentation noise, two per frame (a knob pair). Prints the median time
per frame of each fit over the frames and their ratio, measured in one run. The reference
(scipy's bounded minimiser) is the tests' ``tests/perception/knob_reference.py``.

    .venv/bin/python benchmarks/bench_knobs.py [--frames 200]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from results import write_result

# the reference fit lives with the tests (scipy is a development dependency only)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from perception.camera import CameraConfig
from perception.knob_fit import fit_knob
from perception.segment.base import Mask
from tests.perception.knob_reference import fit_knob_reference

H, W = 480, 640


def frame_masks(rng: np.random.Generator, radius: float) -> list[Mask]:
    vv, uu = np.mgrid[0:H, 0:W]
    masks = []
    for dv in (-132.8, 132.8):  # a vertical pair, one stud apart at 25 mm
        u0, v0 = W / 2 + rng.normal(0, 20), H / 2 + dv + rng.normal(0, 20)
        m = (uu - u0) ** 2 + (vv - v0) ** 2 <= radius**2
        m &= rng.random(m.shape) > 0.03
        m &= (vv >= v0 - radius * 0.6) if dv < 0 else (vv <= v0 + radius * 0.6)
        masks.append(m)
    return masks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    args = ap.parse_args()
    config = CameraConfig()
    area, centre = config.expected_knob_area_px(), (W / 2, H / 2)
    rng = np.random.default_rng(0)
    frames = [frame_masks(rng, config.knob_radius_px()) for _ in range(args.frames)]
    timings: dict[str, list[float]] = {"fast": [], "reference": []}
    for masks in frames:
        for name, fit in (("fast", fit_knob), ("reference", fit_knob_reference)):
            t0 = time.perf_counter()
            for m in masks:
                fit(m, centre, area)
            timings[name].append(time.perf_counter() - t0)
    fast = statistics.median(timings["fast"]) * 1e3
    ref = statistics.median(timings["reference"]) * 1e3
    print(f"frames: {args.frames} (2 knobs each, 640x480)")
    print(f"fast fit (Algorithm 1, histogram)  median {fast:7.3f} ms/frame")
    print(f"reference (scan + scipy bounded)   median {ref:7.3f} ms/frame")
    print(f"speed-up                           {ref / fast:7.1f}x")
    write_result(
        "knobs",
        {
            "frames": args.frames,
            "fast fit ms/frame": round(fast, 3),
            "reference ms/frame": round(ref, 3),
            "speed-up": round(ref / fast, 1),
        },
        targets={"speed-up": "none since issue 14 (issue 3: >= 20x)"},
    )


if __name__ == "__main__":
    main()
