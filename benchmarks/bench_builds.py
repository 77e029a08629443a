"""Every example plan and every lab task built in the simulated cell with calibration error.

Runs ``eif-exec run SOURCE --sim --calibration-error MM --json`` for each plan in ``plans/``
and each task in ``../shared/datasets/lab-tasks/assembly_tasks`` (with the options of
``LAB_OPTIONS``: bridge_top stands on the pillars its env file places, ``--env-base``, as the
lab's planner analyses it; stairs_top, whose env holds no base, starts on the plate with
``--ground``),
and prints one row per source: the job's state, bricks placed, defects, failures and wall
time. A source the compiler rejects is listed as rejected with the bricks it names and its
first reason (rejected before any motion: handled).

    .venv/bin/python benchmarks/bench_builds.py [--calibration-error 1.5] [--seed 0]

``--support-arm``: the simulated cell has a support arm (``run --sim --support-arm``);
``--only NAME``: just these sources (repeatable). A build's row counts the joints the
simulator broke (``joints_broken`` of ``run --sim``).

    .venv/bin/python benchmarks/bench_builds.py --support-arm --result builds_support \
        --only bridge.json --only bridge_top.json --only stairs.json \
        --only stairs_rotated.json --only stairs_top.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import write_result

REPO = Path(__file__).resolve().parents[1]
LAB = REPO.parent / "shared" / "datasets" / "lab-tasks" / "assembly_tasks"
LAB_OPTIONS = {
    # the top of a bridge and of a staircase: their lowest layer is 7 or 8, over a base the
    # task does not hold (bridge.json already holds its top, so --existing overlaps it);
    # bridge_top's env file places the 2x4 pillars it stands on (b2_1..b2_14)
    "bridge_top.json": ["--env-base"],
    "stairs_top.json": ["--ground"],
}


def sources() -> list[str]:
    out = [str(p) for p in sorted((REPO / "plans").glob("*.yaml"))]
    if LAB.is_dir():
        out += [str(p) for p in sorted(LAB.glob("*.json"))]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--calibration-error", type=float, default=1.5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-scale", type=float, default=50.0)
    p.add_argument("--result", default="builds", help="the result's name (docs/results/NAME.json)")
    p.add_argument("--support-arm", action="store_true", help="a simulated support arm holds")
    p.add_argument("--only", action="append", default=[], metavar="NAME", help="just NAME")
    args = p.parse_args()
    rows: list[tuple[str, ...]] = []
    for source in sources():
        name = Path(source).name
        if args.only and name not in args.only:
            continue
        with tempfile.TemporaryDirectory() as data:
            cmd = [
                sys.executable, "-m", "eif_exec", "run", source, "--sim", "--json",
                "--no-record", "--data", data, "--calibration-error",
                str(args.calibration_error), "--seed", str(args.seed),
                "--time-scale", str(args.time_scale), *LAB_OPTIONS.get(name, []),
                *(["--support-arm"] if args.support_arm else []),
            ]  # fmt: skip
            t0 = time.perf_counter()
            r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, check=False)
            wall = time.perf_counter() - t0
        lines = r.stdout.strip().splitlines()
        if r.returncode in (0, 1, 3) and lines and lines[-1].startswith("{"):
            s = json.loads(lines[-1])
            placed = f"{s['bricks_placed']}/{s['bricks_total']}"
            row = (name, s["state"], placed, str(len(s["defects"])), str(len(s["failures"])))
            broken = str(len(s.get("joints_broken", [])))
            rows.append((*row, broken, f"{wall:.1f} s"))
        else:
            issues = r.stderr.strip().splitlines() or ["?"]
            reason = issues[0].split(": ", 1)[-1][:70]
            rows.append((name, "rejected", "-", f"{len(issues)} bricks", "-", "-", reason))
        print(*rows[-1], sep="  ", flush=True)
    print()
    print(f"{len(rows)} sources at {args.calibration_error} mm: "
          f"{sum(r[1] == 'completed' for r in rows)} completed, "
          f"{sum(r[1] == 'rejected' for r in rows)} rejected before motion, "
          f"{sum(r[1] not in ('completed', 'rejected') for r in rows)} other")  # fmt: skip
    columns = ("source", "state", "placed", "defects", "failures", "joints broken",
               "wall or reason")  # fmt: skip
    write_result(
        args.result,
        {
            "sources": len(rows),
            "completed": sum(r[1] == "completed" for r in rows),
            "rejected before motion": sum(r[1] == "rejected" for r in rows),
            "other": sum(r[1] not in ("completed", "rejected") for r in rows),
            "joints broken": sum(int(r[5]) for r in rows if r[5] != "-"),
            "support arm": args.support_arm,
            "builds": [dict(zip(columns, r, strict=True)) for r in rows],
        },
        targets={"other": "0: every source completes or is rejected before motion"},
    )


if __name__ == "__main__":
    main()
