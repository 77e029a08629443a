"""The real cell's watchdog period, measured: spurious watchdog stops on a loaded host.

Starts ``eif-exec sim serve --watchdog-s S`` in a process of its own (so the simulator no
longer shares the executor's process and GIL: the cell config it writes asks for the real
cell's period, not the in-process 2 s), then runs ``--jobs`` jobs of ``--plan`` one after
the other with ``eif-exec run PLAN --cell CELL.yaml`` (each a process of its own: the
executor and its perception), while ``--load`` busy processes (numpy matrix products, as a
dashboard's and a perception's load on the executor host) compete for the CPU. No fault is
injected: every watchdog or revoked stop the controller reports is spurious. Counted from
the jobs' ends (a move the watch stopped fails its wait: ``its watch: watchdog``; a press
says ``the controller stopped the press (watchdog)``) and from ``sim serve --presses``
(every press the world saw). Prints the jobs by final state, the spurious stops, the load
average, the wall time per job; writes ``docs/results/watchdog.json``.

    .venv/bin/python benchmarks/bench_watchdog.py [--jobs 20] [--plan plans/house.yaml]
        [--watchdog-s 0.1] [--load 2] [--time-scale 5]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

from results import write_result

REPO = Path(__file__).resolve().parent.parent
SPURIOUS = re.compile(r"its watch: (watchdog|revoked)|stopped the press \((watchdog|revoked)\)")
JOB_TIMEOUT_S = 900.0


def _load(seconds: float) -> None:  # pragma: no cover (a child process)
    import numpy as np

    a = np.random.default_rng(0).random((300, 300))
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        a = (a @ a) / 300.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", type=int, default=20)
    ap.add_argument("--plan", default=str(REPO / "plans/house.yaml"))
    ap.add_argument("--watchdog-s", type=float, default=0.1)
    ap.add_argument("--time-scale", type=float, default=5.0)
    ap.add_argument("--load", type=int, default=2, help="busy processes beside the jobs")
    args = ap.parse_args(argv)
    py = sys.executable
    states: Counter[str] = Counter()
    spurious: list[str] = []
    walls: list[float] = []
    loads: list[float] = []
    loaders = [
        subprocess.Popen([py, "-c", "import bench_watchdog as b; b._load(1e6)"],
                         cwd=REPO / "benchmarks")
        for _ in range(args.load)
    ]  # fmt: skip
    try:
        for i in range(args.jobs):
            state, text, wall = _one_job(py, args, i)
            walls.append(wall)
            loads.append(os.getloadavg()[0])
            states[state] += 1
            if m := SPURIOUS.search(text):
                spurious.append(f"job {i}: {m.group(0)}")
            print(f"job {i + 1}/{args.jobs}: {state} in {wall:.1f} s (load {loads[-1]:.1f})",
                  flush=True)  # fmt: skip
            if state != "completed":
                print(f"  {text.strip()[-300:]}", flush=True)
    finally:
        for p in loaders:
            p.kill()
            p.wait()
    result = {
        "watchdog_s": args.watchdog_s,
        "time_scale": args.time_scale,
        "plan": Path(args.plan).name,
        "jobs": args.jobs,
        "completed": states["completed"],
        "interrupted": states["interrupted"],
        "failed": states["failed"],
        "other_ends": sum(
            n for k, n in states.items() if k not in ("completed", "interrupted", "failed")
        ),
        "spurious_watchdog_stops": len(spurious),
        "spurious": spurious,
        "load_average_mean": round(sum(loads) / len(loads), 2) if loads else None,
        "load_processes": args.load,
        "cpus": os.cpu_count(),
        "wall_s_per_job_mean": round(sum(walls) / len(walls), 2) if walls else None,
    }
    print(json.dumps(result, indent=2))
    write_result("watchdog", result, argv=sys.argv if argv is None else argv)
    return 0


def _one_job(py: str, args: argparse.Namespace, i: int) -> tuple[str, str, float]:
    """A fresh ``sim serve`` (a fresh world), one ``eif-exec run`` on it: its final state,
    what it said (its error and stderr), its wall time."""
    with tempfile.TemporaryDirectory() as tmp:
        cell = Path(tmp) / "cell.yaml"
        serve = subprocess.Popen(
            [py, "-m", "eif_exec", "sim", "serve", "--plan", args.plan, "--time-scale",
             str(args.time_scale), "--watchdog-s", str(args.watchdog_s), "--seed", str(i),
             "--cell-out", str(cell)],
            cwd=REPO, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            assert serve.stdout is not None
            json.loads(serve.stdout.readline())  # up: its ports
            t0 = time.monotonic()
            run = subprocess.run(
                [py, "-m", "eif_exec", "run", args.plan, "--cell", str(cell), "--data",
                 str(Path(tmp) / "data"), "--no-record", "--json"],
                cwd=REPO, capture_output=True, text=True, timeout=JOB_TIMEOUT_S, check=False,
            )  # fmt: skip
            wall = time.monotonic() - t0
        finally:
            serve.send_signal(signal.SIGTERM)
            serve.wait(30)
            if serve.stdout is not None:
                serve.stdout.close()
    lines = run.stdout.strip().splitlines()
    summary: dict[str, Any] = json.loads(lines[-1]) if lines else {}
    state = str(summary.get("state", f"exit {run.returncode}"))
    return state, f"{summary.get('error') or ''} {run.stderr}", wall


if __name__ == "__main__":
    sys.exit(main())
