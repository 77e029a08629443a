"""``eif-exec adapt`` on the simulator's other-cell look: each mode's before/after report on
frames it neither trained nor calibrated on, and picks at 2.4 mm of calibration error with
each model at its own threshold. Needs torch (the train extra):

    nice -n 10 /tmp/vtrain/bin/python benchmarks/bench_adapt.py [--steps N] [--trials 50]
        [--modes jogs,labels,nolabels] [--out /tmp/bench-adapt] [--thresholds 0.15,...]
        [--name adapt] [--reuse] [--no-cautious] [--bore-cuts SHARE]

- ``jogs``: ``eif-exec adapt --from-jogs --sim`` (the robot's own labels: the jog protocol
  on the simulated camera, the pair's pose solved over the shipped model's readings; every
  fourth jog frame calibrates the threshold), reported on a rendered recording of the look
  (``sim.experiments.new_look``, seeds of its own).
- ``labels``: a rendered recording of 40 frames, 4 source frames labelled and trained on,
  every other one of the rest calibrates, the others are reported on.
- ``nolabels``: no labels: 120 unlabelled frames of the look (a recording of seeds of its
  own, its label files deleted before adapt reads the folder), labelled by the readings
  that pass ``perception.pseudo_labels``' checks; every fourth kept is held out, and the
  threshold is calibrated by the checks' agreement on every frame not trained on
  (``agreement_readings``); reported on all 40 frames of the ``labels`` recording (none
  trained on).

For each: the pair found, the median midpoint error, the readings accepted at the model's
threshold and the false accepts (accepted, more than 8 px off). Then the paper's
calibration-error pick trials (``sim.experiments.calibration``: closed loop, 2.4 mm, the
other-cell look and camera) with the shipped model and each adapted one, each at its own
threshold (the shipped model's default, the adapted model's calibrated one), and with
``--thresholds`` each adapted model at those too. Every pick row runs the servo as shipped
(a refused reading: a cautious move part of the way towards it and another look,
``ServoConfig.cautious_moves``); ``--no-cautious`` adds each model's picks without those
moves (every frame from the same pose, as before them). ``--kind place``: place trials
instead (the error on the board, the peek measuring it, ``peek, pick, place, inspect``).

``--reuse``: the models (and their reports) already in ``--out`` from an earlier run of
the same ``--steps`` are taken as they are, not adapted again (the training is most of the
time; the frames they were reported on are the same seeds).
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
import sys
from pathlib import Path
from typing import Any

from results import write_result

from eif_exec.app.cli import main as cli
from eif_exec.executor.config import ServoConfig
from sim.experiments.calibration import Kind, SweepConfig, run_sweep
from sim.experiments.new_look import camera, write_recording

MAGNITUDE_MM = 2.4
UNLABELLED = 120
UNLABELLED_SEED = 2
"""The unlabelled recording's seed (the jog mode's report renders seed 1, labels' 0)."""


def _adapt(args: list[str]) -> dict[str, Any]:
    out = io.StringIO()
    code = cli(["adapt", *args], out)
    sys.stdout.write(out.getvalue())
    if code != 0:
        raise SystemExit(f"adapt {' '.join(args)}: exit {code}")
    model = Path(args[args.index("--out") + 1])
    report: dict[str, Any] = json.loads(model.with_suffix(".report.json").read_text())
    return report


def _row(mode: str, report: dict[str, Any]) -> dict[str, Any]:
    b, a = report["before"], report["after"]
    return {
        "mode": mode,
        "trained on": len(report["train_frames"]),
        "calibrated on": len(report["calibration_frames"]),
        "reported on": a["frames"],
        "found before": f"{b['found']}/{b['frames']}",
        "median px before": b["median_px"],
        "false accepts before": f"{b['false_accepts']}/{b['accepted']}",
        "found after": f"{a['found']}/{a['frames']}",
        "found share after": a["found_share"],
        "median px after": a["median_px"],
        "threshold": a["min_confidence"],
        "false accepts after": f"{a['false_accepts']}/{a['accepted']}",
        "worst accepted px after": a["worst_accepted_px"],
        "seconds": report["seconds"],
    }


def _adapted(model: Path, reuse: bool, args: list[str]) -> dict[str, Any]:
    """``model``'s report: read from beside it with ``reuse`` (if it is there), else adapted."""
    report = model.with_suffix(".report.json")
    if reuse and model.is_file() and report.is_file():
        print(f"reusing {model} ({report})", flush=True)
        loaded: dict[str, Any] = json.loads(report.read_text())
        return loaded
    return _adapt(args)


def _picks(
    model: Path | None,
    trials: int,
    threshold: float | None = None,
    *,
    cautious: bool = True,
    kind: Kind = "pick",
) -> dict[str, Any]:
    cam = camera()
    if model is not None:
        seg = cam.segmentation.model_copy(
            update={"model": str(model), "backend": "onnx", "min_confidence": threshold}
        )
        cam = cam.model_copy(update={"segmentation": seg})
    servo = ServoConfig() if cautious else ServoConfig(cautious_moves=0)
    config = SweepConfig(
        magnitudes_mm=(MAGNITUDE_MM,), trials=trials, kinds=(kind,), loops=("closed",),
        camera=cam, look="other-cell", servo=servo,
    )  # fmt: skip
    report = run_sweep(config, lambda line: print(line, flush=True))
    point = report.summary()[0]
    paused = sum(1 for t in report.trials if t.error and "does not know" in t.error)
    name = "shipped" if model is None else model.stem
    name = name if threshold is None else f"{name} at {threshold:g}"
    return {
        "model": name if cautious else f"{name}, no cautious moves",
        "cautious moves": servo.cautious_moves,
        f"{kind}s": f"{point.successes}/{point.trials}",
        f"{kind} rate": round(point.rate, 4),
        "paused (refused)": paused,
        "median peek iterations": point.median_peek_iterations,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, help="training steps (default: adapt's own choice)")
    p.add_argument("--trials", type=int, default=50)
    p.add_argument("--modes", default="jogs,labels,nolabels")
    p.add_argument("--out", type=Path, default=Path("/tmp/bench-adapt"))
    p.add_argument(
        "--thresholds",
        default="",
        help="also pick with each adapted model at these thresholds (comma-separated) instead "
        "of its own: the trade-off between refusing and picking",
    )
    p.add_argument(
        "--bore-cuts",
        default="",
        help="adapt with this share of bore cuts (eif-exec adapt --bore-cuts; default: its own)",
    )
    p.add_argument("--kind", choices=("pick", "place"), default="pick", help="the trials")
    p.add_argument("--name", default="adapt", help="the result file (docs/results/NAME.json)")
    p.add_argument(
        "--reuse",
        action="store_true",
        help="take the models already in --out (adapted by an earlier run) instead of adapting",
    )
    p.add_argument(
        "--no-cautious",
        action="store_true",
        help="also pick with each model without the servo's cautious moves (as before them)",
    )
    args = p.parse_args()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    steps = [] if args.steps is None else ["--steps", str(args.steps)]
    if args.bore_cuts:
        steps += ["--bore-cuts", args.bore_cuts]
    modes = args.modes.split(",")
    rows, models = [], []
    if "jogs" in modes:
        model = out / "jogs.onnx"
        report = _adapted(model, args.reuse, ["--from-jogs", "--sim", "--out", str(model), *steps])
        rows.append(_row("from jogs (sim)", report))
        models.append(model)
    if "labels" in modes:
        rec = out / "recording"
        write_recording(rec, 40)
        model = out / "labels.onnx"
        report = _adapted(model, args.reuse, [
            "--frames", str(rec / "images"), "--labels", str(rec / "labels"),
            "--config", str(rec / "camera.yaml"), "--train", "4", "--out", str(model), *steps,
        ])  # fmt: skip
        rows.append(_row("4 labelled frames", report))
        models.append(model)
    if "nolabels" in modes:
        rec = out / "recording"
        write_recording(rec, 40)
        unlabelled = out / "unlabelled"
        write_recording(unlabelled, UNLABELLED, seed=UNLABELLED_SEED)
        shutil.rmtree(unlabelled / "labels")  # no labels: adapt never sees them
        model = out / "nolabels.onnx"
        report = _adapted(model, args.reuse, [
            "--frames", str(unlabelled / "images"), "--eval-frames", str(rec / "images"),
            "--eval-labels", str(rec / "labels"), "--config", str(rec / "camera.yaml"),
            "--out", str(model), *steps,
        ])  # fmt: skip
        rows.append(_row("no labels", report))
        models.append(model)
    fixed = [float(t) for t in args.thresholds.split(",") if t]
    kind = args.kind
    picks = [_picks(m, args.trials, kind=kind) for m in [None, *models]]
    picks += [_picks(m, args.trials, t, kind=kind) for m in models for t in fixed]
    if args.no_cautious:
        picks += [_picks(m, args.trials, cautious=False, kind=kind) for m in [None, *models]]
    figures: dict[str, Any] = {"modes": rows, f"{kind}s": picks}
    for row in rows:
        key = row["mode"]
        figures[f"found share after ({key})"] = row["found share after"]
        figures[f"median px after ({key})"] = row["median px after"]
    for row in picks[1:]:
        if row["cautious moves"]:  # the servo as shipped: the figure the target is for
            figures[f"{kind} rate at 2.4 mm ({row['model']})"] = row[f"{kind} rate"]
    targets = {k: ">= 0.95" for k in figures if k.startswith("found share")}
    targets |= {k: "<= 3" for k in figures if k.startswith("median px")}
    targets |= {k: ">= 0.99" for k in figures if k.startswith(f"{kind} rate")}
    write_result(args.name, figures, targets=targets)


if __name__ == "__main__":
    main()
