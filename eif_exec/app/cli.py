"""The ``eif-exec`` command line."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, TextIO

from eif_exec import __version__
from eif_exec.app.source_args import add_source_arguments
from eif_exec.compiler import compile_plan
from eif_exec.core.errors import EifError, PlanError
from eif_exec.core.view import PeekView
from eif_exec.importers.lab import dump_lab, export_lab
from eif_exec.plan.dump import dump_plan
from eif_exec.plan.expand import ResolvedPlan, resolve
from eif_exec.plan.loader import LoadedPlan, read_plan_text
from eif_exec.plan.model import Plan
from eif_exec.program import Program, program_json
from eif_exec.sources import load_source

if TYPE_CHECKING:  # the estimate's imports load with the commands that use them
    from eif_exec.executor.config import MotionConfig
    from eif_exec.executor.estimate import Estimate


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="eif-exec",
        description="Assembly executive for robotic LEGO assembly with an Eye-in-Finger tool.",
    )
    p.add_argument("--version", action="version", version=f"eif-exec {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    source_args = add_source_arguments

    v = sub.add_parser(
        "validate",
        help="check plans without running them",
        description="Check plans (any format) up to a compiled program. Prints one "
        "FILE:LINE:COL: message line per problem; exit 1 if any plan has one.",
    )
    v.add_argument("plans", nargs="+", metavar="PLAN")
    _cell_argument(v)
    _camera_argument(v)
    _support_argument(v)
    source_args(v)

    c = sub.add_parser(
        "compile",
        help="compile a plan into its program of steps",
        description="Compile a plan into peek/pick/place/inspect steps and print them as a "
        "table, or as JSON with --json.",
    )
    c.add_argument("plan", metavar="PLAN")
    c.add_argument("--json", action="store_true", help="print the program as JSON")
    c.add_argument(
        "--estimate",
        action="store_true",
        help="print the program's time under the default motion limits (or --cell's) instead: "
        "the executor's moves and the motion-limited bound, by step kind (with --json: one "
        "JSON object, every step)",
    )
    _cell_argument(c)
    _camera_argument(c)
    _support_argument(c)
    source_args(c)

    st = sub.add_parser(
        "stability",
        help="the load on the studs at every step of a plan, pressed",
        description="Analyse every intermediate structure of a plan in build order under "
        "gravity and the press (docs/stability.md): per brick, whether the structure stands "
        "(stable), whether its press needs a hold below (needs_support) and the highest stud "
        "load as a share of its capacity (max_load). Also for a plan the checks reject: a "
        "brick that cannot be placed says why. --json: one JSON object per brick a line. "
        "Exit 1 if a step is unstable or needs support, or a brick cannot be placed.",
    )
    st.add_argument("plan", metavar="PLAN")
    st.add_argument("--json", action="store_true", help="one JSON object per brick a line")
    st.add_argument(
        "--press-force", type=float, metavar="N", help="the press on a knob pair (default 15 N)"
    )
    st.add_argument(
        "--stud-capacity",
        type=float,
        metavar="N",
        help="one stud's clutch capacity (default: the calibrated 6.5 N)",
    )
    st.add_argument(
        "--stablelego",
        action="store_true",
        help="StableLego's contact model instead: push and clutch at its 3 or 4 points a "
        "stud, each clutch at most 0.98 N (its 100 g; docs/stability.md)",
    )
    source_args(st)

    i = sub.add_parser(
        "import",
        help="convert a lab task, BrickGPT text or LDraw model into a YAML plan",
        description="Convert a foreign model into a YAML plan, checked before it is written.",
    )
    i.add_argument("source", metavar="SRC")
    i.add_argument("-o", "--output", metavar="OUT.yaml", help="write here (default: stdout)")
    i.add_argument(
        "--no-check", action="store_true", help="write the plan even if it cannot be compiled"
    )
    source_args(i)

    e = sub.add_parser(
        "export",
        help="write a plan as a lab task JSON or an LDraw model",
        description="Write a plan's bricks as the lab's task JSON (round-trips lab imports) "
        "or as an LDraw model (.ldr, or .mpd by the output's extension) with a build step "
        "per brick, for LeoCAD or BrickLink Studio.",
    )
    e.add_argument("plan", metavar="PLAN")
    e.add_argument(
        "--format",
        dest="to",
        choices=EXPORT_FORMATS,
        help="output format (default: from -o's extension, .json lab, .ldr/.mpd ldraw; else lab)",
    )
    e.add_argument(
        "-o", "--output", metavar="OUT", help="OUT.json, OUT.ldr or OUT.mpd (default: stdout)"
    )

    pc = sub.add_parser(
        "perceive",
        help="measure knob pairs and tilt in EiF camera frames",
        description="Segment the knobs, fit them (the paper's Algorithm 1), pose the knob "
        "pair nearest the tool centre and read the tilt from the LED reflection. One JSON "
        "object per image (accepted: whether its confidence meets the camera config's "
        "threshold, as the servo's); exit 1 if any image is unreadable or shows no knob pair.",
    )
    pc.add_argument("images", nargs="+", metavar="IMAGE")
    pc.add_argument("--config", help="camera/tool YAML config (default: built-in defaults)")
    pc.add_argument("--backend", choices=["onnx", "yolo", "classical"], help="segmenter")
    pc.add_argument("--model", help="ONNX model file for the onnx or yolo backend")
    pc.add_argument("--json", action="store_true", help="one compact JSON object per line")
    pc.add_argument("--annotate", metavar="DIR", help="write annotated frames (PNG) here")

    ad = sub.add_parser(
        "adapt",
        help="fine-tune the knob model to a cell's own camera look (needs the train extra)",
        description="Few labels: fine-tune the shipped knob model on 1-10 labelled source "
        "frames of the cell's camera (--frames/--labels: YOLO polygons or pose keypoints, "
        "detected from the files), calibrate its confidence threshold on them, and report "
        "before and after on the labelled frames it did not train on (printed, and "
        "MODEL.report.json + MODEL.report.png beside --out). The model's threshold and "
        "origin go in its ONNX metadata; use it with perceive --model or a camera config's "
        "segmentation.model. The robot's own labels: --from-jogs with --cell or --sim. No "
        "labels: --frames DIR_OR_VIDEO alone, labelled by the readings that pass geometry "
        "and agreement checks. Needs torch: make train-env.",
    )
    from eif_exec.app.adapt_cli import add_arguments as adapt_arguments

    adapt_arguments(ad)

    ev = sub.add_parser(
        "eval",
        help="measure the accuracy of perception",
        description="Accuracy figures: see 'eif-exec eval perception --help'.",
    )
    ev_sub = ev.add_subparsers(dest="target", required=True)
    ep = ev_sub.add_parser(
        "perception",
        help="perception accuracy on labelled frames or on the rendered sweep",
        description="With --labelled DIR (images/ + labels/, YOLO polygons): mean matched mask "
        "IoU, frames with a knob pair and the median pair-midpoint error against the labelled "
        "masks (frames resized to the config's size; default: the legoscope-studs frames at "
        "640x542). With --sweep: the paper's measurement-accuracy protocol on rendered frames, "
        "with the configured segmenter and with the ground-truth oracle: std, mean and max "
        "error per axis (x, y mm; yaw, pitch, roll deg) and the frames that failed.",
    )
    what = ep.add_mutually_exclusive_group(required=True)
    what.add_argument("--labelled", metavar="DIR", help="a labelled folder (images/ + labels/)")
    what.add_argument("--sweep", action="store_true", help="the rendered sweep")
    ep.add_argument("--config", help="camera/tool YAML config (default: built-in defaults)")
    ep.add_argument("--backend", choices=["onnx", "yolo", "classical"], help="segmenter")
    ep.add_argument("--model", help="ONNX model file for the onnx or yolo backend")
    ep.add_argument("--json", action="store_true", help="one JSON object instead of a table")
    ep.add_argument("--seed", type=int, default=0, help="first render seed of the sweep")

    rn = sub.add_parser(
        "run",
        help="build a plan on a cell (or the simulated one) end to end",
        description="Run a plan on a cell through the real drivers: --sim starts the simulated "
        "cell in-process (ephemeral ports, a time scale so a build takes seconds); --cell FILE "
        "drives any cell. The job is stored under --data (resume an interrupted or paused one "
        "with --resume JOB) and recorded as MCAP. A progress line, then a summary (--json: "
        "one JSON object on the last line). Exit 0 completed, 3 paused, 1 failed.",
    )
    from eif_exec.app.run_cli import add_arguments as run_arguments

    run_arguments(rn)

    sim = sub.add_parser(
        "sim",
        help="the simulated cell",
        description="The simulated cell: see 'eif-exec sim serve --help'.",
    )
    sim_sub = sim.add_subparsers(dest="sim_command", required=True)
    ss = sim_sub.add_parser(
        "serve",
        help="serve the simulated cell's UR, Modbus and HTTP camera peers",
        description="Run the simulated cell (UR dashboard/primary/secondary/RTDE, the tool's "
        "Modbus TCP server, the HTTP camera) around one world until SIGINT or SIGTERM. Prints the "
        "bound ports as one JSON object on the first line and writes a cell config that "
        "drives it (eif-exec run PLAN --cell FILE).",
    )
    from sim.serve import add_arguments

    add_arguments(ss)
    sp = sim_sub.add_parser(
        "pendant",
        help="act on a running simulated cell's controller as an operator at its pendant",
        description="Put the controller of a running 'eif-exec sim serve' in a state a real "
        "UR controller can be in: local or remote control, a protective, safeguard or "
        "emergency stop, power off, a service disabled under Settings > Security > Services, "
        "the speed slider. Prints the controller's state after the action (JSON).",
    )
    from sim.ur.pendant import add_arguments as pendant_arguments

    pendant_arguments(sp)

    ex = sub.add_parser(
        "experiment",
        help="the paper's experiments through the drivers on the simulated cell",
        description="The paper's experiments on the simulated cell through the real drivers: "
        "see 'eif-exec experiment calibration-sweep --help' and 'eif-exec experiment "
        "accuracy --help'. Each prints a table and the paths of its CSV and PNG files.",
    )
    from sim.experiments import add_arguments as experiment_arguments

    experiment_arguments(ex)

    sv = sub.add_parser(
        "serve",
        help="serve the HTTP API and the dashboard",
        description="Run the HTTP service: submit plans, follow and control jobs, audit "
        "defects, watch the cell (see docs/api.md). --sim drives the simulated cell, --cell "
        "FILE a real one: the cell (and with --sim its simulated devices) runs in a worker "
        "process the service starts and stops (eif-exec worker), or in this process with "
        "--one-process. Binds 127.0.0.1 unless API keys are set (EIF_API_KEYS).",
    )
    from api.cli import add_arguments as serve_arguments

    serve_arguments(sv)

    wk = sub.add_parser(
        "worker",
        help="run one cell's jobs from a shared store (a fleet worker)",
        description="The executor and perception of one cell, taking the jobs queued for it "
        "(POST /api/v1/jobs?cell=NAME) or for any cell from a store several workers and API "
        "processes share (--store postgresql://...), each exactly once; resumes what an "
        "earlier worker of the cell left unfinished. Until SIGINT or SIGTERM. The API runs "
        "apart: eif-exec serve --store URL.",
    )
    from eif_exec.app.worker_cli import add_arguments as worker_arguments

    worker_arguments(wk)

    cb = sub.add_parser(
        "calibrate",
        help="write the plate poses a job's peeks measured into a cell config",
        description="Correct the board and stock poses of a cell config by what a job's "
        "peeks measured (its calibration estimate: eif-exec run --json, GET "
        "/api/v1/jobs/JOB/calibration). Only the plates' entries change; the old lines stay "
        "in a comment and the old file in FILE.bak.",
    )
    from eif_exec.app.calibrate_cli import add_arguments as calibrate_arguments

    calibrate_arguments(cb)

    sub.add_parser(
        "schema",
        help="print the JSON Schema of the plan language",
        description="Print the JSON Schema of the YAML plan format, for editors.",
    )
    return p


EXPORT_FORMATS = ("lab", "ldraw")
_EXPORT_BY_SUFFIX = {".json": "lab", ".ldr": "ldraw", ".mpd": "ldraw"}


def _export(args: argparse.Namespace) -> str:
    """The plan ``args.plan`` as ``--format``, or the format ``-o``'s extension names."""
    suffix = os.path.splitext(args.output or "")[1].lower()
    to = args.to or _EXPORT_BY_SUFFIX.get(suffix, "lab")
    rp = _resolved(args, args.plan)
    if to == "ldraw":
        from eif_exec.importers.ldraw_export import export_ldraw

        name = os.path.basename(args.output) if args.output else None
        return export_ldraw(rp, name, mpd=suffix == ".mpd")
    return dump_lab(export_lab(rp))


def _emit(text: str, output: str | None, out: TextIO) -> None:
    """Write to stdout, or to ``output`` atomically (never a half-written file)."""
    if output is None:
        out.write(text)
        return
    tmp = f"{output}.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(tmp, output)


def format_program(program: Program) -> str:
    """The program as a table a person can read."""
    lines = [
        f"plan {program.plan}: {program.mode}, {program.bricks} bricks, {len(program.steps)} "
        f"steps, order {program.order}, est. travel {program.travel_mm / 1000:.2f} m",
        f"board {program.board_studs[0]}x{program.board_studs[1]} studs",
        "",
    ]
    header = ("#", "step", "kind", "type", "at", "rot", "target mm (plate)", "robot mm", "yaw", "")
    rows: list[tuple[str, ...]] = [header]
    for s in program.steps:
        t = s.target
        note = ""
        if s.slot:
            note = f"slot {s.slot}"
        if s.apply_offset:
            note = f"+offset {s.apply_offset}"
        if s.kind == "inspect":
            note = s.inspect or ""
            if s.reflection is not None:
                note += f", reflection {s.reflection.x_mm:g},{s.reflection.y_mm:g}"
        if s.relation is not None and s.relation != "pair":
            note = f"{note}, {s.relation}" if note else s.relation
        if s.knobs == 1:
            note = f"{note}, 1 knob" if note else "1 knob"
        if s.spacing > 1:
            note = f"{note}, {s.spacing} studs apart"
        if s.hold is not None:
            h = s.hold
            note = f"{note}, held under {h.x_mm:g},{h.y_mm:g},{h.z_mm:g}"
        rows.append(
            (
                str(s.index),
                s.id,
                s.kind,
                s.brick_type,
                "[{}, {}, {}]".format(*s.at),
                str(s.rot),
                f"{t.frame} {t.x_mm:7.2f} {t.y_mm:7.2f} {t.z_mm:6.2f}",
                f"{t.robot.x_mm:8.2f} {t.robot.y_mm:8.2f} {t.robot.z_mm:7.2f}",
                f"{t.robot.yaw_deg:6.1f}",
                note,
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    for r in rows:
        lines.append("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    return "\n".join(lines) + "\n"


def _stability(args: argparse.Namespace, out: TextIO) -> int:
    from dataclasses import replace

    from eif_exec.plan.stability import (
        POINT_CAPACITY_N,
        StabilityModel,
        analyse_plan,
        format_stability,
    )

    model = StabilityModel()
    try:
        if args.press_force is not None:
            model = replace(model, press_force_n=args.press_force)
        if args.stud_capacity is not None:
            model = replace(model, stud_capacity_n=args.stud_capacity)
        if args.stablelego:
            model = replace(model, point_capacity_n=POINT_CAPACITY_N)
    except ValueError as exc:
        print(f"eif-exec stability: {exc}", file=sys.stderr)
        return 2
    rows = analyse_plan(_resolved(args, args.plan), model)
    if args.json:
        for r in rows:
            out.write(json.dumps(r.as_row()) + "\n")
    else:
        out.write(format_stability(rows, model))
    bad = any(r.error is not None or not r.stable or r.needs_support for r in rows)
    return 1 if bad else 0


def _loaded(args: argparse.Namespace, path: str) -> LoadedPlan:
    text = read_plan_text(path)
    return load_source(
        text,
        path,
        getattr(args, "format", None),
        env=getattr(args, "env", None),
        library=getattr(args, "library", None),
        existing=getattr(args, "existing", ()),
        ground=getattr(args, "ground", False),
        env_base=getattr(args, "env_base", False),
    )


def _camera_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--camera",
        metavar="FILE",
        help="compile for this camera config YAML (what a peek sees decides which knobs it "
        "measures, e.g. a spanning pair; default: the shipped camera)",
    )


def _support_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--support-arm",
        action="store_true",
        help="for a cell with a support arm (a --cell config with a support_arm section "
        "has one): a press that needs a hold below gets one (its place step's hold: where "
        "the pusher holds) instead of rejecting the plan; eif-exec run --sim --support-arm "
        "builds it",
    )


def _view(args: argparse.Namespace) -> PeekView | None:
    """What the ``--camera`` config's camera sees at a peek (None: the shipped camera)."""
    if args.camera is None:
        return None
    from perception.camera import load_camera_config

    return load_camera_config(args.camera).peek_view()


def _cell_argument(sp: argparse.ArgumentParser) -> None:
    sp.add_argument(
        "--cell",
        metavar="FILE",
        help="a cell config: compile against its plates and camera, time and check reach with "
        "its motion limits (default: the plan's own poses and the default limits)",
    )


def _compile(args: argparse.Namespace, path: str) -> Program:
    rp = _resolved(args, path)
    if getattr(args, "cell", None) is None:
        return compile_plan(rp, view=_view(args), support_arm=args.support_arm)
    from eif_exec.cell.config import load_cell_config

    cell = load_cell_config(args.cell)
    view = _view(args) or cell.perception.peek_view()
    held = args.support_arm or cell.support_arm is not None
    return compile_plan(rp, cell.board.pose, cell.stock.pose, view, support_arm=held)


def _motion(args: argparse.Namespace) -> tuple[MotionConfig, float]:
    """The motion limits and the peek height the estimate and the reach check use."""
    from eif_exec.executor.config import MotionConfig

    if getattr(args, "cell", None) is not None:
        from eif_exec.cell.config import load_cell_config

        cell = load_cell_config(args.cell)
        return cell.executor.motion, cell.perception.peek_height_mm
    if args.camera is not None:
        from perception.camera import load_camera_config

        return MotionConfig(), load_camera_config(args.camera).peek_height_mm
    from perception.camera import CameraConfig

    return MotionConfig(), CameraConfig().peek_height_mm


def format_estimate(timed: Estimate) -> str:
    """The estimate as a table a person reads: by step kind, then the total."""
    from eif_exec.executor.estimate import by_kind as _by_kind

    lines = [f"{'kind':8} {'seconds':>9} {'bound':>9}"]
    for kind, k in _by_kind(timed.per_step).items():
        lines.append(f"{kind:8} {k['seconds']:9.2f} {k['bound_seconds']:9.2f}")
    lines.append(f"{'total':8} {timed.seconds:9.2f} {timed.bound_seconds:9.2f}")
    per = max(timed.bricks, 1)
    lines.append(
        f"{timed.bricks} bricks: {timed.seconds / per:.2f} s a brick, bound "
        f"{timed.bound_per_brick_s:.2f} s (motion only: no frames, perception or round trips)"
    )
    return "\n".join(lines) + "\n"


def _resolved(args: argparse.Namespace, path: str) -> ResolvedPlan:
    return resolve(_loaded(args, path))


def main(argv: Sequence[str] | None = None, out: TextIO | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 1 plan errors, 2 usage)."""
    out = out or sys.stdout
    args = _parser().parse_args(argv)
    try:
        return _run(args, out)
    except EifError as exc:
        print(str(exc), file=sys.stderr)
        return 1
    except BrokenPipeError:
        return 0


def _run(args: argparse.Namespace, out: TextIO) -> int:
    if args.command == "schema":
        out.write(json.dumps(Plan.model_json_schema(), indent=2) + "\n")
        return 0
    if args.command == "validate":
        from eif_exec.executor.estimate import estimate, reach

        status = 0
        for path in args.plans:
            try:
                program = _compile(args, path)
            except PlanError as exc:
                print(str(exc), file=sys.stderr)
                status = 1
                continue
            motion, peek = _motion(args)
            problems = reach(program, motion, peek)
            for problem in problems:
                print(f"{path}: {problem.message}", file=sys.stderr)
            if problems:
                status = 1
                continue
            timed = estimate(program, motion, peek)
            out.write(
                f"{path}: ok, {program.bricks} bricks, {len(program.steps)} steps, est. "
                f"{timed.seconds:.1f} s (bound {timed.bound_seconds:.1f} s, "
                f"{timed.bound_per_brick_s:.2f} s a brick)\n"
            )
        return status
    if args.command == "compile":
        program = _compile(args, args.plan)
        if args.estimate:
            from eif_exec.executor.estimate import estimate

            motion, peek = _motion(args)
            timed = estimate(program, motion, peek)
            if args.json:
                out.write(json.dumps(timed.to_json()) + "\n")
            else:
                out.write(format_estimate(timed))
            return 0
        if args.json:
            out.write(program_json(program, indent=2) + "\n")
        else:
            out.write(format_program(program))
        return 0
    if args.command == "stability":
        return _stability(args, out)
    if args.command == "import":
        loaded = _loaded(args, args.source)
        if not args.no_check:
            compile_plan(resolve(loaded))
        _emit(dump_plan(loaded.plan), args.output, out)
        return 0
    if args.command == "export":
        _emit(_export(args), args.output, out)
        return 0
    if args.command == "eval":
        from eif_exec.app.perceive_cli import evaluate

        return evaluate(args, out)
    if args.command == "perceive":
        from eif_exec.app.perceive_cli import perceive

        return perceive(args, out)
    if args.command == "adapt":
        from eif_exec.app.adapt_cli import adapt

        return adapt(args, out)
    if args.command == "run":
        from eif_exec.app.run_cli import run

        return run(args, out)
    if args.command == "experiment":
        from sim.experiments import run as run_experiment

        return run_experiment(args, out)
    if args.command == "serve":
        from api.cli import serve

        return serve(args, out)
    if args.command == "worker":
        from eif_exec.app.worker_cli import run_worker

        return run_worker(args, out)
    if args.command == "calibrate":
        from eif_exec.app.calibrate_cli import calibrate

        return calibrate(args, out)
    if args.command == "sim" and args.sim_command == "pendant":
        from sim.ur.pendant import run as pendant

        return pendant(args, out)
    if args.command == "sim":
        from sim.serve import serve

        return serve(args, out)
    raise AssertionError(args.command)  # argparse allows no other command
