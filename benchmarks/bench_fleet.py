"""A fleet through one PostgreSQL: N cells (``eif-exec worker --sim`` processes, each with
its own simulated cell) taking jobs from one queue, and a worker killed mid-job.

For each N in 1..``--max-cells``: a new database, N workers, ``--jobs-per-cell`` x N tower
jobs submitted for any cell; prints the jobs per minute from the first submission to the
last completion. Then the fault run: 2 cells, 4 jobs (one for each cell, two for any), the
worker of cell ``a`` killed with SIGKILL once its job has finished 6 steps, and started
again; prints whether every job completed, each on one cell (one claim: its state changes
are running, completed, or running, interrupted, running, completed), with no step
finished twice. Starts a throwaway PostgreSQL server (``tests/pgserver.py``) unless
``--store URL`` names a database (its tables are created; use an empty one).

    .venv/bin/python benchmarks/bench_fleet.py [--max-cells 3] [--jobs-per-cell 2]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from procs import stop_processes
from results import write_result

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from eif_exec.compiler import compile_plan  # noqa: E402
from eif_exec.events import JobStateChanged, StepFinished  # noqa: E402
from eif_exec.plan.expand import resolve  # noqa: E402
from eif_exec.sources import load_source  # noqa: E402
from eif_exec.store import JobRecord, JobStore, open_store  # noqa: E402

TERMINAL = {"completed", "failed", "cancelled"}
TOWER = (REPO / "plans" / "tower.yaml").read_text(encoding="utf-8")


class Workers:
    def __init__(self, url: str, data: Path, time_scale: float) -> None:
        self.url, self.data, self.time_scale = url, data, time_scale
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, name: str) -> subprocess.Popen[bytes]:
        proc = subprocess.Popen(
            [
                sys.executable, "-m", "eif_exec", "worker", "--sim", "--store", self.url,
                "--name", name, "--data", str(self.data / name), "--no-record",
                "--time-scale", str(self.time_scale),
            ],
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        self.procs.append(proc)
        return proc

    def stop(self) -> None:
        stop_processes(self.procs)


def submit(store: JobStore, cell: str | None) -> JobRecord:
    program = compile_plan(resolve(load_source(TOWER, "tower.yaml")))
    return store.create_job(program=program, source_text=TOWER, source_format="yaml", for_cell=cell)


def wait(store: JobStore, job_id: str, until: Callable[[JobRecord], bool]) -> JobRecord:
    deadline = time.monotonic() + 900
    while not until(job := store.get_job(job_id)):
        if time.monotonic() > deadline:
            raise SystemExit(f"job {job_id} stuck: {job}")
        time.sleep(0.1)
    return job


def wait_cells(store: JobStore, n: int) -> None:
    deadline = time.monotonic() + 180
    while len([c for c in store.cells() if c.state != "stopped"]) < n:
        if time.monotonic() > deadline:
            raise SystemExit(f"{n} workers did not all report: {store.cells()}")
        time.sleep(0.1)


def throughput(url: str, tmp: Path, cells: int, jobs: int, time_scale: float) -> dict[str, object]:
    workers = Workers(url, tmp / f"n{cells}", time_scale)
    with open_store(url) as store:
        try:
            for k in range(cells):
                workers.start(f"cell{k}")
            wait_cells(store, cells)
            t0 = time.monotonic()
            ids = [submit(store, None).id for _ in range(jobs)]
            done = [wait(store, j, lambda r: r.state in TERMINAL) for j in ids]
            wall = time.monotonic() - t0
        finally:
            workers.stop()
    per_cell = {c: sum(r.cell == c for r in done) for c in sorted({r.cell or "" for r in done})}
    states = sorted({r.state for r in done})
    print(f"{cells} cell(s): {jobs} jobs in {wall:.1f} s = {jobs / wall * 60:.2f} jobs/min "
          f"({', '.join(states)}; per cell {per_cell})")  # fmt: skip
    return {
        "cells": cells, "jobs": jobs, "seconds": round(wall, 1),
        "jobs/min": round(jobs / wall * 60, 2), "states": ", ".join(states),
        "per cell": ", ".join(f"{c} {n}" for c, n in per_cell.items()),
    }  # fmt: skip


def fault(url: str, tmp: Path, time_scale: float) -> bool:
    workers = Workers(url, tmp / "fault", time_scale)
    with open_store(url) as store:
        try:
            a = workers.start("a")
            workers.start("b")
            wait_cells(store, 2)
            long_a = submit(store, "a")
            jobs = [long_a, submit(store, "b"), submit(store, None), submit(store, None)]
            wait(store, long_a.id, lambda r: r.cursor >= 6)
            os.kill(a.pid, signal.SIGKILL)
            a.wait(30)
            killed_at = store.get_job(long_a.id).cursor
            workers.start("a")
            done = [wait(store, j.id, lambda r: r.state in TERMINAL) for j in jobs]
            ok = True
            for job in done:
                events = store.events(job.id)
                states = [e.state for e in events if isinstance(e, JobStateChanged)]
                finished = [e.step_id for e in events if isinstance(e, StepFinished) and e.ok]
                twice = len(finished) - len(set(finished))
                one_claim = states in (
                    ["running", "completed"],
                    ["running", "interrupted", "running", "completed"],
                )
                ok &= job.state == "completed" and one_claim and twice == 0
                print(f"  job {job.id} for {job.for_cell or 'any'}: {job.state} on {job.cell}; "
                      f"states {' > '.join(states)}; steps finished twice: {twice}")  # fmt: skip
        finally:
            workers.stop()
    verdict = "every job completed once on one cell, no step twice" if ok else "FAILED"
    print(f"fault: worker a killed (SIGKILL) at step {killed_at} of its job and restarted: "
          f"{verdict}")  # fmt: skip
    return ok


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--max-cells", type=int, default=3)
    p.add_argument("--jobs-per-cell", type=int, default=2)
    p.add_argument("--time-scale", type=float, default=50.0)
    p.add_argument("--store", metavar="URL", help="an empty PostgreSQL database (default: own)")
    args = p.parse_args()
    from tests.pgserver import PgServer, find_bin

    server = None
    if args.store is None:
        bindir = find_bin()
        if bindir is None:
            raise SystemExit("PostgreSQL is not installed (give --store URL)")
        server = PgServer(bindir).start()

    def new_url() -> str:
        if args.store is not None:
            return str(args.store)
        assert server is not None
        return server.new_database()

    try:
        print(f"tower.yaml at time scale {args.time_scale:g}, one PostgreSQL, os.cpu_count() "
              f"{os.cpu_count()}")  # fmt: skip
        with tempfile.TemporaryDirectory() as tmp:
            rows = [
                throughput(new_url(), Path(tmp), n, n * args.jobs_per_cell, args.time_scale)
                for n in range(1, args.max_cells + 1)
            ]
            ok = fault(new_url(), Path(tmp), args.time_scale)
        write_result(
            "fleet",
            {
                "throughput": rows,
                "worker killed mid-job: every job completed once, no step twice": ok,
            },
            targets={"worker killed mid-job: every job completed once, no step twice": "yes"},
        )
    finally:
        if server is not None:
            server.stop()
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
