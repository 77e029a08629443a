"""``eif-exec adapt``: a cell-specific knob model from the shipped one.

Few-labels mode (``--frames DIR --labels DIR``): fine-tune on a few labelled source frames
of the cell's own camera (YOLO polygons or pose keypoints, detected from the files). The
robot's own labels (``--from-jogs``, with ``--cell CELL.yaml`` or ``--sim``): the jog
protocol of ``perception.jog_labels`` on the cell's arm (``eif_exec.app.adapt_jogs``) or
the simulated camera (``sim.adapt_sim``), every frame labelled from the known jogs and one
pose of the pair solved over all of them. No labels (``--frames DIR_OR_VIDEO`` alone): the
frames whose readings fit the geometry and agree with themselves under small changes
(``perception.pseudo_labels``), labelled by them. Each way the confidence threshold is
calibrated on frames of the cell held out from training (``held_out_split``; the jog
frames' every fourth), and the report is on frames neither trained nor calibrated on,
before and after (printed; JSON and PNG beside the model: ``perception.adapt``), with the
false accepts (readings accepted more than the contract's 8 px off). The output is one
ONNX file that ``perceive --model`` and a camera config's ``segmentation.model`` take; the
threshold and where the model came from are in its metadata.

The fine-tune needs torch (the ``train`` extra); without it the command says how to get
it and exits 1 before reading anything. Perception (OpenCV) is imported only when the
command runs, so building the parser (every command) does not import it.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from eif_exec.core.errors import PerceptionError

if TYPE_CHECKING:
    from perception.adapt import CellFrame
    from perception.camera import CameraConfig
    from perception.pipeline import Perception
    from perception.segment.base import Image

NO_TORCH = (
    "eif-exec adapt trains a model and needs torch: pip install the train extra: "
    "make train-env (or pip install -r requirements/train.lock), then run it from that venv"
)
DEFAULT_TRAIN = 4
STEPS_TRIED = (150, 300)
"""The training lengths ``adapt`` tries without ``--steps``, in order, a longer one kept only
where it reads the held-out calibration frames better (``_reads_better``): on the
simulator's other-cell look 150 steps found one calibration frame's pair more than 300
(16 and 15 of 18, 1.05 and 1.06 px); on a real recording in a new look 300 read them at
2.67 px against 150's 3.73 (2.92 and 3.56 with another seed; docs/performance.md)."""
SELECTION_MARGIN = 0.1
"""A longer training's median error on the calibration frames must be this share lower to
be kept (with as many pairs found): the spread between two seeds of one training was 5-9 %
on the real recording's calibration frames, so a smaller gain is not told from chance."""
DEFAULT_RENDERED = 48
OPENING_MAX_SHARE = 0.95
"""A measured opening of more of the frame than this is no opening (everything changed)."""
EVAL_FRAMES = 30
"""Frames of the rendered recording ``--sim`` reports on."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--frames",
        help="folder of the cell's camera frames; without --labels (no labels) a folder or a "
        "video, its frames labelled by the readings that pass geometry and agreement checks",
    )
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
        "recording; of the other labelled source frames every other one calibrates the "
        "threshold and the rest are what the report measures",
    )
    p.add_argument("--eval-frames", help="report on these frames instead (all of --frames train)")
    p.add_argument("--eval-labels", help="their labels (with --eval-frames)")
    p.add_argument(
        "--steps",
        type=int,
        help="training steps (default: each of "
        + ", ".join(map(str, STEPS_TRIED))
        + ", the model that reads the calibration frames best kept)",
    )
    p.add_argument(
        "--rendered",
        type=int,
        default=DEFAULT_RENDERED,
        help=f"rendered peek frames mixed into training (default {DEFAULT_RENDERED}), so the "
        "renderer's aligned view is not forgotten; 0: the cell's frames only",
    )
    p.add_argument(
        "--bore-cuts",
        type=float,
        default=0.0,
        help="share of the cell's frames trained on with a labelled knob moved under the "
        "bore's edge (default 0: none; 0.5 found more pairs at the edge on the simulator's "
        "other-cell look but calibrated thresholds of 0.89-0.93 that refuse most readings)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--from-jogs",
        action="store_true",
        help="the robot labels its own frames: the jog protocol (83 frames of known jogs of "
        "up to 2 mm and heights under three LED levels) from where the tool is, over a knob "
        "pair at the peek height, labels from geometry (perception.jog_labels); with --cell "
        "or --sim",
    )
    p.add_argument(
        "--cell",
        help="with --from-jogs: the cell config whose arm jogs and camera records (its "
        "camera config unless --config)",
    )
    p.add_argument(
        "--sim",
        action="store_true",
        help="--from-jogs on the simulated camera in --look (sim.adapt_sim), reported on a "
        "rendered recording of that look (sim.experiments.new_look)",
    )
    p.add_argument(
        "--look", default="other-cell", help="the simulated look of --sim (sim.eif_look.LOOKS)"
    )


def _with_model(config: CameraConfig, model: str | Path) -> CameraConfig:
    """``config`` with the onnx backend and ``model``."""
    seg = config.segmentation.model_copy(update={"model": str(model), "backend": "onnx"})
    return config.model_copy(update={"segmentation": seg})


def _reads_better(key: tuple[int, float], than: tuple[int, float]) -> bool:
    """Whether calibration frames read as ``key`` (minus the pairs found, the median error)
    are read better than ``than``: more pairs found, or as many and a median at least
    ``SELECTION_MARGIN`` lower."""
    if key[0] != than[0]:
        return key[0] < than[0]
    return key[1] < (1 - SELECTION_MARGIN) * than[1]


def _bar(step: int, steps: int, loss: float, seconds: float) -> str:
    done = round(20 * step / steps)
    return f"[{'#' * done}{'.' * (20 - done)}] {step}/{steps} loss {loss:.3f} {seconds:.0f} s"


@dataclass
class Split:
    """The cell's frames for one adapt: trained on, the threshold calibrated on (held out
    from training), reported on (held out from both)."""

    train: list[CellFrame]
    calibrate: list[CellFrame]
    evaluate: list[CellFrame]
    mode: str
    images: list[Image] = field(default_factory=list)
    """Every frame of the cell (the tool's opening is measured on them)."""
    unlabelled: list[tuple[str, Image]] = field(default_factory=list)
    """No labels: the frames not trained on (named), on which the threshold is calibrated
    by the checks' agreement (``perception.pseudo_labels.agreement_readings``) instead of
    ``calibrate``'s readings against their labels."""
    agreed: float | None = None
    """Pose labels: the share of their discs trained as knob (``agreed_with``)."""


def held_out_split(frames: list[CellFrame]) -> tuple[list[CellFrame], list[CellFrame]]:
    """Labelled frames not trained on, as (calibrate, report): every other source frame
    by name (the second, fourth, ...) calibrates; one source frame alone only reports."""
    sources = sorted({f.source for f in frames})
    if len(sources) < 2:
        return [], frames
    cal = set(sources[1::2])
    return [f for f in frames if f.source in cal], [f for f in frames if f.source not in cal]


def _split(args: argparse.Namespace, base: Perception, out: TextIO) -> Split:
    """The cell's frames for ``args``' mode, labelled and read with the ``base`` model."""
    from perception.adapt import agreed_with, load_cell_frames, training_sources

    config = base.config
    if args.from_jogs:
        return _jog_split(args, base, out)
    if not args.frames:
        raise PerceptionError("adapt needs --frames (with --labels DIR, or none) or --from-jogs")
    if not args.labels:
        return _pseudo_split(args, base, out)
    frames = load_cell_frames(args.frames, args.labels, config)
    if args.eval_frames:
        if not args.eval_labels:
            raise PerceptionError("--eval-frames needs --eval-labels")
        sources = {f.source for f in frames}
        if len(sources) > 10:
            raise PerceptionError(
                f"{args.frames}: {len(sources)} source frames; adapt trains on 1-10"
            )
        train, rest = frames, load_cell_frames(args.eval_frames, args.eval_labels, config)
    else:
        chosen = set(training_sources(frames, args.train))
        train = [f for f in frames if f.source in chosen]
        rest = [f for f in frames if f.source not in chosen]
    calibrate, evaluate = held_out_split(rest)
    train, agreed = agreed_with(train, base)
    if agreed is not None:
        out.write(
            f"pose labels: {agreed:.0%} of their discs trained as knob (where the base model's "
            "masks agree, and knobs it hardly sees); the rest is left out\n"
        )
    return Split(train, calibrate, evaluate, "labels", agreed=agreed)


def _pseudo_split(args: argparse.Namespace, base: Perception, out: TextIO) -> Split:
    """No labels (``--frames DIR_OR_VIDEO`` alone): the frames whose readings pass the
    geometry and agreement checks (``perception.pseudo_labels``), labelled by them; every
    fourth kept is held out, the rest train; the threshold is calibrated on every frame
    not trained on by the checks (``agreement_readings``); the report is on
    ``--eval-frames`` (labelled) or else on every fourth kept but one, against the readings
    themselves."""
    from perception.adapt import load_cell_frames
    from perception.pseudo_labels import pseudo_labels, read_unlabelled

    config = base.config
    images = read_unlabelled(args.frames, config)
    kept, reasons = pseudo_labels(list(images), base)
    dropped = ", ".join(f"{n} {why}" for why, n in reasons.most_common() if why != "kept")
    out.write(
        f"no labels: {len(kept)} of {len(images)} frames kept (their readings fit the "
        f"geometry and agree under every change); dropped: {dropped or 'none'}\n"
    )
    if len(kept) < 2:
        raise PerceptionError(
            f"{args.frames}: {len(kept)} frame(s) whose readings pass the checks: too few to "
            "adapt from; label a few frames (--labels) or record the knobs nearer the middle"
        )
    calibrate = kept[3::4]
    if args.eval_frames:
        if not args.eval_labels:
            raise PerceptionError("--eval-frames needs --eval-labels")
        train = [f for i, f in enumerate(kept) if i % 4 != 3]
        evaluate = load_cell_frames(args.eval_frames, args.eval_labels, config)
    else:
        train = [f for i, f in enumerate(kept) if i % 4 in (0, 2)]
        evaluate = kept[1::4]
    trained = {f.name for f in train}
    # the report's own frames (kept[1::4] without --eval-frames) are not calibrated on
    reported = {f.name for f in evaluate} if not args.eval_frames else set()
    rest = [(n, im) for n, im in images if n not in trained and n not in reported]
    return Split(train, calibrate, evaluate, "no labels", [im for _, im in images], rest)


def _jog_split(args: argparse.Namespace, base: Perception, out: TextIO) -> Split:
    """``--from-jogs``: the protocol's frames (the simulated camera's with ``--sim``, else
    the cell's arm and camera), labelled from geometry (``perception.jog_labels``): every
    fourth calibrates; with ``--sim`` the rest train and a rendered recording of the look
    (seeds of its own, written under the model's name) is reported on, on a cell every
    fourth but one is reported on and the other half trains."""
    from perception.adapt import load_cell_frames
    from perception.jog_labels import JOG_PLAN, label_jog_frames

    config = base.config
    if args.sim:
        from sim.adapt_sim import jog_images
        from sim.eif_look import LOOKS
        from sim.experiments.new_look import write_recording

        if args.look not in LOOKS:
            raise PerceptionError(f"--look {args.look}: not one of {', '.join(LOOKS)}")
        images = jog_images(config, LOOKS[args.look], args.seed, JOG_PLAN)
    else:
        images = _cell_jogs(args, config, out)
    frames, pose = label_jog_frames(images, JOG_PLAN, base, seed=args.seed)
    out.write(
        f"jog protocol: {len(frames)} frames; the pair's pose solved over the "
        f"{len(pose.inliers)} readings that agree with the jogs (median "
        f"{pose.residual_px:.2f} px off)\n"
    )
    calibrate = frames[3::4]
    if args.sim:
        root = args.out.with_suffix(".eval")
        write_recording(root, EVAL_FRAMES, seed=args.seed + 1, look=LOOKS[args.look])
        train = [f for i, f in enumerate(frames) if i % 4 != 3]
        evaluate = load_cell_frames(root / "images", root / "labels", config)
        return Split(train, calibrate, evaluate, "robot-labels (sim)", images)
    train = [f for i, f in enumerate(frames) if i % 2 == 0]
    return Split(train, calibrate, frames[1::4], "robot-labels", images)


def _cell_jogs(args: argparse.Namespace, config: CameraConfig, out: TextIO) -> list[Image]:
    """The jog protocol's frames on the cell of ``--cell`` (``eif_exec.app.adapt_jogs``)."""
    from eif_exec.app.adapt_jogs import record_jogs
    from eif_exec.cell.config import load_cell_config
    from eif_exec.cell.devices import build_cell
    from perception.jog_labels import JOG_PLAN

    if not args.cell:
        raise PerceptionError("--from-jogs needs --cell CELL.yaml (or --sim)")
    cell = build_cell(load_cell_config(args.cell))

    def progress(done: int, total: int) -> None:
        if done % 15 == 0 or done == total:
            out.write(f"jogs: {done}/{total} frames\n")
            out.flush()

    cell.connect()
    try:
        return record_jogs(cell, JOG_PLAN, progress, camera=config)
    finally:
        cell.disconnect()


def _opening(
    frames: list[Image], model: Path, out: TextIO, labelled: Sequence[CellFrame] = ()
) -> Path | None:
    """The tool's opening measured from ``frames``, written beside ``model`` as
    ``M.opening.png`` for the camera config's ``opening_mask``; None (and a line saying
    why) when it cannot be measured, or when it contradicts the ``labelled`` frames
    (``opening_contradicts``)."""
    import cv2

    from perception.adapt import opening_contradicts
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
    wrong = opening_contradicts(mask, labelled)
    if wrong is not None:
        out.write(
            f"tool opening not measured: the opening measured from {len(images)} frames "
            f"({share:.0%} of the frame) {wrong}: too few views, or the scene alike in them; "
            "the camera config keeps its own opening_mask\n"
        )
        return None
    path = model.with_suffix(".opening.png")
    cv2.imwrite(str(path), mask.astype("uint8") * 255)
    out.write(
        f"tool opening measured from {len(images)} frames ({share:.0%} of the frame): "
        f"{path} (the camera config's opening_mask)\n"
    )
    return path


def _all_frames(args: argparse.Namespace, config: CameraConfig, split: Split) -> list[Image]:
    """Every frame of ``--frames`` (labelled or not) at the config's size; with
    ``--from-jogs`` the protocol's, with no labels those read."""
    if args.from_jogs or split.images:
        return split.images
    from perception.frames import conform
    from perception.labels import IMAGE_SUFFIXES
    from perception.pipeline import read_frame

    intr = config.intrinsics
    return [
        conform(read_frame(p), (intr.width, intr.height), config.frames)
        for p in sorted(Path(args.frames).iterdir())
        if p.suffix.lower() in IMAGE_SUFFIXES
    ]


def _camera_config(args: argparse.Namespace) -> CameraConfig:
    from perception.camera import CameraConfig, load_camera_config

    if args.config:
        return load_camera_config(args.config)
    if args.cell:
        from eif_exec.cell.config import load_cell_config

        return load_cell_config(args.cell).perception
    if args.sim:
        from sim.experiments.new_look import camera

        return camera()
    return CameraConfig()


def adapt(args: argparse.Namespace, out: TextIO) -> int:
    if importlib.util.find_spec("torch") is None:
        print(NO_TORCH, file=sys.stderr)
        return 1
    from perception.adapt import calibration_readings, example_rows, read_frames, write_report
    from perception.pipeline import Perception
    from perception.quality import MIN_CONFIDENCE_KEY, calibrated_threshold
    from perception.segment.onnx_model import default_model_path

    begin = time.perf_counter()
    if args.sim:
        args.from_jogs = True
    config = _camera_config(args)
    base = Path(args.model or config.segmentation.model or default_model_path())
    if not base.is_file():
        raise PerceptionError(f"{base}: no such model")
    before_p = Perception(_with_model(config, base))
    split = _split(args, before_p, out)
    train, evaluate, mode = split.train, split.evaluate, split.mode
    fmt = train[0].label_format
    sources = sorted({f.source for f in train})
    held = (
        f"{len(split.unlabelled)} not trained on to calibrate the threshold on (by the "
        "checks' agreement)"
        if split.unlabelled
        else f"{len(split.calibrate)} held out to calibrate the threshold on"
        if split.calibrate
        else "none held out to calibrate on (the threshold: the frames trained on, changed)"
    )
    out.write(
        f"adapt: {len(train)} frames of {len(sources)} source frames to train on ({fmt} "
        f"labels), {held}, {len(evaluate)} frames to report on; from {base}\n"
    )
    before = read_frames(evaluate, before_p, str(base))
    out.write(f"before: {before.line()}\n")
    out.flush()

    from perception.train.adapt import export_adapted, fine_tune, sha256

    def progress(step: int, steps: int, loss: float, seconds: float) -> None:
        if step % 10 == 0 or step == steps:
            out.write(_bar(step, steps, loss, seconds) + "\n")
            out.flush()

    # the tool's opening first: the fine-tune draws the bore's edge over labelled knobs
    args.out.parent.mkdir(parents=True, exist_ok=True)
    images = _all_frames(args, config, split)
    opening = _opening(images, args.out, out, [*train, *split.calibrate])
    from perception.opening import read_opening
    from perception.train.data import bore_shading

    mask = None if opening is None else read_opening(opening)
    shading = None if mask is None or args.bore_cuts <= 0 else bore_shading(images, mask)
    metadata = {
        "eif.adapt_mode": mode,
        "eif.adapted_from": sha256(base),
        "eif.label_format": fmt,
        "eif.train_sources": ",".join(sources),
    }
    if args.bore_cuts > 0:
        metadata["eif.bore_cuts"] = f"{args.bore_cuts:g}"
    # the training's length: --steps, else each of STEPS_TRIED, the one that reads the
    # held-out calibration frames best kept (labelled ones: not the no-labels readings)
    tried = (args.steps,) if args.steps is not None else STEPS_TRIED
    if not split.calibrate or split.unlabelled:
        tried = tried[:1]
    chosen: tuple[tuple[int, float], int, Any] | None = None
    selection: list[dict[str, Any]] = []
    for steps in tried:
        model = fine_tune(
            train,
            base,
            steps=steps,
            seed=args.seed,
            rendered=args.rendered,
            progress=progress,
            opening=mask,
            shading=shading,
            bore_cuts=args.bore_cuts,
        )
        key = (0, 0.0)
        if len(tried) > 1:
            # each candidate beside the model, not in its place: an adapt stopped here
            # leaves no half-chosen model where the final one goes
            candidate = args.out.with_suffix(f".{steps}-steps.onnx")
            export_adapted(model, candidate, train, {**metadata, "eif.steps": str(steps)})
            try:
                perception = Perception(_with_model(config, candidate))
                read = read_frames(split.calibrate, perception, "")
            finally:
                candidate.unlink(missing_ok=True)
            median = read.median_px
            key = (-read.found, math.inf if median is None else median)
            out.write(f"{steps} steps, the calibration frames: {read.line()}\n")
            selection.append({"steps": steps, "found": read.found, "median_px": median})
        if chosen is None or _reads_better(key, chosen[0]):
            chosen = (key, steps, model)
    assert chosen is not None
    _, steps, model = chosen
    if selection:
        out.write(f"kept the {steps} steps' model (the calibration frames read best)\n")
    metadata["eif.steps"] = str(steps)
    export_adapted(model, args.out, train, metadata)
    # the threshold: calibrated on held-out frames of the cell (changed a little), never
    # on those reported on
    unset = config.segmentation.model_copy(update={"min_confidence": None})
    raw = Perception(_with_model(config.model_copy(update={"segmentation": unset}), args.out))
    if split.unlabelled:
        from perception.pseudo_labels import agreement_readings

        cal = agreement_readings(split.unlabelled, raw)
        calibrated_on = [n for n, _ in split.unlabelled]
    else:
        cal = calibration_readings(split.calibrate or train, raw)
        calibrated_on = [f.name for f in split.calibrate]
    threshold = calibrated_threshold(cal)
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
        "calibration_frames": calibrated_on,
        "calibration_readings": len(cal),
        "steps": steps,
        "steps_tried": selection,
        "bore_cuts": args.bore_cuts,
        "seconds": round(time.perf_counter() - begin, 1),
        "calibrated_min_confidence": round(threshold, 4),
    }
    if split.agreed is not None:
        extra["pose_discs_agreed"] = round(split.agreed, 4)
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
