"""What a refused connection costs the service (``api/guard.py``): the listener's refusal at
the accept (a flood's connections taken together, or each as it comes) against the
protocol's (a transport, its task and selector registration, then the 503), alternated in
one run, each in a server process of its own.

Each server is ``api.guard``'s protocol on uvicorn with a trivial app (the guard's path
only), its per-address cap 2; this harness holds 2 half-sent connections from 127.0.0.1,
then opens ``--connections`` more from it at ``--rate`` a second (a slowloris past its cap:
each sends a request's first line, reads its 503, closes), or as fast as it can with 50 at
a time (``--rate 0``). The figure is the server process's CPU time (user and system, so
the kernel's part of accepting, answering and closing too) per refused connection, and
this harness's.

    .venv/bin/python benchmarks/bench_refusal.py [--connections 3500] [--rate 350]
        [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import selectors
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from answers import answered
from results import write_result

REPO = Path(__file__).resolve().parents[1]
TICKS = os.sysconf("SC_CLK_TCK")
HEAD = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n"
VARIANTS = {
    "listener": "at the accept, a flood's taken together (the guard's listener)",
    "unpaused": "at the accept, each when it comes (flood_pause_s 0)",
    "protocol": "by the protocol (a plain listening socket)",
}

SERVER = """
import socket, sys
import uvicorn
from api.guard import Guard

async def app(scope, receive, send):
    if scope["type"] == "http":
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"ok"})

guard = Guard(header_timeout_s=600, body_timeout_s=600, per_address=2, total=1000)
sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM, socket.IPPROTO_TCP)
sock.bind(("127.0.0.1", 0))
sock.listen(128)
if sys.argv[1] == "listener":
    sock = guard.listener(sock)
elif sys.argv[1] == "unpaused":
    sock = guard.listener(sock, flood_pause_s=0)
print(sock.getsockname()[1], flush=True)
config = uvicorn.Config(app, lifespan="off", http=guard.protocol, ws="none", log_config=None,
                        log_level="critical", access_log=False)
uvicorn.Server(config).run(sockets=[sock])
"""


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def one(variant: str, connections: int, rate: float) -> dict[str, float]:
    """One server of ``variant``: its and this harness's CPU µs a refused connection."""
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVER, variant], cwd=REPO, stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": str(REPO)},
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        port = int(proc.stdout.readline())
        held = []
        for _ in range(2):  # the address's cap
            s = socket.create_connection(("127.0.0.1", port), 10)
            s.sendall(HEAD)
            held.append(s)
        time.sleep(0.5)
        sel = selectors.DefaultSelector()
        refused = sent = done = 0
        cpu0, mine0, t0 = _cpu_s(proc.pid), time.process_time(), time.monotonic()
        while done < connections:
            due = connections if rate <= 0 else int((time.monotonic() - t0) * rate) + 1
            while sent < min(due, connections) and sent - done < 50:
                s = socket.create_connection(("127.0.0.1", port), 10)
                s.sendall(HEAD)
                s.setblocking(False)
                sel.register(s, selectors.EVENT_READ)
                sent += 1
            for got in answered(sel, 0.002 if rate > 0 else 1.0):
                refused += got.startswith(b"HTTP/1.1 503")
                done += 1
        seconds = time.monotonic() - t0
        cpu, mine = _cpu_s(proc.pid) - cpu0, time.process_time() - mine0
        for s in held:
            s.close()
    finally:
        proc.terminate()
        proc.wait(30)
    if refused != connections:
        raise RuntimeError(f"{variant}: {refused} of {connections} answered with a 503")
    return {
        "server µs": cpu / connections * 1e6,
        "harness µs": mine / connections * 1e6,
        "seconds": seconds,
        "load": os.getloadavg()[0],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--connections", type=int, default=3500, help="refused, in each round")
    p.add_argument("--rate", type=float, default=350.0, help="a second (0: 50 at a time)")
    p.add_argument("--rounds", type=int, default=3, help="of each variant, alternated")
    args = p.parse_args()
    runs: dict[str, list[dict[str, float]]] = {v: [] for v in VARIANTS}
    for _ in range(args.rounds):
        for variant in VARIANTS:
            r = one(variant, args.connections, args.rate)
            runs[variant].append(r)
            print(f"{variant}: server {r['server µs']:.0f} µs a refusal, harness "
                  f"{r['harness µs']:.0f} µs, {r['seconds']:.1f} s, load {r['load']:.1f}",
                  flush=True)  # fmt: skip
    rows: list[dict[str, Any]] = []
    for variant, what in VARIANTS.items():
        rs = runs[variant]
        server = round(statistics.median(r["server µs"] for r in rs))
        rows.append({
            "refusal": what,
            "rounds": len(rs),
            "server CPU a refusal (µs, median)": server,
            "server CPU (µs, each round)": ", ".join(f"{r['server µs']:.0f}" for r in rs),
            "harness CPU a connection (µs, median)": round(
                statistics.median(r["harness µs"] for r in rs)
            ),
            "load average": f"{min(r['load'] for r in rs):.1f}-{max(r['load'] for r in rs):.1f}",
        })  # fmt: skip
    median = "server CPU a refusal (µs, median)"
    cost = {v: row[median] for v, row in zip(VARIANTS, rows, strict=True)}
    figures: dict[str, Any] = {
        "refusals": rows,
        "connections a round": args.connections,
        "rate (a second; 0: 50 at a time)": args.rate,
        "protocol's refusal / listener's (server CPU)":
            round(cost["protocol"] / max(cost["listener"], 1), 2),
        "unpaused listener's / listener's (server CPU)":
            round(cost["unpaused"] / max(cost["listener"], 1), 2),
    }  # fmt: skip
    write_result("refusal", figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
