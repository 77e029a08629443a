"""The servo's first reading far off the knob pair, on rendered frames.

.venv/bin/python benchmarks/bench_far.py [--magnitudes 1.6 2.4 3.2] [--colours red blue]
    [--model PATH]

The sweep brick of ``sim.experiments.sweep.rendered_sweep`` (a 2x4 at rot 90), the reference
calibrated from one aligned reading, then one frame per direction (every 15 deg) on a
circle of each magnitude (mm) around the aligned view, measured with the servo's pair
constraints (40 deg, 12 % of one stud). Printed per segmenter (the configured one, and the
oracle: the renderer's exact masks), colour and magnitude: the mean error along the offset
(negative: the reading falls short), the median and largest error (mm), and the median and
largest yaw reading (deg; the truth is 0), next to the frames without a pair. These are the
readings whose error decides whether a servo at that calibration error converges in two
iterations or needs a third.
"""

from __future__ import annotations

import argparse
import itertools
import math
import statistics
from pathlib import Path

from results import write_result

from perception.camera import CameraConfig
from perception.pipeline import Perception, make_segmenter
from perception.segment.base import Segmenter
from sim.eif_render import RenderedFrame, render
from sim.eif_scene import BRICK_COLOURS, EifScene, SceneBrick, ToolView
from sim.experiments.sweep import PEEK_PAIR, SWEEP_BRICK, SWEEP_BRICK_AT, OracleSegmenter

DIRECTIONS_DEG = range(0, 360, 15)
SERVO_MAX_YAW_DEG = 40.0
SERVO_SPACING_TOLERANCE = 0.12


def far_readings(
    segmenter: Segmenter, camera: CameraConfig, colour: str, magnitudes: list[float]
) -> list[dict[str, object]]:
    """Print one line per magnitude; return them as rows for the result file."""
    rows: list[dict[str, object]] = []
    oracle = segmenter if isinstance(segmenter, OracleSegmenter) else None
    seeds = itertools.count(0)
    brick = SceneBrick(SWEEP_BRICK, *SWEEP_BRICK_AT, rot=90, colour=BRICK_COLOURS[colour])
    px, py = brick.pair_midpoint_mm(PEEK_PAIR)

    def shoot(x: float, y: float) -> RenderedFrame:
        frame = render(EifScene((brick,)), ToolView(x, y, yaw_deg=0.0, seed=next(seeds)), camera)
        if oracle is not None:
            oracle.masks = [k.mask for k in frame.knobs]
        return frame

    aligned = Perception(camera, segmenter).measure(shoot(px, py).image, tilt=False)
    if aligned.pair is None:
        raise SystemExit(f"{colour}: the aligned frame gives no pair")
    calibration = camera.calibration.model_copy(
        update={"pair_midpoint_px": aligned.pair.midpoint_px}
    )
    perception = Perception(camera.model_copy(update={"calibration": calibration}), segmenter)
    name = type(segmenter).__name__ if oracle is None else "oracle"
    for magnitude in magnitudes:
        along: list[float] = []
        errors: list[float] = []
        yaws: list[float] = []
        missing = 0
        for d in DIRECTIONS_DEG:
            dx = magnitude * math.cos(math.radians(d))
            dy = magnitude * math.sin(math.radians(d))
            m = perception.measure(
                shoot(px + dx, py + dy).image,
                tilt=False,
                max_yaw_deg=SERVO_MAX_YAW_DEG,
                spacing_tolerance=SERVO_SPACING_TOLERANCE,
            )
            if m.pair is None:
                missing += 1
                continue
            # image +u is the view's -x, +v its +y (as in rendered_sweep)
            ex, ey = -m.pair.offset_mm[0] - dx, m.pair.offset_mm[1] - dy
            along.append((ex * dx + ey * dy) / magnitude)
            errors.append(math.hypot(ex, ey))
            yaws.append(abs(m.pair.yaw_deg))
        if not errors:
            print(f"{name:18} {colour:6} {magnitude:3.1f} mm: no pair in any frame")
            rows.append({"segmenter": name, "colour": colour, "offset mm": magnitude,
                         "no pair": f"{missing}/{len(DIRECTIONS_DEG)}"})  # fmt: skip
            continue
        print(
            f"{name:18} {colour:6} {magnitude:3.1f} mm: along {statistics.mean(along):+.4f}  "
            f"error median {statistics.median(errors):.4f} max {max(errors):.4f} mm  "
            f"|yaw| median {statistics.median(yaws):.3f} max {max(yaws):.3f} deg  "
            f"no pair {missing}/{len(DIRECTIONS_DEG)}"
        )
        rows.append({
            "segmenter": name, "colour": colour, "offset mm": magnitude,
            "along mean mm": round(statistics.mean(along), 4),
            "error median mm": round(statistics.median(errors), 4),
            "error max mm": round(max(errors), 4),
            "|yaw| median deg": round(statistics.median(yaws), 3),
            "|yaw| max deg": round(max(yaws), 3),
            "no pair": f"{missing}/{len(DIRECTIONS_DEG)}",
        })  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--magnitudes", type=float, nargs="+", default=[1.6, 2.4, 3.2])
    ap.add_argument("--colours", nargs="+", default=["red", "blue"])
    ap.add_argument("--model", type=Path, default=None, help="ONNX file (default: shipped)")
    args = ap.parse_args()
    camera = CameraConfig()
    if args.model is not None:
        segmentation = camera.segmentation.model_copy(update={"model": str(args.model)})
        camera = camera.model_copy(update={"segmentation": segmentation})
    rows: list[dict[str, object]] = []
    for segmenter in (make_segmenter(camera), OracleSegmenter()):
        for colour in args.colours:
            rows += far_readings(segmenter, camera, colour, args.magnitudes)
    name = "far" if args.model is None else f"far-{args.model.stem}"
    write_result(name, {"readings": rows})


if __name__ == "__main__":
    main()
