"""The paper's measurement-accuracy sweep on rendered frames, and the labelled evaluation on
the real legoscope-studs frames.

.venv/bin/python benchmarks/bench_sweep.py [--colours red yellow blue green] [--seed 0]
    [--model PATH] [--paper-sides]

Sweep (``sim.experiments.sweep.rendered_sweep``): x, y jogs of 0.5 mm (7 x 7), yaw steps of
2 deg (9), pitch x roll steps of 2 deg (7 x 7), per brick colour, with the configured
segmenter (the shipped ONNX model, or the ONNX file ``--model``, which the labelled
evaluation uses too) and with the oracle (the renderer's ground-truth masks: the fitting
error alone). The camera's opening mask is the shipped tool's (the default, the simulated
tool's); ``--no-opening``: none, so the tool's parts that cut a knob are not known to the
chord rule (``perception/chords.py``).
Printed per axis: the sample standard deviation of the error, its mean, the largest
absolute error and the frames that failed, next to the issue's targets and the paper's.

Labelled (``perception.evaluate.evaluate_labelled``): the real frames are 640x640 px,
stretched from the camera's video so that knobs look 1.18 times taller than wide; they are
resized to 640x542 px (``legoscope_config``), which makes pixels square again so that the
default fx = fy and Algorithm 1's circle model hold.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from results import write_result

from perception.camera import CameraConfig
from perception.evaluate import AXES, evaluate_labelled, legoscope_config
from perception.pipeline import make_segmenter
from sim.experiments.sweep import OracleSegmenter, SweepReport, rendered_sweep

DATASET = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "legoscope-studs"
TARGET = {"x": 0.012, "y": 0.012, "yaw": 0.08, "pitch": 0.07, "roll": 0.07}
PAPER = {"x": 0.024, "y": 0.019, "yaw": 0.158, "pitch": 0.125, "roll": 0.139}


def print_sweep(report: SweepReport) -> list[dict[str, object]]:
    """Print the sweep's table; return its rows for the result file."""
    rows: list[dict[str, object]] = []
    print(
        f"\n{report.segmenter}: bricks {', '.join(report.colours)}, seed {report.seed}, "
        f"{report.seconds:.0f} s"
    )
    print(
        f"{'axis':6}{'unit':>5}{'std':>9}{'mean':>9}{'max':>8}{'failed':>10}{'target':>8}{'paper':>7}"
    )
    for axis in AXES:
        a = report.axes[axis]
        std = "-" if a.std is None else f"{a.std:.4f}"
        mean = "-" if a.mean is None else f"{a.mean:+.4f}"
        peak = "-" if a.max_abs is None else f"{a.max_abs:.3f}"
        print(
            f"{axis:6}{a.unit:>5}{std:>9}{mean:>9}{peak:>8}{f'{a.failed}/{a.commanded}':>10}"
            f"{TARGET[axis]:>8}{PAPER[axis]:>7}"
        )
        rows.append({
            "segmenter": report.segmenter, "axis": axis, "unit": a.unit,
            "std": None if a.std is None else round(a.std, 4),
            "mean": None if a.mean is None else round(a.mean, 4),
            "max": None if a.max_abs is None else round(a.max_abs, 3),
            "failed": f"{a.failed}/{a.commanded}", "target": TARGET[axis], "paper": PAPER[axis],
        })  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--colours", nargs="+", default=["red", "yellow", "blue", "green"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", type=Path, default=None, help="ONNX file (default: shipped)")
    ap.add_argument(
        "--paper-sides",
        action="store_true",
        help="knob_fit.same_side_pairs off: each knob from the sides facing the tool centre",
    )
    ap.add_argument(
        "--no-opening",
        action="store_true",
        help="no opening mask: the tool's parts are not known to perception (chords.py)",
    )
    args = ap.parse_args()

    camera = CameraConfig()
    if args.no_opening:
        camera = camera.model_copy(update={"opening_mask": None})
    if args.paper_sides:
        fit = camera.knob_fit.model_copy(update={"same_side_pairs": False})
        camera = camera.model_copy(update={"knob_fit": fit})
    if args.model is not None:
        segmentation = camera.segmentation.model_copy(update={"model": str(args.model)})
        camera = camera.model_copy(update={"segmentation": segmentation})
    rows: list[dict[str, object]] = []
    for segmenter in (make_segmenter(camera), OracleSegmenter()):
        rows += print_sweep(rendered_sweep(segmenter, camera, args.seed, colours=args.colours))

    config = legoscope_config(camera)
    report = evaluate_labelled(DATASET, make_segmenter(config), config)
    w, h = report.frame_size
    median = report.median_midpoint_error_px
    print(f"\nlabelled: {report.n_frames} frames of {DATASET.name}, resized to {w}x{h} px")
    print(f"mean matched IoU {report.mean_iou:.3f}")
    print(
        f"frames with a pair {report.frames_with_pair} "
        f"(from the labelled masks: {report.frames_with_labelled_pair})"
    )
    print(f"median pair midpoint error {'-' if median is None else f'{median:.2f}'} px")
    print(f"median time per frame {report.median_total_ms:.1f} ms")
    name = "sweep"
    if args.model is not None:
        name += f"-{args.model.stem}"
    if args.paper_sides:
        name += "-paper-sides"
    if args.no_opening:
        name += "-no-opening"
    configured = rows[0]["segmenter"]
    stds = {r["axis"]: r["std"] for r in rows if r["segmenter"] == configured}
    figures: dict[str, object] = {f"{axis} std ({configured})": stds[axis] for axis in AXES}
    figures |= {
        "axes": rows,
        "labelled frames": report.n_frames,
        "labelled mean matched IoU": round(report.mean_iou, 3),
        "labelled frames with a pair": report.frames_with_pair,
        "labelled frames with a pair from the labels": report.frames_with_labelled_pair,
        "labelled median pair midpoint error px": None if median is None else round(median, 2),
        "labelled median ms/frame": round(report.median_total_ms, 1),
    }
    targets = {f"{axis} std ({configured})": f"<= {TARGET[axis]}" for axis in AXES}
    write_result(name, figures, targets=targets)


if __name__ == "__main__":
    main()
