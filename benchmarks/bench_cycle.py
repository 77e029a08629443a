"""Cycle time at the arm's real speed (issue 31): each plan built in the simulated cell at
time scale 1 (``eif-exec run --sim --time-scale 1``) at a calibration error, timed by phase
(``executor.timing``) beside the program's motion-limited bound (``executor.estimate``).

Writes ``docs/results/cycle.json``: per plan the seconds a brick, the bricks placed, the
defects, the bound a brick, measured over bound, and the share of perception (and of
waiting for frames) on the steps' path; rendered in docs/performance.md ("Cycle time").

    .venv/bin/python benchmarks/bench_cycle.py [--plans tower house] [--calibration-error 1.5]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from results import REPO, write_result

PHASES = ("travel", "approach", "lift", "press", "twist", "inspect", "frames", "perception",
          "controller", "other")  # fmt: skip


def run_plan(plan: str, error_mm: float, seed: int, time_scale: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as data:
        cmd = [
            str(REPO / ".venv" / "bin" / "eif-exec"), "run", str(REPO / "plans" / f"{plan}.yaml"),
            "--sim", "--time-scale", str(time_scale), "--calibration-error", str(error_mm),
            "--seed", str(seed), "--data", data, "--no-record", "--json",
        ]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        lines = done.stdout.strip().splitlines()
        if not lines:
            raise SystemExit(f"{plan}: no summary (exit {done.returncode}): {done.stderr[-2000:]}")
        return dict(json.loads(lines[-1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plans", nargs="+", default=["tower", "house"])
    ap.add_argument("--calibration-error", type=float, default=1.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--time-scale", type=float, default=1.0)
    args = ap.parse_args()
    rows, figures = [], {}
    for plan in args.plans:
        s = run_plan(plan, args.calibration_error, args.seed, args.time_scale)
        t = s["timing"]
        placed = max(s["bricks_placed"], 1)
        phases = {p: round(t["by_phase"].get(p, 0.0) / placed, 3) for p in PHASES}
        frames_share = t["by_phase"].get("frames", 0.0) / t["elapsed_s"]
        row = {
            "plan": plan,
            "bricks placed": f"{s['bricks_placed']}/{s['bricks_total']}",
            "s a brick": s["cycle_time_s_per_brick"],
            "steps s a brick": t["per_brick_s"],
            "bound s a brick": round(t["bound_seconds"] / placed, 3)
            if t["bound_seconds"]
            else None,
            "measured/bound": t["ratio"],
            "perception share": t["perception_share"],
            "frames share": round(frames_share, 4),
            "defects": len(s["defects"]),
            "defect kinds": ", ".join(sorted({d["kind"] for d in s["defects"]})) or "-",
            "state": s["state"],
        }
        rows.append(row)
        figures[f"{plan} s a brick"] = s["cycle_time_s_per_brick"]
        figures[f"{plan} measured/bound"] = t["ratio"]
        figures[f"{plan} perception share"] = t["perception_share"]
        figures[f"{plan} bricks placed"] = row["bricks placed"]
        figures[f"{plan} phases s a brick"] = ", ".join(f"{p} {v:.2f}" for p, v in phases.items())
        print(json.dumps(row))
        print(f"  {plan} phases a brick: {phases}")
    targets = {}
    for plan in args.plans:
        targets[f"{plan} s a brick"] = "<= 5.0"
        targets[f"{plan} measured/bound"] = "<= 1.5"
        targets[f"{plan} perception share"] = "<= 0.10"
    figures["calibration error mm"] = args.calibration_error
    figures["time scale"] = args.time_scale
    figures["plans"] = rows
    write_result("cycle", figures, targets=targets)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
