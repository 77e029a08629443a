"""``eif-exec adapt``: a cell-specific knob model from the shipped one.

Few-labels mode (``--frames DIR --labels DIR``): fine-tune on a few labelled source frames
of the cell's own camera (YOLO polygons or pose keypoints, detected from the files),
calibrate the confidence threshold on them, and report before and after on labelled frames
it did not train on (printed; JSON and PNG beside the model: ``perception.adapt``). The
output is one ONNX file that ``perceive --model`` and a camera config's
``segmentation.model`` take; the threshold and where the model came from are in its
metadata.

The fine-tune needs torch (the ``train`` extra); without it the command says how to get
it and exits 1 before reading anything. Perception (OpenCV) is imported only when the
command runs, so building the parser (every command) does not import it.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from eif_exec.core.errors import PerceptionError

if TYPE_CHECKING:
    from perception.adapt import CellFrame
    from perception.camera import CameraConfig
    from perception.segment.base import Image

NO_TORCH = (
    "eif-exec adapt trains a model and needs torch: pip install the train extra: "
    "make train-env (or pip install -r requirements/train.lock), then run it from that venv"
)
DEFAULT_TRAIN = 4
DEFAULT_STEPS = 150
DEFAULT_RENDERED = 48
OPENING_MAX_SHARE = 0.95
"""A measured opening of more of the frame than this is no opening (everything changed)."""
EVAL_FRAMES = 30
"""Frames of the rendered recording ``--sim`` reports on."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", help="folder of the cell's camera frames")
    p.add_argument(
        "--labels",
        help="folder of YOLO label files named like the frames (STEM.txt): segmentation "
        "polygons (0 x1 y1 x2 y2 ...) or pose keypoints (0 cx cy w h x1 y1 v1 x2 y2 v2: the "
        "target pair's two facing edge points)",
    )
    p.add_argument("--config", help="the cell's camera config (YAML; default: the default)")
    p.add_argument("--out", required=True, type=Path, help="the adapted model (.onnx)")
    p.add_argument("--model", help="the model to start from (default: the config's, or shipped)")
    p.add_argument(
        "--train",
        type=int,
        default=DEFAULT_TRAIN,
        help=f"source frames to train on (1-10, default {DEFAULT_TRAIN}), spread over the "
        "recording; the other labelled frames are what the report measures",
    )
    p.add_argument("--eval-frames", help="report on these frames instead (all of --frames train)")
    p.add_argument("--eval-labels", help="their labels (with --eval-frames)")
    p.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="training steps")
    p.add_argument(
        "--rendered",
        type=int,
        default=DEFAULT_RENDERED,
        help=f"rendered peek frames mixed into training (default {DEFAULT_RENDERED}), so the "
        "renderer's aligned view is not forgotten; 0: the cell's frames only",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--sim",
        action="store_true",
        help="the robot labels its own frames on the simulated camera (sim.adapt_sim: the "
        "jog protocol at a known pair, labels from geometry) in --look; reported on a "
        "rendered recording of that look (sim.experiments.new_look)",
    )
    p.add_argument(
        "--look", default="other-cell", help="the simulated look of --sim (sim.eif_look.LOOKS)"
    )


def _with_model(config: CameraConfig, model: str | Path) -> CameraConfig:
    """``config`` with the onnx backend and ``model``."""
    seg = config.segmentation.model_copy(update={"model": str(model), "backend": "onnx"})
    return config.model_copy(update={"segmentation": seg})


def _bar(step: int, steps: int, loss: float, seconds: float) -> str:
    done = round(20 * step / steps)
    return f"[{'#' * done}{'.' * (20 - done)}] {step}/{steps} loss {loss:.3f} {seconds:.0f} s"


def _split(
    args: argparse.Namespace, config: CameraConfig
) -> tuple[list[CellFrame], list[CellFrame]]:
    from perception.adapt import load_cell_frames, training_sources

    if args.sim:
        return _sim_frames(args, config)
    if not args.frames or not args.labels:
        raise PerceptionError("adapt needs --frames DIR and --labels DIR (or --sim)")
    frames = load_cell_frames(args.frames, args.labels, config)
    if args.eval_frames:
        if not args.eval_labels:
            raise PerceptionError("--eval-frames needs --eval-labels")
        sources = {f.source for f in frames}
        if len(sources) > 10:
            raise PerceptionError(
                f"{args.frames}: {len(sources)} source frames; adapt trains on 1-10"
            )
        return frames, load_cell_frames(args.eval_frames, args.eval_labels, config)
    chosen = set(training_sources(frames, args.train))
    return [f for f in frames if f.source in chosen], [f for f in frames if f.source not in chosen]


def _sim_frames(
    args: argparse.Namespace, config: CameraConfig
) -> tuple[list[CellFrame], list[CellFrame]]:
    """``--sim``: the jog protocol's frames to train on, a rendered recording of the look
    (seeds of its own, written under the model's name) to report on."""
    from perception.adapt import load_cell_frames
    from sim.adapt_sim import jog_frames
    from sim.eif_look import LOOKS
    from sim.experiments.new_look import write_recording

    if args.look not in LOOKS:
        raise PerceptionError(f"--look {args.look}: not one of {', '.join(LOOKS)}")
    look = LOOKS[args.look]
    root = args.out.with_suffix(".eval")
    write_recording(root, EVAL_FRAMES, seed=args.seed + 1, look=look)
    return jog_frames(config, look, args.seed), load_cell_frames(
        root / "images", root / "labels", config
    )


def _opening(frames: list[Image], model: Path, out: TextIO) -> Path | None:
    """The tool's opening measured from ``frames``, written beside ``model`` as
    ``M.opening.png`` for the camera config's ``opening_mask``; None (and a line saying
    why) when it cannot be measured."""
    import cv2

    from perception.opening import measure_opening

    images = list(frames)
    try:
        mask = measure_opening(images)
    except PerceptionError as exc:
        out.write(f"tool opening not measured: {exc}\n")
        return None
    share = float(mask.mean())
    if share > OPENING_MAX_SHARE:
        out.write(
            f"tool opening not measured: {share:.0%} of the frame changes across the frames "
            "(the tool too: the LED level changed between them)\n"
        )
        return None
    path = model.with_suffix(".opening.png")
    cv2.imwrite(str(path), mask.astype("uint8") * 255)
    out.write(
        f"tool opening measured from {len(images)} frames ({share:.0%} of the frame): "
        f"{path} (the camera config's opening_mask)\n"
    )
    return path


def _all_frames(
    args: argparse.Namespace, config: CameraConfig, train: list[CellFrame]
) -> list[Image]:
    """Every frame of ``--frames`` (labelled or not) at the config's size; with ``--sim``
    the frames trained on."""
    if args.sim:
        return [f.image for f in train]
    from perception.frames import conform
    from perception.labels import IMAGE_SUFFIXES
    from perception.pipeline import read_frame

    intr = config.intrinsics
    return [
        conform(read_frame(p), (intr.width, intr.height), config.frames)
        for p in sorted(Path(args.frames).iterdir())
        if p.suffix.lower() in IMAGE_SUFFIXES
    ]


def adapt(args: argparse.Namespace, out: TextIO) -> int:
    if importlib.util.find_spec("torch") is None:
        print(NO_TORCH, file=sys.stderr)
        return 1
    from perception.adapt import calibration_readings, example_rows, read_frames, write_report
    from perception.camera import CameraConfig, load_camera_config
    from perception.pipeline import Perception
    from perception.quality import MIN_CONFIDENCE_KEY, calibrated_threshold
    from perception.segment.onnx_model import default_model_path

    begin = time.perf_counter()
    if args.config:
        config = load_camera_config(args.config)
    elif args.sim:
        from sim.experiments.new_look import camera

        config = camera()
    else:
        config = CameraConfig()
    base = Path(args.model or config.segmentation.model or default_model_path())
    if not base.is_file():
        raise PerceptionError(f"{base}: no such model")
    train, evaluate = _split(args, config)
    mode = "robot-labels (sim)" if args.sim else "labels"
    fmt = train[0].label_format
    sources = sorted({f.source for f in train})
    out.write(
        f"adapt: {len(train)} frames of {len(sources)} source frames to train on ({fmt} "
        f"labels), {len(evaluate)} frames to report on; from {base}\n"
    )
    before_p = Perception(_with_model(config, base))
    before = read_frames(evaluate, before_p, str(base))
    out.write(f"before: {before.line()}\n")
    out.flush()

    from perception.train.adapt import export_adapted, fine_tune, sha256

    def progress(step: int, steps: int, loss: float, seconds: float) -> None:
        if step % 10 == 0 or step == steps:
            out.write(_bar(step, steps, loss, seconds) + "\n")
            out.flush()

    model = fine_tune(
        train, base, steps=args.steps, seed=args.seed, rendered=args.rendered, progress=progress
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    metadata = {
        "eif.adapt_mode": mode,
        "eif.adapted_from": sha256(base),
        "eif.label_format": fmt,
        "eif.train_sources": ",".join(sources),
        "eif.steps": str(args.steps),
    }
    export_adapted(model, args.out, train, metadata)
    # the threshold: calibrated on the frames trained on (changed a little), never the others
    unset = config.segmentation.model_copy(update={"min_confidence": None})
    raw = Perception(_with_model(config.model_copy(update={"segmentation": unset}), args.out))
    threshold = calibrated_threshold(calibration_readings(train, raw))
    export_adapted(model, args.out, train, {**metadata, MIN_CONFIDENCE_KEY: f"{threshold:.4f}"})
    after_p = Perception(_with_model(config, args.out))
    after = read_frames(evaluate, after_p, str(args.out))
    out.write(f"after:  {after.line()}\n")
    extra = {
        "mode": mode,
        "base_model": str(base),
        "model": str(args.out),
        "label_format": fmt,
        "train_sources": sources,
        "train_frames": [f.name for f in train],
        "steps": args.steps,
        "seconds": round(time.perf_counter() - begin, 1),
        "calibrated_min_confidence": round(threshold, 4),
    }
    opening = _opening(_all_frames(args, config, train), args.out, out)
    if opening is not None:
        extra["opening_mask"] = str(opening)
    json_path, png_path = write_report(
        args.out, before, after, extra, example_rows(evaluate, before_p, after_p)
    )
    out.write(
        f"wrote {args.out} (min_confidence {threshold:.2f} in its metadata), {json_path}, "
        f"{png_path} in {time.perf_counter() - begin:.0f} s\n"
    )
    return 0
