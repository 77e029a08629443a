"""How the shipped perception holds under looks and heights it was not trained on.

Real frames: the held-out split of ``legoscope-studs`` (``split_by_source(frames, 0.25,
seed 0)``, as ``bench_onnx.py``), each frame and its labelled masks changed alike, then
measured as ``evaluate_labelled`` does (``legoscope_config``): the pair found, and the
median distance between the pair midpoint from the predicted masks and from the labelled
masks. Conditions: exposure x0.5 and x2, gamma 0.6 and 1.6, scale 0.8 and 1.25 about the
image centre (the camera ~25 % farther or nearer: the height is measured again from the
pair), a glare overlay (saturated soft spots of the LED ring on the knobs), and the three
together as the issue's second recording had them (scale 1.15, exposure x1.6, glare).

Rendered frames: the sweep's brick (``sim.experiments.sweep``) from the nominal 25 mm and
with a z error of -2 and +2 mm, random offsets within 1.5 mm and yaws within 5 deg; in the
renderer's default look (four colours on the grey plate), then in random looks
(``sim.eif_look.random_look``: LED colour temperature and brightness, gloss, ambient; the
brick and plate a ``lego_colour``; exposure 0.5-2, seeds apart from the training
renders'): the pair found and the median midpoint error against the renderer's truth.

    .venv/bin/python benchmarks/bench_robust.py [--renders 24] [--model PATH] [--servo]
        [--selection] [--more-looks] [--no-real]

``--servo``: every frame measured with the servo's own ``pitch_range`` and ``refit_beyond``
(``ServoConfig``: a pair off the peek height by 3 % is fitted again at its measured height)
instead of perception's defaults (refit beyond 15 %), as the executor measures its peeks.
``--selection``: the real rows on the validation part of ``perception.labels.selection_split``
(a split inside the training split), for a model trained with ``perception.train.train
--selection``: recipes are compared there, and the held-out frames measured once.
``--more-looks``: the real rows under ``MORE_LOOKS`` too (white balance, blur, noise, JPEG,
saturation, exposure x2.5 and x0.4, scale 0.7, twice the glare).
"""

from __future__ import annotations

import argparse
import math
import random
import statistics
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from results import write_result

from perception.camera import CameraConfig
from perception.evaluate import Transform, evaluate_labelled, legoscope_config
from perception.labels import list_labelled, selection_split, split_by_source
from perception.pair import REFIT_BEYOND
from perception.pipeline import Perception
from perception.segment.base import Image, Mask
from perception.segment.onnx_model import OnnxKnobSegmenter

DATASET = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "legoscope-studs"


def photometric(f: Callable[[np.ndarray], np.ndarray]) -> Transform:
    def apply(image: Image, masks: list[Mask]) -> tuple[Image, list[Mask]]:
        out = f(image.astype(np.float64) / 255.0)
        return np.asarray(np.clip(out * 255.0, 0, 255) + 0.5, np.uint8), masks

    return apply


def scale(s: float) -> Transform:
    def apply(image: Image, masks: list[Mask]) -> tuple[Image, list[Mask]]:
        h, w = image.shape[:2]
        m = cv2.getRotationMatrix2D((w / 2, h / 2), 0.0, s)
        warped = cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR)
        out = [
            cv2.warpAffine(k.view(np.uint8), m, (w, h), flags=cv2.INTER_NEAREST).astype(bool)
            for k in masks
        ]
        return np.asarray(warped, np.uint8), [k for k in out if k.any()]

    return apply


def glare(seed: int = 0) -> Transform:
    rng = random.Random(seed)

    def apply(image: Image, masks: list[Mask]) -> tuple[Image, list[Mask]]:
        h, w = image.shape[:2]
        light = np.zeros((h, w), np.float64)
        for k in masks:
            vv, uu = np.nonzero(k)
            if vv.size == 0:
                continue
            for _ in range(2):  # two ring reflections per knob, on its rim or top
                i = rng.randrange(vv.size)
                sigma = rng.uniform(6.0, 16.0)
                point = np.zeros((h, w), np.float64)
                point[vv[i], uu[i]] = 1.0
                spot = cv2.GaussianBlur(point, (0, 0), sigma) * (2 * math.pi * sigma**2)
                light += rng.uniform(0.6, 1.2) * spot
        out = image.astype(np.float64) + 255.0 * light[..., None]
        return np.asarray(np.clip(out, 0, 255), np.uint8), masks

    return apply


def chain(*transforms: Transform) -> Transform:
    """The transforms applied in turn."""

    def apply(image: Image, masks: list[Mask]) -> tuple[Image, list[Mask]]:
        for t in transforms:
            image, masks = t(image, masks)
        return image, masks

    return apply


CONDITIONS: dict[str, Transform | None] = {
    "as recorded": None,
    "exposure x0.5": photometric(lambda x: 0.5 * x),
    "exposure x2": photometric(lambda x: 2.0 * x),
    "gamma 0.6": photometric(lambda x: x**0.6),
    "gamma 1.6": photometric(lambda x: x**1.6),
    "scale 0.8": scale(0.8),
    "scale 1.25": scale(1.25),
    "glare": glare(),
    # the second recording: a brighter LED, more glare, the tool nearer
    "x1.6+glare+1.15": chain(scale(1.15), photometric(lambda x: 1.6 * x), glare()),
}


def uint8(f: Callable[[np.ndarray], np.ndarray]) -> Transform:
    """A change of the frame's uint8 pixels only."""

    def apply(image: Image, masks: list[Mask]) -> tuple[Image, list[Mask]]:
        return np.asarray(f(image), np.uint8), masks

    return apply


def _noise(image: np.ndarray) -> np.ndarray:
    noisy = image + np.random.default_rng(0).normal(0.0, 12.0, image.shape)
    clipped: np.ndarray = np.clip(noisy, 0, 255)
    return clipped


def _jpeg(image: np.ndarray) -> np.ndarray:
    _, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 30])
    return np.asarray(cv2.imdecode(data, cv2.IMREAD_COLOR))


def _saturation(s: float) -> Callable[[np.ndarray], np.ndarray]:
    def f(image: np.ndarray) -> np.ndarray:
        hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV).astype(np.float32)
        hsv[..., 1] = np.clip(hsv[..., 1] * s, 0, 255)
        return np.asarray(cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2BGR))

    return f


MORE_LOOKS: dict[str, Transform | None] = {
    "wb warm": photometric(lambda x: x * np.array([0.7, 1.0, 1.3])),  # BGR gains
    "wb cool": photometric(lambda x: x * np.array([1.3, 1.0, 0.75])),
    "blur 2 px": uint8(lambda x: cv2.GaussianBlur(x, (0, 0), 2.0)),
    "noise sd 12": uint8(_noise),
    "jpeg 30": uint8(_jpeg),
    "saturation 0.5": uint8(_saturation(0.5)),
    "saturation 1.5": uint8(_saturation(1.5)),
    "exposure x2.5": photometric(lambda x: 2.5 * x),
    "exposure x0.4": photometric(lambda x: 0.4 * x),
    "scale 0.7": scale(0.7),
    "glare x2": chain(glare(1), glare(2)),
}
"""Eleven more looks, not in the issue's list (``--more-looks``): the recipes of
docs/performance-history.md's "More real frames in a batch" were compared under them too."""


@dataclass(frozen=True)
class Fit:
    """``pitch_range`` and ``refit_beyond`` for ``measure`` (default: perception's)."""

    pitch_range: float | None = None
    refit_beyond: float = REFIT_BEYOND


def real(
    segmenter: OnnxKnobSegmenter,
    fit: Fit,
    selection: bool = False,
    conditions: dict[str, Transform | None] = CONDITIONS,
) -> list[dict[str, object]]:
    """Print the real rows; return them for the result file."""
    rows: list[dict[str, object]] = []
    split = selection_split if selection else split_by_source
    _, val = split(list_labelled(DATASET), 0.25, 0)
    which = "the selection split's validation" if selection else "held-out"
    config = legoscope_config()
    print(f"{which} real frames: {len(val)} (legoscope-studs, at 640x542)")
    print(f"{'condition':16s}  {'pair found':>10s}  {'median px':>9s}")
    for name, transform in conditions.items():
        r = evaluate_labelled(
            DATASET,
            segmenter,
            config,
            frames=val,
            transform=transform,
            pitch_range=fit.pitch_range,
            refit_beyond=fit.refit_beyond,
        )
        err = r.median_midpoint_error_px
        shown = "-" if err is None else f"{err:.2f}"
        print(f"{name:16s}  {r.frames_with_pair:4d} / {len(val):<3d}  {shown:>9s}")
        rows.append({
            "condition": name, "pair found": f"{r.frames_with_pair}/{len(val)}",
            "found %": round(100 * r.frames_with_pair / len(val), 1),
            "median px": None if err is None else round(err, 2),
        })  # fmt: skip
    return rows


def rendered(segmenter: OnnxKnobSegmenter, renders: int, fit: Fit) -> list[dict[str, object]]:
    """Print the rendered rows; return them for the result file."""
    rows: list[dict[str, object]] = []
    from sim.eif_look import Look, lego_colour, random_look
    from sim.eif_render import render
    from sim.eif_scene import BRICK_COLOURS, PLATE_GREY, EifScene, SceneBrick, ToolView
    from sim.experiments.sweep import PEEK_PAIR, SWEEP_BRICK, SWEEP_BRICK_AT

    config = CameraConfig()
    perception = Perception(config, segmenter)
    print(
        f"rendered frames: {renders} per row; default look: colours red, blue, yellow, white "
        "on the grey plate; random looks: sim.eif_look.random_look, lego_colour brick and "
        "plate, exposure 0.5-2"
    )
    print(f"{'look, z error':22s}  {'pair found':>10s}  {'median px':>9s}  {'height mm':>13s}")
    for randomized in (False, True):
        for dz in (-2.0, 0.0, 2.0):
            rng = random.Random(0)
            looks = np.random.default_rng([7, int(dz * 10) + 100])  # apart from training's
            found, errors, heights = 0, [], []
            for i in range(renders):
                colour = BRICK_COLOURS[("red", "blue", "yellow", "white")[i % 4]]
                look, plate, exposure = Look(), PLATE_GREY, 1.0
                if randomized:
                    look, colour, plate = random_look(looks), lego_colour(looks), lego_colour(looks)
                    exposure = float(np.exp(looks.uniform(math.log(0.5), math.log(2.0))))
                brick = SceneBrick(SWEEP_BRICK, *SWEEP_BRICK_AT, rot=90, colour=colour)
                px, py = brick.pair_midpoint_mm(PEEK_PAIR)
                view = ToolView(
                    px + rng.uniform(-1.5, 1.5), py + rng.uniform(-1.5, 1.5),
                    yaw_deg=rng.uniform(-5, 5), height_mm=25.0 + dz, exposure=exposure, seed=i,
                )  # fmt: skip
                frame = render(EifScene((brick,), plate_colour=plate), view, config, look)
                m = perception.measure(
                    frame.image, tilt=False, max_yaw_deg=40.0,
                    pitch_range=fit.pitch_range, refit_beyond=fit.refit_beyond,
                )  # fmt: skip
                if m.pair is None or frame.target is None:
                    continue
                found += 1
                errors.append(math.dist(m.pair.midpoint_px, frame.target.midpoint_px))
                heights.append(m.pair.height_mm)
            med = f"{statistics.median(errors):.2f}" if errors else "-"
            h = f"{statistics.median(heights):.2f} ({25 + dz:g})" if heights else "-"
            name = f"{'random' if randomized else 'default'}, {dz:+.1f} mm"
            print(f"{name:22s}  {found:4d} / {renders:<3d}  {med:>9s}  {h:>13s}")
            rows.append({
                "look, z error": name, "pair found": f"{found}/{renders}",
                "found %": round(100 * found / renders, 1),
                "median px": round(statistics.median(errors), 2) if errors else None,
                "height mm": round(statistics.median(heights), 2) if heights else None,
                "true height mm": 25 + dz,
            })  # fmt: skip
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--renders", type=int, default=24, help="rendered frames per row")
    ap.add_argument("--model", type=Path, default=None, help="ONNX file (default: shipped)")
    ap.add_argument("--no-real", action="store_true", help="only the rendered rows")
    ap.add_argument("--servo", action="store_true", help="measure with the servo's fit settings")
    ap.add_argument(
        "--selection",
        action="store_true",
        help="the real rows on the selection split's validation frames (a model trained with "
        "perception.train.train --selection) instead of the held-out ones",
    )
    ap.add_argument(
        "--more-looks", action="store_true", help="the real rows under MORE_LOOKS as well"
    )
    args = ap.parse_args()
    segmenter = OnnxKnobSegmenter(args.model)
    fit = Fit()
    if args.servo:
        from eif_exec.executor.config import ServoConfig

        servo = ServoConfig()
        fit = Fit(servo.pitch_range, servo.refit_beyond)
        print(
            f"the servo's fit: pitch_range {fit.pitch_range:g}, refit_beyond {fit.refit_beyond:g}"
        )
    figures: dict[str, object] = {}
    if args.no_real:
        pass
    elif DATASET.is_dir():
        conditions = {**CONDITIONS, **MORE_LOOKS} if args.more_looks else CONDITIONS
        figures["real"] = real(segmenter, fit, args.selection, conditions)
    else:
        print(f"{DATASET}: not here, real frames skipped")
    figures["rendered"] = rendered(segmenter, args.renders, fit)
    targets: dict[str, str] = {}
    for part in ("real", "rendered"):
        rows = figures.get(part)
        if isinstance(rows, list) and rows:
            found = [r["found %"] for r in rows if isinstance(r["found %"], float)]
            medians = [r["median px"] for r in rows if isinstance(r["median px"], float)]
            figures[f"{part}: lowest found %"] = min(found)
            figures[f"{part}: largest median px"] = max(medians, default=None)
            targets[f"{part}: lowest found %"] = ">= 95 % under every condition (issue 14)"
            targets[f"{part}: largest median px"] = "<= 3 px under every condition (issue 14)"
    name = "robust"
    for flag, suffix in ((args.servo, "servo"), (args.selection, "selection"),
                         (args.more_looks, "more-looks"), (args.no_real, "no-real")):  # fmt: skip
        name += f"-{suffix}" if flag else ""
    if args.model is not None:
        name += f"-{args.model.stem}"
    write_result(name, figures, targets=targets)


if __name__ == "__main__":
    main()
