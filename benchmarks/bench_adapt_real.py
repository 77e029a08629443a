"""``eif-exec adapt`` from 4 labelled source frames on a real recording in a new look.

The real frames are ``legoscope-studs`` (at 640x542, as ``bench_robust.py`` measures them),
changed into another cell's look as issue 28 describes its second session's recording
(``NEW_LOOK``: the tool 1.36x nearer, the plastic more saturated, the bore around the knobs
darker, the LED ring's eight dots in view); each frame and its labelled masks changed alike,
the labels written as YOLO polygons. The split is by source frame:

- trained on: 4 source frames (both of the dataset's copies of each) of the shipped model's
  training split (``split_by_source(frames, 0.25, 0)``), spread evenly over it;
- calibrated on and reported on: the held-out split (9 source frames that neither the
  shipped model nor the fine-tune trained on), ``adapt --eval-frames``: every other source
  frame calibrates the threshold, the others are reported on.

The camera config is ``legoscope_config`` at the nearer tool's height (25 mm / 1.36).
Writes ``docs/results/adapt-real.json``: the shipped model's and the adapted model's pair
found, median midpoint error and false accepts on the report's frames. Needs torch:

    nice -n 10 /tmp/vtrain/bin/python benchmarks/bench_adapt_real.py [--steps N]
        [--out /tmp/bench-adapt-real] [--reuse] [--pose --name adapt-real-pose] [--seed N]

``--pose``: the frames trained on labelled with pose keypoints (the two facing edge points
of the pair their polygons give, as LegoScope's studs-v3 labels a pair) instead.
``--no-labels`` (``--name adapt-real-nolabels``): ``adapt --frames`` alone on every frame of
the shipped model's training split in the new look (49 frames of 26 source frames, their
labels not given), reported on the same held-out frames.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_adapt import _adapted, _row
from bench_robust import DATASET, _saturation, chain, scale, uint8
from results import write_result

from eif_exec.core.errors import PerceptionError
from perception.camera import CameraConfig, load_camera_config
from perception.evaluate import Transform, legoscope_config
from perception.frames import conform
from perception.knob_fit import fit_knobs
from perception.labels import LabelledFrame, list_labelled, load_yolo_polygons, split_by_source
from perception.pair import locate_pair
from perception.pipeline import Perception, read_frame
from perception.pseudo_labels import pseudo_labels, read_unlabelled
from perception.segment.base import Image, Mask
from sim.experiments.new_look import polygon_line

NEARER = 1.36
"""How much nearer the new look's tool is (the issue's second session: about 1.36x)."""
TRAIN_SOURCES = 4


def dark_bore(strength: float = 0.55) -> Transform:
    """The bore around the knobs darker: a radial fall-off outside the labelled knob tops
    (dilated a little, the edge smoothed), to ``1 - strength`` at the frame's rim."""

    def apply(image: Image, masks: list[Mask]) -> tuple[Image, list[Mask]]:
        h, w = image.shape[:2]
        yy, xx = np.mgrid[0:h, 0:w]
        r = np.hypot((xx - w / 2) / (w / 2), (yy - h / 2) / (h / 2))
        fall = 1.0 - strength * np.clip((r - 0.35) / 0.6, 0.0, 1.0)
        knob = np.zeros((h, w), np.uint8)
        for k in masks:
            knob |= k.view(np.uint8)
        grown = cv2.dilate(knob, np.ones((9, 9), np.uint8))
        gain = cv2.GaussianBlur(np.where(grown > 0, 1.0, fall).astype(np.float32), (0, 0), 6)
        out = image.astype(np.float32) * gain[..., None]
        return np.asarray(np.clip(out, 0, 255), np.uint8), masks

    return apply


def led_dots(n: int = 8, radius: float = 0.16) -> Transform:
    """The LED ring's ``n`` dots in view: small saturated spots on a ring ``radius`` of the
    frame's width about its centre."""

    def apply(image: Image, masks: list[Mask]) -> tuple[Image, list[Mask]]:
        h, w = image.shape[:2]
        light = np.zeros((h, w), np.float32)
        for i in range(n):
            a = 2 * math.pi * i / n + 0.3
            centre = (
                round(w / 2 + radius * w * math.cos(a)),
                round(h / 2 + radius * w * math.sin(a)),
            )
            cv2.circle(light, centre, 9, 1.0, -1)
        light = cv2.GaussianBlur(light, (0, 0), 4) * 1.6
        out = image.astype(np.float32) + 255 * light[..., None]
        return np.asarray(np.clip(out, 0, 255), np.uint8), masks

    return apply


NEW_LOOK: Transform = chain(scale(NEARER), uint8(_saturation(1.7)), dark_bore(), led_dots())


def camera() -> CameraConfig:
    """The new look's camera: ``legoscope_config`` at the nearer tool's height."""
    config = legoscope_config()
    return config.model_copy(update={"peek_height_mm": config.peek_height_mm / NEARER})


def pose_line(masks: list[Mask], config: CameraConfig) -> str | None:
    """A pose keypoint line (LegoScope's studs-v3 format) of the pair the polygon ``masks``
    give: its box and the two facing edge points, visible (clamped into the frame); None
    without a pair."""
    try:
        a, b = locate_pair(masks, fit_knobs(masks, config), config)[0].knobs
    except PerceptionError:
        return None
    w, h = config.intrinsics.width, config.intrinsics.height
    d = math.hypot(b.u - a.u, b.v - a.v)
    du, dv = (b.u - a.u) / d, (b.v - a.v) / d
    points = ((a.u + a.r * du, a.v + a.r * dv), (b.u - b.r * du, b.v - b.r * dv))
    x0, x1 = max(0.0, min(a.u - a.r, b.u - b.r)), min(w, max(a.u + a.r, b.u + b.r))
    y0, y1 = max(0.0, min(a.v - a.r, b.v - b.r)), min(h, max(a.v + a.r, b.v + b.r))

    def at(u: float, v: float) -> str:
        return f"{min(max(u / w, 0.0), 1.0):.5f} {min(max(v / h, 0.0), 1.0):.5f}"

    box = f"{at((x0 + x1) / 2, (y0 + y1) / 2)} {(x1 - x0) / w:.5f} {(y1 - y0) / h:.5f}"
    return f"0 {box} {at(*points[0])} 2 {at(*points[1])} 2"


def write_look(frames: list[LabelledFrame], out: Path, *, pose: bool = False) -> None:
    """``frames`` in ``NEW_LOOK`` at 640x542 into ``out/images`` and ``out/labels``: the
    labelled masks as polygons, or (``pose``) the pair they give as pose keypoints."""
    config = camera()
    size = (config.intrinsics.width, config.intrinsics.height)
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "labels").mkdir(parents=True, exist_ok=True)
    for f in frames:
        image = conform(read_frame(f.image), size, "stretch")
        image, masks = NEW_LOOK(image, load_yolo_polygons(f.label, *size))
        if pose:
            lines = [line] if (line := pose_line(masks, config)) is not None else []
        else:
            lines = [line for m in masks if (line := polygon_line(m, *size)) is not None]
        cv2.imwrite(str(out / "images" / f"{f.image.stem}.png"), image)
        (out / "labels" / f"{f.image.stem}.txt").write_text("\n".join(lines) + "\n")


def _refused(images: Path, camera_yaml: Path, name: str) -> bool:
    """After ``adapt`` without labels failed: whether it refused for too few frames whose
    readings pass its checks (``perception.pseudo_labels``, fewer than 2); if so, the result
    says how many of the frames each check dropped, as ``adapt`` printed."""
    config = load_camera_config(camera_yaml)
    frames = read_unlabelled(images, config)
    kept, reasons = pseudo_labels(frames, Perception(config))
    if len(kept) >= 2:
        return False
    dropped = {why: n for why, n in reasons.most_common() if why != "kept"}
    print(
        f"no labels: {len(kept)} of {len(frames)} frames pass the checks ({dropped}): adapt refuses"
    )
    figures = {
        "frames": len(frames),
        "kept": len(kept),
        "dropped": [{"check": why, "frames": n} for why, n in dropped.items()],
        "adapted": "no",
    }
    write_result(name, figures, targets={"kept": ">= 2 (to adapt at all)"})
    return True


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, help="training steps (default: adapt's own)")
    p.add_argument("--seed", type=int, default=0, help="adapt's training seed")
    p.add_argument("--out", type=Path, default=Path("/tmp/bench-adapt-real"))
    p.add_argument("--reuse", action="store_true", help="the model already in --out")
    p.add_argument(
        "--pose",
        action="store_true",
        help="train on pose keypoint labels (the pair's two facing edge points, as LegoScope's "
        "studs-v3) instead of polygons; reported against the polygons as without",
    )
    p.add_argument(
        "--no-labels",
        action="store_true",
        help="adapt from the training split's frames without their labels (self-training)",
    )
    p.add_argument("--name", default="adapt-real", help="the result file (docs/results/NAME.json)")
    args = p.parse_args()
    out: Path = args.out
    train, held = split_by_source(list_labelled(DATASET), 0.25, 0)
    sources = sorted({f.source for f in train})
    step = (len(sources) - 1) / (TRAIN_SOURCES - 1)
    chosen = {sources[round(i * step)] for i in range(TRAIN_SOURCES)}
    if args.no_labels:
        write_look(train, out / "train")
    else:
        write_look([f for f in train if f.source in chosen], out / "train", pose=args.pose)
    write_look(held, out / "held")
    config = camera()
    intr = config.intrinsics
    (out / "camera.yaml").write_text(
        f"peek_height_mm: {config.peek_height_mm:.2f}\n"
        f"intrinsics: {{width: {intr.width}, height: {intr.height}}}\n"
    )
    model = out / "real.onnx"
    train_dir, held_dir = out / "train", out / "held"
    labels = [] if args.no_labels else ["--labels", str(train_dir / "labels")]
    try:
        report = _adapted(model, args.reuse, [
            "--frames", str(train_dir / "images"), *labels,
            "--eval-frames", str(held_dir / "images"), "--eval-labels", str(held_dir / "labels"),
            "--config", str(out / "camera.yaml"), "--out", str(model), "--seed", str(args.seed),
            *([] if args.steps is None else ["--steps", str(args.steps)]),
        ])  # fmt: skip
    except SystemExit:
        if args.no_labels and _refused(train_dir / "images", out / "camera.yaml", args.name):
            return
        raise
    if args.no_labels:
        mode = f"no labels: {len(train)} frames (real, new look)"
    else:
        kind = "pose keypoints" if args.pose else "polygons"
        mode = f"4 labelled source frames (real, new look, {kind})"
    row = _row(mode, report)
    figures = {
        "modes": [row],
        "found share before": round(report["before"]["found"] / report["before"]["frames"], 4),
        "median px before": report["before"]["median_px"],
        "found share after": row["found share after"],
        "median px after": row["median px after"],
        "false accepts after": row["false accepts after"],
    }
    targets = {
        "found share after": ">= 0.95",
        "median px after": "<= 5" if args.no_labels else "<= 3",
    }
    write_result(args.name, figures, targets=targets)


if __name__ == "__main__":
    main()
