"""``eif-exec experiment``: the paper's experiments through the real drivers against the
simulated cell, each writing CSV files and a PNG figure.

* ``calibration-sweep``: pick and place success rate against calibration error, open loop
  and EiF closed loop (``sim.experiments.calibration``);
* ``accuracy``: the measurement-accuracy jog protocol (``sim.experiments.accuracy``).

``sim.experiments.sweep`` runs the same protocol on rendered frames without the drivers
(``eif-exec eval perception --sweep``).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TextIO, cast

DEFAULT_OUT = "experiments"


def add_arguments(sp: argparse.ArgumentParser) -> None:
    from sim.experiments.calibration import DEFAULT_TRIALS
    from sim.experiments.common import PAPER_MAGNITUDES_MM, TIME_SCALE, TRIAL_TYPES

    sub = sp.add_subparsers(dest="experiment", required=True, metavar="EXPERIMENT")
    cs = sub.add_parser(
        "calibration-sweep",
        help="pick/place success rate against calibration error, open loop and EiF",
        description="The paper's 'Calibration Error Correction' experiment on the simulated "
        "cell through the real drivers: per magnitude, N trials with seeded random "
        "directions, pick trials with the error on the stock, place trials with it on the "
        "board; success judged from the world's ground truth. Writes "
        "calibration-sweep-trials.csv, calibration-sweep.csv and calibration-sweep.png.",
    )
    cs.add_argument(
        "--trials", type=int, default=DEFAULT_TRIALS, help=f"per point (default {DEFAULT_TRIALS})"
    )
    cs.add_argument(
        "--magnitudes",
        default=",".join(f"{m:g}" for m in PAPER_MAGNITUDES_MM),
        metavar="MM,...",
        help="calibration errors in mm (default: the paper's, 0 to 3.2 by 0.4)",
    )
    cs.add_argument("--kinds", default="pick,place", help="pick, place or both (default)")
    cs.add_argument("--loops", default="open,closed", help="open, closed or both (default)")
    cs.add_argument("--seed", type=int, default=0, help="seed of directions and physics")
    cs.add_argument(
        "--time-scale",
        type=float,
        default=TIME_SCALE,
        help=f"simulated seconds per wall second (default {TIME_SCALE:g})",
    )
    cs.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help="output folder")
    cs.add_argument(
        "--brick",
        choices=TRIAL_TYPES,
        default="2x4",
        help="the trial's brick: the paper's 2x4 (default) or a 1x1 (one knob)",
    )
    cs.add_argument(
        "--z-error",
        type=float,
        default=0.0,
        metavar="MM",
        help="the plate under test also MM off in z (higher in even trials, lower in odd)",
    )
    cs.add_argument(
        "--random-looks",
        action="store_true",
        help="every trial's frames in another look: LED colour and brightness, gloss, ambient",
    )
    cs.add_argument(
        "--look",
        default="default",
        choices=["default", "other-cell"],
        help="every trial's frames in this look (sim.eif_look.LOOKS; other-cell: with "
        "--camera a config of its 21 mm peek height and an adapted model)",
    )
    _camera_argument(cs)
    cl = sub.add_parser(
        "calibration-learning",
        help="whole builds against calibration error, learning the plates' poses on and off",
        description="The learned-calibration series: a plan (default: the house) built in a "
        "fresh simulated cell per run, its plates shifted MM in a seeded direction and turned "
        "--yaw-deg about their origins, with executor.calibration.learn on and off "
        "(alternating). Per point: builds that completed with every brick placed, servo "
        "iterations per peek, seconds per brick, the board estimate's error against the "
        "injected one after the 5th brick and at the end. Writes calibration_learning.csv.",
    )
    cl.add_argument("--plan", type=Path, help="the plan to build (default plans/house.yaml)")
    cl.add_argument("--magnitudes", default="0.8,1.6,2.4,3.2", metavar="MM,...")
    cl.add_argument("--yaw-deg", type=float, default=0.5, help="plate yaw error (default 0.5)")
    cl.add_argument("--seeds", type=int, default=2, help="runs per point and learning (2)")
    cl.add_argument("--learn", default="on,off", help="on, off or both (default)")
    cl.add_argument(
        "--time-scale",
        type=float,
        default=TIME_SCALE,
        help=f"simulated seconds per wall second (default {TIME_SCALE:g})",
    )
    cl.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help="output folder")
    _camera_argument(cl)
    ac = sub.add_parser(
        "accuracy",
        help="the measurement-accuracy jog protocol through the camera driver",
        description="The paper's 'Measurement Accuracy' protocol on the simulated cell: "
        "align over a 2x4's knob pair, jog the arm 0.5 mm three times each way in x and y "
        "(49), turn it 2 deg four times each way (9), tilt the brick 2 deg three times each "
        "way in pitch and roll (49); each frame comes through the HTTP camera and is measured "
        "with the servo's code. Writes accuracy.csv, accuracy-summary.csv and accuracy.png.",
    )
    ac.add_argument("--seed", type=int, default=0, help="seed of the world and the renders")
    ac.add_argument(
        "--time-scale",
        type=float,
        default=TIME_SCALE,
        help=f"simulated seconds per wall second (default {TIME_SCALE:g})",
    )
    ac.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help="output folder")
    _camera_argument(ac)


def _camera_argument(sp: argparse.ArgumentParser) -> None:
    sp.add_argument(
        "--camera",
        metavar="camera.yaml",
        help="camera/tool config of the simulated endoscope and its perception (segmenter, "
        "model, knob fit; default: the defaults and the shipped model)",
    )


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Exit 0 when the experiment ran, 2 on bad arguments (a bad ``--camera`` file raises
    ``ConfigError``, which the command line reports with exit 1)."""
    import sys

    from perception.camera import load_camera_config

    camera = load_camera_config(args.camera) if args.camera is not None else None

    if args.experiment == "calibration-sweep":
        from sim.experiments.calibration import (
            KINDS,
            LOOPS,
            Kind,
            Loop,
            SweepConfig,
            main_sweep,
            parse_list,
        )

        try:
            magnitudes = tuple(float(m) for m in args.magnitudes.split(",") if m.strip())
            kinds = cast(tuple[Kind, ...], parse_list(args.kinds, KINDS))
            loops = cast(tuple[Loop, ...], parse_list(args.loops, LOOPS))
            if args.trials < 1 or not magnitudes or any(m < 0 for m in magnitudes):
                raise ValueError("--trials must be >= 1 and magnitudes >= 0")
            if not 0 <= args.z_error <= 5:
                raise ValueError("--z-error must be within 0-5 mm")
        except ValueError as exc:
            print(f"eif-exec experiment calibration-sweep: {exc}", file=sys.stderr)
            return 2
        config = SweepConfig(
            magnitudes, args.trials, kinds, loops, args.seed, args.time_scale, camera, args.brick,
            args.z_error, args.random_looks, args.look,
        )  # fmt: skip
        return main_sweep(config, Path(args.out), out)
    if args.experiment == "calibration-learning":
        from sim.experiments.learning import DEFAULT_PLAN, main_learning

        try:
            magnitudes = tuple(float(m) for m in args.magnitudes.split(",") if m.strip())
            learns = tuple({"on": True, "off": False}[v.strip()] for v in args.learn.split(","))
            if args.seeds < 1 or not magnitudes or any(m < 0 for m in magnitudes):
                raise ValueError("--seeds must be >= 1 and magnitudes >= 0")
        except (ValueError, KeyError) as exc:
            print(f"eif-exec experiment calibration-learning: {exc}", file=sys.stderr)
            return 2
        return main_learning(
            args.plan or DEFAULT_PLAN, magnitudes, args.yaw_deg, args.seeds, learns,
            args.time_scale, Path(args.out), out, camera=camera,
            progress=lambda line: print(line, file=sys.stderr, flush=True),
        )  # fmt: skip
    from sim.experiments.accuracy import main_accuracy

    return main_accuracy(
        Path(args.out), out, seed=args.seed, time_scale=args.time_scale, camera=camera
    )
