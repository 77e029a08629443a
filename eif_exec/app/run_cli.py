"""``eif-exec run``: a plan built end to end on a cell, with a progress line and a summary.

``--sim`` starts the simulated cell in-process on ephemeral ports and drives it through the
real drivers; ``--cell FILE`` drives any cell (a real one, or ``eif-exec sim serve``). The
job goes into the store under ``--data`` (default ``./eif-data``), so ``--resume JOB``
continues one that was interrupted; its recording is ``DATA/recordings/JOB.mcap`` unless
``--record`` says otherwise.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any, TextIO

from drivers.errors import DeviceError
from eif_exec.app.source_args import add_source_arguments
from eif_exec.cell.config import CellConfig
from eif_exec.cell.open import LocalCell, open_cell
from eif_exec.compiler import compile_plan
from eif_exec.events import Event, FrameEvent, StepFinished
from eif_exec.executor.calibration import job_calibration
from eif_exec.executor.config import ExecutorConfig, stability_model
from eif_exec.executor.service import recording_path, run_stored_job
from eif_exec.executor.timing import job_timing
from eif_exec.executor.timing_basis import TimingBasis, timing_with_bound
from eif_exec.plan.dump import dump_plan
from eif_exec.plan.expand import ResolvedPlan, resolve
from eif_exec.plan.loader import read_plan_text
from eif_exec.sources import Format, detect_format, load_source
from eif_exec.store.base import JobRecord
from eif_exec.store.sqlite import SqliteStore

DEFAULT_DATA = "eif-data"
STORE_FILE = "eif.sqlite"
SIM_TIME_SCALE = 25.0


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("plan", nargs="?", help="plan file (YAML, lab JSON, BrickGPT text, LDraw)")
    where = sp.add_mutually_exclusive_group(required=True)
    where.add_argument("--sim", action="store_true", help="build in the simulated cell")
    where.add_argument("--cell", metavar="FILE", help="cell config YAML of the cell to drive")
    sp.add_argument("--resume", metavar="JOB", help="resume an interrupted or paused job")
    sp.add_argument(
        "--calibration-error",
        type=float,
        default=0.0,
        metavar="MM",
        help="--sim: calibration error injected into the plates (mm)",
    )
    sp.add_argument(
        "--calibration-z",
        type=float,
        default=0.0,
        metavar="MM",
        help="--sim: the plates this much higher than calibrated (mm; negative: lower)",
    )
    sp.add_argument(
        "--calibration-yaw-deg",
        type=float,
        default=0.0,
        metavar="DEG",
        help="--sim: the plates turned this much about their origins (deg)",
    )
    sp.add_argument("--seed", type=int, default=0, help="--sim: seed of the physics and error")
    sp.add_argument(
        "--support-arm",
        action="store_true",
        help="--sim: the simulated cell has a support arm (a second simulated UR with a "
        "pusher) that holds from below where a press needs it (a cell's own: its config's "
        "support_arm section)",
    )
    sp.add_argument(
        "--stock-empty",
        action="append",
        default=[],
        type=_stock_held,
        metavar="SLOT[:N]",
        help="--sim: the stock slot or station SLOT holds N bricks (default 0) when the job "
        "starts, as if not loaded: its pick pauses the job with 'refill SLOT'; a resume "
        "finds it refilled (repeatable)",
    )
    sp.add_argument(
        "--time-scale",
        type=float,
        default=SIM_TIME_SCALE,
        help=f"--sim: simulated seconds per wall second (default {SIM_TIME_SCALE:g})",
    )
    sp.add_argument(
        "--camera",
        metavar="FILE",
        help="--sim: the simulated camera's config YAML (intrinsics, peek height, tool "
        "calibration; default: the shipped camera); the program is compiled for what it sees",
    )
    sp.add_argument("--open-loop", action="store_true", help="no visual servo (the baseline)")
    sp.add_argument(
        "--no-learn",
        action="store_true",
        help="every servo starts from the calibrated pose (executor.calibration.learn off)",
    )
    sp.add_argument(
        "--data",
        default=DEFAULT_DATA,
        metavar="DIR",
        help=f"store and recordings (default ./{DEFAULT_DATA})",
    )
    sp.add_argument("--record", metavar="FILE", help="recording path (default DATA/recordings)")
    sp.add_argument("--no-record", action="store_true", help="do not record an MCAP file")
    sp.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    add_source_arguments(sp)


class Progress:
    """One line per finished step on a terminal (rewritten in place), else per brick."""

    def __init__(self, out: TextIO, bricks_total: int, steps_total: int) -> None:
        self.out, self.bricks_total, self.steps_total = out, bricks_total, steps_total
        self.t0 = time.monotonic()
        self.done: set[str] = set()
        self.tty = out.isatty()

    def __call__(self, event: Event | FrameEvent) -> None:
        if not isinstance(event, StepFinished):
            return
        if event.step_kind == "place" and event.ok:
            self.done.add(event.brick)
        status = "ok" if event.ok else f"FAILED: {event.error}"
        line = (
            f"[{len(self.done)}/{self.bricks_total} bricks] step {event.index + 1}/"
            f"{self.steps_total} {event.step_id} {status}  {time.monotonic() - self.t0:6.1f} s"
        )
        if self.tty:
            self.out.write("\r\x1b[2K" + line)
        elif event.step_kind == "place" or not event.ok:
            self.out.write(line + "\n")
        self.out.flush()

    def end(self) -> None:
        if self.tty:
            self.out.write("\n")


def _plan(args: argparse.Namespace) -> tuple[ResolvedPlan, str, Format]:
    """The plan, and the source to store with the job: the file as it is, or, when options
    shape it (a lab task's --env, --library, --existing, --ground), the plan they give as
    YAML, so that a resume reads the same plan. Errors cite the file itself."""
    path = args.plan
    text = read_plan_text(path)
    fmt = args.format or detect_format(path, text)
    shaped = args.env or args.library or args.existing or args.ground or args.env_base
    loaded = load_source(
        text, path, fmt, env=args.env, library=args.library, existing=args.existing,
        ground=args.ground, env_base=args.env_base,
    )  # fmt: skip
    rp = resolve(loaded)
    if shaped:
        return rp, dump_plan(loaded.plan), "yaml"
    return rp, text, fmt


def summary(
    store: SqliteStore, record: JobRecord, recording: Path | None, elapsed_s: float
) -> dict[str, Any]:
    """The job's account; its timing beside the bound of the cell that ran it
    (``executor.timing_basis``: at another time scale, no measured/bound ratio)."""
    steps = store.steps(record.id)
    finished = [e for e in store.events(record.id, kinds=["step_finished"])
                if isinstance(e, StepFinished)]  # fmt: skip
    basis = TimingBasis.from_options(record.options)
    timing = (
        timing_with_bound(finished, store.job_program(record.id), basis)
        if basis is not None
        else job_timing(finished)
    )
    defects = store.defects(job_id=record.id, limit=10_000)
    peeks = [s.iterations for s in steps if s.kind == "peek" and s.iterations > 0]
    bricks = max(record.bricks_done, 1)
    return {
        "job_id": record.id,
        "state": record.state,
        "plan": record.plan,
        "bricks_total": record.bricks_total,
        "bricks_placed": record.bricks_done,
        "steps_total": record.steps_total,
        "failures": [{"step": s.step_id, "error": s.error} for s in steps if not s.ok],
        "defects": [
            {"kind": d.kind, "brick": d.brick, "step": d.step_id, "action": d.action}
            for d in reversed(defects)
        ],
        "servo_iterations": sum(s.iterations for s in steps),
        "calibration": job_calibration(store.events(record.id, kinds=["calibration"])),
        "median_servo_iterations_per_peek": statistics.median(peeks) if peeks else None,
        "cycle_time_s_per_brick": round(elapsed_s / bricks, 3),
        "timing": timing,
        "elapsed_s": round(elapsed_s, 3),
        "recording": str(recording) if recording else None,
        "recording_error": record.options.get("recording_error"),
        "error": record.reason
        or (f"recording lost: {record.options['recording_error']}"
            if record.options.get("recording_error") else None),
    }  # fmt: skip


def format_summary(s: dict[str, Any]) -> str:
    lines = [
        f"job {s['job_id']} {s['state']}: {s['bricks_placed']}/{s['bricks_total']} bricks placed "
        f"in {s['elapsed_s']:.1f} s ({s['cycle_time_s_per_brick']:.2f} s per brick)",
        f"servo iterations {s['servo_iterations']}"
        + (
            f", median per peek {s['median_servo_iterations_per_peek']}"
            if s["median_servo_iterations_per_peek"] is not None
            else ""
        ),
    ]
    t = s["timing"]
    if t["by_phase"]:
        lines.append(
            "time by phase "
            + ", ".join(f"{p} {v:.1f}" for p, v in t["by_phase"].items())
            + f" s; perception {100 * (t['perception_share'] or 0):.1f} % of it"
            + (
                f"; bound {t['bound_seconds']:.1f} s, measured/bound {t['ratio']:.2f}"
                if t["ratio"] is not None
                else f"; bound {t['bound_seconds']:.1f} s at the arm's real speed (this run at"
                f" time scale {t['time_scale']:g}: measured/bound at --time-scale 1)"
                if t.get("time_scale") and t["bound_seconds"] is not None
                else ""
            )
        )
    for plate, c in s["calibration"].items():
        lines.append(
            f"{plate} calibration off by dx {c['dx_mm']:+.3f} dy {c['dy_mm']:+.3f} mm "
            f"(sd {c['sd_x_mm']:.3f}, {c['sd_y_mm']:.3f}), yaw {c['yaw_deg']:+.3f} deg "
            f"(sd {c['sd_yaw_deg']:.3f}) from {c['peeks']} peeks"
            + (f", {c['outliers']} left out" if c["outliers"] else "")
            + (f", restarted {c['restarts']}x" if c["restarts"] else "")
        )
    for f in s["failures"]:
        lines.append(f"failed {f['step']}: {f['error']}")
    for d in s["defects"]:
        lines.append(f"defect {d['kind']} on {d['brick']} at {d['step']} ({d['action']})")
    if s["error"] and s["state"] != "completed":
        lines.append(f"stopped: {s['error']}")
    if s["recording_error"]:
        lines.append(f"RECORDING LOST: {s['recording_error']} (the store has the whole job)")
    elif s["recording"]:
        lines.append(f"recording {s['recording']}")
    if s["state"] in ("paused", "interrupted"):
        lines.append(f"resume with: eif-exec run --resume {s['job_id']} ...")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace, out: TextIO) -> int:
    """Exit 0 when the job completed, 3 when it stopped resumable (paused, or interrupted
    by a lost device or store), 4 when it completed but its recording was lost, 1 when it
    failed or was cancelled."""
    if (args.plan is None) == (args.resume is None):
        print("eif-exec run: give a PLAN or --resume JOB", file=sys.stderr)
        return 2
    if args.camera is not None and not args.sim:
        print(
            "eif-exec run: --camera is for --sim (a cell's camera is its config's perception "
            "section)",
            file=sys.stderr,
        )
        return 2
    data = Path(args.data)
    data.mkdir(parents=True, exist_ok=True)
    with ExitStack() as stack:
        store = stack.enter_context(SqliteStore(data / STORE_FILE))
        if args.resume:
            job_id = args.resume
            record = store.get_job(job_id)
            if record.state == "running":  # left so by a process that died mid-job
                store.set_state(job_id, "interrupted", "the process running it stopped")
                record = store.get_job(job_id)
            source = store.job_source(job_id)
            if args.sim:  # the simulated cell as the job ran in it
                args.calibration_error = float(
                    record.options.get("calibration_error_mm", args.calibration_error)
                )
                args.calibration_z = float(
                    record.options.get("calibration_z_mm", args.calibration_z)
                )
                args.calibration_yaw_deg = float(
                    record.options.get("calibration_yaw_deg", args.calibration_yaw_deg)
                )
                args.seed = int(record.options.get("seed", args.seed))
                args.support_arm = bool(record.options.get("support_arm", args.support_arm))
                args.camera = args.camera or record.options.get("camera")
            rp = resolve(load_source(source.text, record.plan or "plan", source.format))
        else:
            rp, text, fmt = _plan(args)
        try:
            opened = stack.enter_context(open_cell(_cell_source(args, rp, store)))
        except DeviceError as exc:
            if not args.resume:
                raise  # no job was stored: nothing to resume, run it again
            return _lost_before_start(store, job_id, exc)
        cell_config = opened.config
        if args.resume:
            # UR's recovery first (a protective stop unlocked once 5 s have passed, power
            # on, brakes; nothing moves): the resume is the operator's word that its cause
            # was seen to; the job's own checks then run before its first move
            try:
                for done in opened.cell.recover():
                    print(f"eif-exec run: {done}", file=sys.stderr)
            except DeviceError as exc:
                return _lost_before_start(store, job_id, exc)
        if not args.resume:
            view = cell_config.perception.peek_view()
            # a press that needs a hold gets one from the cell's support arm, or (none) is
            # rejected before motion (eif-exec stability), as is a step after which the
            # structure falls
            program = compile_plan(
                rp, cell_config.board.pose, cell_config.stock.pose, view,
                support_arm=cell_config.support_arm is not None,
                stability=stability_model(cell_config.executor.motion),
            )  # fmt: skip
            options = {
                "calibration_error_mm": args.calibration_error,
                "calibration_z_mm": args.calibration_z,
                "calibration_yaw_deg": args.calibration_yaw_deg,
                "seed": args.seed,
                "support_arm": cell_config.support_arm is not None,
                "closed_loop": not args.open_loop,
                "sim": args.sim,
                "camera": args.camera,
            }
            record = store.create_job(
                program=program,
                source_text=text,
                source_format=fmt,
                options=options,
                cell=cell_config.name,
                plan_name=rp.name,
            )
            job_id = record.id
        recording = (
            None
            if args.no_record
            else (Path(args.record) if args.record else recording_path(data / "recordings", job_id))
        )
        progress = Progress(sys.stderr, record.bricks_total, record.steps_total)
        t0 = time.monotonic()
        try:
            record = run_stored_job(
                store,
                job_id,
                opened.cell,
                recording=recording,
                config=_executor(cell_config, args.open_loop, not args.no_learn),
                listeners=(progress,),
                metadata={"cell": cell_config.name, "options": {"sim": args.sim}},
            )
        except DeviceError as exc:  # before the first step: the job is where it was
            progress.end()
            return _lost_before_start(store, job_id, exc)
        progress.end()
        s = summary(store, record, recording, time.monotonic() - t0)
        if args.sim:
            s["joints_broken"] = _joints_broken(opened.local)
        out.write(json.dumps(s) + "\n" if args.json else format_summary(s))
        if args.sim and not args.json:
            out.write(f"joints broken in the simulator: {len(s['joints_broken'])}\n")
    if record.state == "completed" and record.options.get("recording_error"):
        return 4
    return {"completed": 0, "paused": 3, "interrupted": 3}.get(record.state, 1)


def _joints_broken(local: LocalCell | None) -> list[str]:
    """The simulated cell's bricks whose joint a press broke (``sim.contact``), in order."""
    world = getattr(local, "world", None)
    events = getattr(world, "events", [])
    return [e.brick for e in events if e.kind == "joint_broken"]


def _stock_held(text: str) -> tuple[str, int]:
    """``SLOT`` or ``SLOT:N`` (``--stock-empty``)."""
    slot, _, count = text.partition(":")
    try:
        held = int(count) if count else 0
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected SLOT or SLOT:N") from None
    if not slot or held < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected SLOT or SLOT:N, N >= 0")
    return slot, held


def _lost_before_start(store: SqliteStore, job_id: str, exc: DeviceError) -> int:
    """A device failed before the job's first step (opening the cell, or the tool's LED):
    the job is still queued or interrupted, so say so and how to go on; exit 3."""
    state = store.get_job(job_id).state
    print(f"job {job_id} {state}: {exc}", file=sys.stderr)
    print(f"resume with: eif-exec run --resume {job_id} ...", file=sys.stderr)
    return 3


def _executor(cell: CellConfig, open_loop: bool, learn: bool = True) -> ExecutorConfig:
    """The cell config's executor section, open loop or without learning if asked."""
    config = cell.executor
    if not learn:
        calibration = config.calibration.model_copy(update={"learn": False})
        config = config.model_copy(update={"calibration": calibration})
    return config.model_copy(update={"closed_loop": False}) if open_loop else config


def _cell_source(args: argparse.Namespace, rp: ResolvedPlan, store: SqliteStore) -> str | LocalCell:
    """The cell file of ``--cell``, or for ``--sim`` a simulated cell staged for ``rp`` (a
    resumed job's world moved on to its finished steps)."""
    if not args.sim:
        return str(args.cell)
    from perception.camera import CameraConfig, load_camera_config
    from sim.cell import SimCell
    from sim.config import SimConfig, SimSupportArm
    from sim.populate import apply_progress, world_from_plan

    world = world_from_plan(
        rp,
        calibration_error_mm=args.calibration_error,
        calibration_z_mm=args.calibration_z,
        calibration_yaw_deg=args.calibration_yaw_deg,
        seed=args.seed,
        stock_held=None if args.resume else dict(args.stock_empty),  # a resume: refilled
    )
    if args.resume:
        done = {s.step_id for s in store.steps(args.resume) if s.ok}
        apply_progress(world, rp, done)
    camera = CameraConfig() if args.camera is None else load_camera_config(args.camera)
    support = SimSupportArm(enabled=args.support_arm)
    config = SimConfig(time_scale=args.time_scale, seed=args.seed, camera=camera,
                       support_arm=support)  # fmt: skip
    return SimCell(config, world)
