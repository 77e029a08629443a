"""The fleet and its API through store outages (issue 32's targets): for each fault, a new
database on a throwaway PostgreSQL (``tests/pgserver.py``), the fleet API (``eif-exec
serve --store URL``, a process of its own), two ``eif-exec worker --sim`` processes and six
jobs (two towers, four two-brick plans), the store failing once both towers are 3 steps
in:

- ``restart``: ``pg_ctl restart -m fast``;
- ``stop``: ``pg_ctl stop -m fast``, down for ``--down`` seconds (20), then started;
- ``terminate``: ``pg_terminate_backend`` of every connection;
- ``none``: no fault (what the jobs still had to do: the time the others are compared to).

Meanwhile a client asks the API ``GET /api/v1/jobs``, ``/readyz`` and ``/healthz`` in turn
(10 s timeout, 0.1 s apart), from the fault until every job has ended. Prints and writes
(``docs/results/store_faults.json``) for each fault: the jobs completed, whether any step
finished twice, the seconds from the store's return to the last job's end, and the API's
answers: how many, how many 503, the median, p99 and maximum time, the slowest request
(path and status), and the slowest ``/healthz`` (which reads no store: the time a loaded
machine alone takes).

    .venv/bin/python benchmarks/bench_store_faults.py [--faults none,restart,stop,terminate]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from procs import stop_processes
from results import write_result

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from eif_exec.compiler import compile_plan  # noqa: E402
from eif_exec.events import StepFinished  # noqa: E402
from eif_exec.plan.expand import resolve  # noqa: E402
from eif_exec.sources import load_source  # noqa: E402
from eif_exec.store import JobRecord, JobStore, open_store  # noqa: E402
from tests.pgserver import PgServer, find_bin  # noqa: E402

TOWER = (REPO / "plans" / "tower.yaml").read_text(encoding="utf-8")
TWO = """\
version: 1
name: two
board: {studs: [16, 16]}
bricks:
  - {type: 2x4, at: [6, 5, 1]}
  - {type: 2x4, at: [5, 6, 2], rot: 90}
"""
TERMINAL = {"completed", "failed", "cancelled"}
PATHS = ("/api/v1/jobs", "/readyz", "/healthz")
CLIENT_TIMEOUT_S = 10.0
HANG_S = 600.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class Processes:
    """The API and the workers, stopped with SIGTERM at the end."""

    def __init__(self, url: str, data: Path, time_scale: float) -> None:
        self.url, self.data, self.time_scale = url, data, time_scale
        self.procs: list[subprocess.Popen[bytes]] = []

    def _start(self, *args: str, log: str) -> subprocess.Popen[bytes]:
        with (self.data / log).open("wb") as err:
            proc = subprocess.Popen(
                [sys.executable, "-m", "eif_exec", *args], cwd=REPO,
                stdout=subprocess.DEVNULL, stderr=err,
            )  # fmt: skip
        self.procs.append(proc)
        return proc

    def worker(self, name: str) -> None:
        self._start(
            "worker", "--sim", "--store", self.url, "--name", name,
            "--data", str(self.data / name), "--no-record", "--time-scale", str(self.time_scale),
            log=f"worker-{name}.log",
        )  # fmt: skip

    def api(self) -> str:
        for _ in range(3):  # a free port may be taken by another process before the bind
            port = _free_port()
            proc = self._start("serve", "--store", self.url, "--port", str(port),
                               "--data", str(self.data / "api"), log="api.log")  # fmt: skip
            base = f"http://127.0.0.1:{port}"
            deadline = time.monotonic() + 300
            while proc.poll() is None:
                try:
                    if httpx.get(f"{base}/healthz", timeout=5).status_code == 200:
                        return base
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline:
                    break
                time.sleep(0.2)
            self.procs.remove(proc)
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        raise RuntimeError(f"the API did not start: {(self.data / 'api.log').read_text()}")

    def alive(self) -> bool:
        return all(p.poll() is None for p in self.procs)

    def stop(self) -> None:
        stop_processes(self.procs)


@dataclass
class Probe:
    """Asks the API in turn until stopped; keeps (path, status, seconds) of each answer."""

    base: str
    answers: list[tuple[str, int, float]] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        with httpx.Client(base_url=self.base, timeout=CLIENT_TIMEOUT_S) as c:
            while not self.stop.is_set():
                for path in PATHS:
                    t0 = time.monotonic()
                    try:
                        status = c.get(path).status_code
                    except httpx.HTTPError:
                        status = 0  # no answer within the client's timeout, or refused
                    self.answers.append((path, status, time.monotonic() - t0))
                self.stop.wait(0.1)


def submit(store: JobStore, text: str, name: str) -> JobRecord:
    program = compile_plan(resolve(load_source(text, name)))
    return store.create_job(program=program, source_text=text, source_format="yaml")


def poll(url: str, what: str, until: Callable[[JobStore], bool]) -> None:
    """Wait until ``until(store)``, through a connection of its own each time (the store may
    be down)."""
    deadline = time.monotonic() + HANG_S
    while True:
        try:
            with open_store(url) as store:
                if until(store):
                    return
        except Exception:  # the store is down: ask again
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"never {what}")
        time.sleep(0.25)


def run_fault(
    server: PgServer, data: Path, fault: str, down_s: float, scale: float
) -> dict[str, Any]:
    url = server.new_database()
    data.mkdir()
    procs = Processes(url, data, scale)
    try:
        base = procs.api()
        with open_store(url) as store:
            ids = [submit(store, TOWER, "tower.yaml").id for _ in range(2)]
            ids += [submit(store, TWO, "two.yaml").id for _ in range(4)]
        procs.worker("a")
        procs.worker("b")
        poll(url, "mid-job", lambda s: all(s.get_job(i).cursor >= 3 for i in ids[:2]))
        probe = Probe(base)
        thread = threading.Thread(target=probe.run, daemon=True)
        thread.start()
        time.sleep(0.5)
        if fault == "restart":
            server.restart_fast()
        elif fault == "stop":
            server.halt()
            time.sleep(down_s)
            server.resume()
        elif fault == "terminate":
            server.terminate_all()
        back = time.monotonic()
        poll(url, "finished", lambda s: all(s.get_job(i).state in TERMINAL for i in ids))
        finished_after = time.monotonic() - back
        time.sleep(0.5)
        probe.stop.set()
        thread.join(30)
        alive = procs.alive()
        with open_store(url) as store:
            jobs = [store.get_job(i) for i in ids]
            completed = sum(j.state == "completed" for j in jobs)
            for j in jobs:
                if j.state != "completed":
                    print(f"  job {j.id}: {j.state} ({j.reason or j.error})", flush=True)
            twice = 0
            for i in ids:
                done = [e.step_id for e in store.events(i) if isinstance(e, StepFinished) and e.ok]
                twice += len(done) - len(set(done))
    finally:
        procs.stop()
    took = sorted(a[2] for a in probe.answers)
    slowest = max(probe.answers, key=lambda a: a[2])
    row = {
        "fault": fault if fault != "stop" else f"stop {down_s:g} s",
        "jobs completed": f"{completed}/{len(ids)}",
        "steps finished twice": twice,
        "workers alive": alive,
        "last job ended after the store's return (s)": round(finished_after, 1),
        "API answers": len(took),
        "API 503": sum(a[1] == 503 for a in probe.answers),
        "API unanswered": sum(a[1] == 0 for a in probe.answers),
        "API median (s)": round(took[len(took) // 2], 3),
        "API p99 (s)": round(took[min(len(took) - 1, int(len(took) * 0.99))], 3),
        "API max (s)": round(took[-1], 3),
        "API slowest": f"{slowest[0]} {slowest[1]}",
        "/healthz max (s)": round(max(a[2] for a in probe.answers if a[0] == "/healthz"), 3),
    }
    print("  ".join(f"{k}: {v}" for k, v in row.items()), flush=True)
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--faults", default="none,restart,stop,terminate")
    p.add_argument("--down", type=float, default=20.0, help="seconds the store stays stopped")
    p.add_argument("--time-scale", type=float, default=50.0)
    p.add_argument("--data", metavar="DIR", help="keep the processes' logs here (an empty folder)")
    args = p.parse_args()
    bindir = find_bin()
    if bindir is None:
        raise SystemExit("PostgreSQL is not installed")
    print(f"load average at the start: {os.getloadavg()}", flush=True)
    server = PgServer(bindir).start()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(args.data or tmp)
            rows = [
                run_fault(server, folder / f, f, args.down, args.time_scale)
                for f in args.faults.split(",")
            ]
    finally:
        server.stop()
    faults = [r for r in rows if r["fault"] != "none"]
    worst = max((r["API max (s)"] for r in faults), default=float("nan"))
    ok = all(
        r["jobs completed"] == "6/6" and r["steps finished twice"] == 0 and r["workers alive"]
        for r in rows
    )
    latest = max(
        (r["last job ended after the store's return (s)"] for r in faults), default=float("nan")
    )
    write_result(
        "store_faults",
        {
            "faults": rows,
            "every job completed, no step twice, the workers alive": ok,
            "the API's slowest answer (s)": worst,
            "the last job's end after the store's return (s)": latest,
        },
        targets={
            "every job completed, no step twice, the workers alive": "yes",
            "the API's slowest answer (s)": "under 1",
            "the last job's end after the store's return (s)": "under 60",
        },
    )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
