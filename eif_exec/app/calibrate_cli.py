"""``eif-exec calibrate --from-job JOB --cell FILE``: a job's learned plate poses written
into the cell config (``eif_exec.cell.calibrate``), so the next job starts calibrated."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import TextIO

from eif_exec.app.run_cli import DEFAULT_DATA, STORE_FILE
from eif_exec.cell.calibrate import PLATES, corrected_poses, write_poses
from eif_exec.core.errors import EifError
from eif_exec.executor.calibration import job_calibration
from eif_exec.store import open_store


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--from-job", required=True, metavar="JOB", help="the job whose peeks to use")
    sp.add_argument("--cell", required=True, metavar="FILE", help="the cell config to correct")
    where = sp.add_mutually_exclusive_group()
    where.add_argument(
        "--data",
        default=DEFAULT_DATA,
        metavar="DIR",
        help=f"eif-exec run's --data (./{DEFAULT_DATA})",
    )
    where.add_argument("--store", metavar="URL", help="the service's store (postgresql://...)")
    sp.add_argument(
        "--plates",
        default=",".join(PLATES),
        help="which plates to correct (default: board,stock; those the job measured)",
    )
    sp.add_argument("--dry-run", action="store_true", help="print the new poses, write nothing")
    sp.add_argument("--json", action="store_true", help="one JSON object")


def calibrate(args: argparse.Namespace, out: TextIO) -> int:
    """Exit 0 written (or --dry-run), 1 when the job measured none of the plates."""
    wanted = [p.strip() for p in args.plates.split(",") if p.strip()]
    unknown = sorted(set(wanted) - set(PLATES))
    if unknown:
        raise EifError(f"--plates: unknown plate {', '.join(unknown)} (board, stock)")
    where = args.store or str(Path(args.data) / STORE_FILE)
    with open_store(where) as store:
        program = store.job_program(args.from_job)
        estimates = job_calibration(store.events(args.from_job, kinds=["calibration"]))
    estimates = {p: e for p, e in estimates.items() if p in wanted}
    if not estimates:
        raise EifError(
            f"job {args.from_job} has no calibration estimate for {', '.join(wanted)}: it ran "
            "no converged peek there (open loop, or learning off)"
        )
    ran_with = {"board": program.board_pose, "stock": program.stock_pose}
    poses = corrected_poses(ran_with, estimates)
    stamp = time.strftime("%Y-%m-%d %H:%M", time.gmtime())
    note = f"calibrated by eif-exec from job {args.from_job} ({stamp} UTC)"
    backup = None
    if not args.dry_run:
        backup = write_poses(Path(args.cell), ran_with, poses, note)
    result = {
        "job_id": args.from_job,
        "cell": args.cell,
        "written": not args.dry_run,
        "backup": str(backup) if backup else None,
        "plates": {
            p: {
                "estimate": estimates[p],
                "was": ran_with[p].model_dump(),
                "now": poses[p].model_dump(),
            }
            for p in poses
        },
    }
    if args.json:
        out.write(json.dumps(result) + "\n")
        return 0
    for p, now_pose in poses.items():
        e, was, now = estimates[p], ran_with[p], now_pose
        out.write(
            f"{p}: x {was.x_mm:g} -> {now.x_mm:g} mm, y {was.y_mm:g} -> {now.y_mm:g} mm, "
            f"yaw {was.yaw_deg:g} -> {now.yaw_deg:g} deg "
            f"(from {e['peeks']} peeks; sd {e['sd_x_mm']:.3f}, {e['sd_y_mm']:.3f} mm, "
            f"{e['sd_yaw_deg']:.3f} deg)\n"
        )
    out.write(
        "dry run: nothing written\n"
        if args.dry_run
        else f"wrote {args.cell} (the old one: {backup})\n"
    )
    return 0
