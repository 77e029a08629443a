"""The service under an open-loop load: ``GET /api/v1/jobs/{id}`` offered at a fixed rate
with SSE subscribers following a running job, and the job's cycle time against a quiet run.

Runs the embedded service (``api.server.BackgroundServer``: the API in this process, the
simulated cell at ``--time-scale`` in its worker process; ``--one-process``: in this
process too, as before issue 17; 127.0.0.1, ephemeral ports), builds the plan once
quietly (the baseline cycle time), then again while a separate load process (so that it
does not share the service's GIL) holds ``--subscribers`` SSE streams on the job and
offers ``--rate`` requests a second over ``--connections`` keep-alive HTTP/1.1
connections (a raw asyncio
client with TCP_NODELAY, as asyncio sets it). Open loop: request i is due at
``t0 + i / rate`` whatever the answers before it did, so its latency is counted from that
time (a slow answer delays the ones queued behind it on its connection, and that counts).
Prints the achieved rate, latency percentiles from schedule, the SSE lag (an event's
``t_ns`` to its arrival at a subscriber, one clock) and the ratio of the cycle times.

    .venv/bin/python benchmarks/bench_api.py [--plan plans/house.yaml] [--rate 500]
        [--one-process | --fleet]

``--fleet`` measures the same through an API process with no cell (``eif-exec serve
--store``) and the executor in a worker process (``eif-exec worker --sim``) on a throwaway
PostgreSQL: the executor, perception and the simulator no longer share the API's GIL.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import httpx
from results import write_result

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

TERMINAL = ("completed", "failed", "cancelled")


def _seconds(a: str, b: str) -> float:
    return (datetime.fromisoformat(b) - datetime.fromisoformat(a)).total_seconds()


def _submit(url: str, plan: str) -> str:
    with httpx.Client(base_url=url, timeout=30) as c:
        r = c.post("/api/v1/jobs", content=plan.encode(), headers={"content-type": "text/yaml"})
        r.raise_for_status()
        job_id: str = r.json()["id"]
        return job_id


def _wait_done(url: str, job_id: str) -> dict[str, Any]:
    with httpx.Client(base_url=url, timeout=30) as c:
        while True:
            job: dict[str, Any] = c.get(f"/api/v1/jobs/{job_id}").json()
            if job["state"] in TERMINAL:
                return job
            time.sleep(0.1)


def _cycle_s(job: dict[str, Any]) -> float:
    return _seconds(str(job["started_at"]), str(job["finished_at"]))


async def _read_response(reader: asyncio.StreamReader) -> bytes:
    head = await reader.readuntil(b"\r\n\r\n")
    length = 0
    for line in head.split(b"\r\n")[1:]:
        name, _, value = line.partition(b":")
        if name.strip().lower() == b"content-length":
            length = int(value)
    return await reader.readexactly(length)


async def _load(url: str, job_id: str, subscribers: int, rate: float, conns: int) -> dict[str, Any]:
    """SSE streams on the job, then ``rate`` GETs a second until every stream has ended."""
    parts = urlsplit(url)
    host, port = parts.hostname or "127.0.0.1", parts.port or 80
    request = f"GET /api/v1/jobs/{job_id} HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode("ascii")
    lags: list[float] = []
    ended = asyncio.Event()

    async def follow() -> int:
        reader, writer = await asyncio.open_connection(host, port, limit=2**22)
        writer.write(
            f"GET /api/v1/jobs/{job_id}/events HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode()
        )
        since = time.time_ns()  # events stamped before this are replayed, not live: no lag
        await reader.readuntil(b"\r\n\r\n")
        seen = 0
        try:
            while line := await reader.readline():
                # chunked framing: size lines and blank lines pass by; data lines count
                if line.startswith(b"data: "):
                    t_ns = json.loads(line[6:])["t_ns"]
                    if t_ns > since:
                        lags.append((time.time_ns() - t_ns) / 1e9)
                    seen += 1
                elif line == b"0\r\n":
                    break
        finally:
            writer.close()
        return seen

    latencies: list[float] = []
    errors = 0

    async def poll(k: int, t0: float) -> None:
        nonlocal errors
        reader, writer = await asyncio.open_connection(host, port)
        i = k
        try:
            while not ended.is_set():
                due = t0 + i / rate
                wait = due - time.perf_counter()
                if wait > 0:
                    await asyncio.sleep(wait)
                writer.write(request)
                body = await _read_response(reader)
                latencies.append(time.perf_counter() - due)
                if not body.startswith(b'{"id"'):
                    errors += 1
                i += conns
        finally:
            writer.close()

    cpu0 = time.process_time()
    streams = [asyncio.create_task(follow()) for _ in range(subscribers)]
    await asyncio.sleep(1.0)  # the streams connected and replayed
    t0 = time.perf_counter()
    pollers = [asyncio.create_task(poll(k, t0)) for k in range(conns)]
    events = await asyncio.gather(*streams)
    wall = time.perf_counter() - t0
    ended.set()
    await asyncio.gather(*pollers)
    return {"latencies": latencies, "wall": wall, "events": events, "lags": lags, "errors": errors,
            "client_cpu_s": time.process_time() - cpu0}  # fmt: skip


def _pct(values: list[float], p: int) -> float:
    return statistics.quantiles(sorted(values), n=100, method="inclusive")[p - 1]


@contextlib.contextmanager
def _service(args: argparse.Namespace, tmp: Path) -> Iterator[str]:
    """The service's URL: the embedded one (``BackgroundServer``: the API in this process,
    the executor and the simulated cell in its worker process, or with ``--one-process``
    here too), or with ``--fleet`` an ``eif-exec serve --store``
    process and an ``eif-exec worker --sim`` process on a throwaway PostgreSQL."""
    if not args.fleet:
        from api.server import BackgroundServer  # not in the load process
        from api.settings import Settings

        settings = Settings(
            sim=True,
            port=0,
            data_dir=tmp,
            sim_time_scale=args.time_scale,
            record=True,
            one_process=args.one_process,
        )
        with BackgroundServer(settings) as server:
            yield server.url
        return
    from tests.pgserver import PgServer, find_bin

    bindir = find_bin()
    if bindir is None:
        raise SystemExit("--fleet needs PostgreSQL (not installed)")
    pg = PgServer(bindir).start()
    procs: list[subprocess.Popen[bytes]] = []
    try:
        store = pg.new_database()
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        run = [sys.executable, "-m", "eif_exec"]
        procs.append(subprocess.Popen(
            [*run, "worker", "--sim", "--store", store, "--name", "sim", "--data", str(tmp),
             "--time-scale", str(args.time_scale)], cwd=REPO, stderr=subprocess.DEVNULL,
        ))  # fmt: skip
        procs.append(subprocess.Popen(
            [*run, "serve", "--store", store, "--port", str(port), "--data", str(tmp)],
            cwd=REPO, stderr=subprocess.DEVNULL,
        ))  # fmt: skip
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 120
        while True:
            try:
                cells = httpx.get(url + "/api/v1/cells", timeout=5).json()["items"]
                if any(c["alive"] for c in cells):
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise SystemExit("the fleet did not come up")
            time.sleep(0.2)
        yield url
    finally:
        for proc in procs:
            proc.send_signal(signal.SIGTERM)
        for proc in procs:
            proc.wait(60)
        pg.stop()


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux ``/proc``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _service_cpu(url: str, fleet: bool) -> tuple[float, float] | None:
    """The embedded service's CPU so far: this process (the API) and its worker process
    (from ``GET /cells``: ``name@host:pid``); None for the fleet (processes of their own)."""
    if fleet:
        return None
    cells = httpx.get(url + "/api/v1/cells", timeout=30).json()["items"]
    pid = next((c["worker"].rsplit(":", 1)[1] for c in cells if ":" in c["worker"]), None)
    worker = _proc_cpu_s(int(pid)) if pid is not None and pid.isdigit() else 0.0
    return _proc_cpu_s(os.getpid()), worker


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--plan", default=str(REPO / "plans" / "house.yaml"))
    p.add_argument("--subscribers", type=int, default=50)
    p.add_argument("--rate", type=float, default=500.0, help="GET requests offered a second")
    p.add_argument("--connections", type=int, default=8)
    p.add_argument("--time-scale", type=float, default=50.0)
    layout = p.add_mutually_exclusive_group()
    layout.add_argument(
        "--fleet", action="store_true", help="the API and a worker apart, on PostgreSQL"
    )
    layout.add_argument(
        "--one-process", action="store_true", help="embedded, the cell in the API's process"
    )
    p.add_argument("--load", nargs=2, metavar=("URL", "JOB"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.load:
        url, job = args.load
        result = asyncio.run(_load(url, job, args.subscribers, args.rate, args.connections))
        print(json.dumps(result))
        return 0
    plan = Path(args.plan).read_text(encoding="utf-8")
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp, _service(args, Path(tmp)) as url:
        quiet = _wait_done(url, _submit(url, plan))
        cpu_before = _service_cpu(url, args.fleet)
        job_id = _submit(url, plan)
        load = subprocess.run(
            [sys.executable, __file__, "--load", url, job_id,
             "--subscribers", str(args.subscribers), "--rate", str(args.rate),
             "--connections", str(args.connections)],
            capture_output=True, text=True, check=True, timeout=900,
        )  # fmt: skip
        result = json.loads(load.stdout.strip().splitlines()[-1])
        loaded = _wait_done(url, job_id)
        cpu_after = _service_cpu(url, args.fleet)
    lat, wall, lags = result["latencies"], result["wall"], result["lags"]
    where = "fleet: serve --store + worker --sim on PostgreSQL" if args.fleet else "embedded"
    if args.one_process:
        where += ", one process"
    load_after = os.getloadavg()
    print(f"{where}; plan {Path(args.plan).name}, time scale {args.time_scale:g}x, "
          f"{args.subscribers} SSE subscribers, {args.rate:g} GET/s offered over "
          f"{args.connections} connections")  # fmt: skip
    print(f"GET /api/v1/jobs/{{id}}: {len(lat)} answered in {wall:.1f} s = "
          f"{len(lat) / wall:.0f} req/s ({result['errors']} not a job); from schedule "
          f"p50 {_pct(lat, 50) * 1e3:.1f} ms, p99 {_pct(lat, 99) * 1e3:.1f} ms, "
          f"max {max(lat) * 1e3:.1f} ms")  # fmt: skip
    events = result["events"]
    print(f"SSE: {len(events)} streams ended with the job, events per stream "
          f"{min(events)}..{max(events)}; lag p50 {_pct(lags, 50) * 1e3:.1f} ms, "
          f"p99 {_pct(lags, 99) * 1e3:.1f} ms, max {max(lags) * 1e3:.1f} ms")  # fmt: skip
    cpu = result["client_cpu_s"]
    print(f"load generator: {cpu:.1f} s CPU in {wall:.1f} s ({100 * cpu / wall:.0f} % of one "
          "core: when near 100 %, the harness limits the rate, not the service)")  # fmt: skip
    if cpu_before is not None and cpu_after is not None:
        api_s, worker_s = (
            after - before for before, after in zip(cpu_before, cpu_after, strict=True)
        )
        name = "API + cell (one process)" if args.one_process else "API process"
        print(f"service CPU from the loaded job's start to its end: {name} {api_s:.1f} s "
              f"({api_s / len(lat) * 1e3:.2f} ms a GET answered)"
              + ("" if args.one_process else f", worker process {worker_s:.1f} s")
              + f" in {wall:.1f} s")  # fmt: skip
    a, b = _cycle_s(quiet), _cycle_s(loaded)
    print(f"cycle time: {a:.2f} s quiet ({quiet['state']}), {b:.2f} s under load "
          f"({loaded['state']}): ratio {b / a:.3f}")  # fmt: skip
    print("machine load (1-min average, 2 cores): "
          f"{load_before[0]:.2f} before, {load_after[0]:.2f} after")  # fmt: skip
    if loaded["state"] != "completed":
        print(f"the loaded job stopped: {loaded['reason']}")
    figures: dict[str, object] = {
        "layout": where,
        "GET req/s achieved": round(len(lat) / wall),
        "GET p99 ms from schedule": round(_pct(lat, 99) * 1e3, 1),
        "GET p50 ms from schedule": round(_pct(lat, 50) * 1e3, 1),
        "SSE lag p99 ms": round(_pct(lags, 99) * 1e3, 1),
        "cycle time loaded / quiet": round(b / a, 3),
        "loaded job": loaded["state"],
        "load generator CPU % of one core": round(100 * cpu / wall),
    }
    name = "api-fleet" if args.fleet else "api-one-process" if args.one_process else "api"
    write_result(
        name,
        figures,
        targets={
            "GET req/s achieved": f">= {0.95 * args.rate:g} (issue 17: 475 of 500 offered)",
            "GET p99 ms from schedule": "< 50 ms (issue 17)",
            "SSE lag p99 ms": "< 50 ms (issue 17)",
            "cycle time loaded / quiet": "<= 1.10 (issue 17)",
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
