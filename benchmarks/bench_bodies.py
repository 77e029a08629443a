"""Hostile plan bodies up to 1 MB against ``POST /api/v1/plans/validate`` (issue 32's target:
any body answered within 2 s, the server's memory growing at most 200 MB). The service is
``eif-exec serve --sim`` in a process of its own; for each body: the answer's status, its
wall time, the server process's CPU time over it (``/proc/PID/stat``: what a loaded
machine does not inflate much) and the server's peak memory (``VmHWM``) above its resident
size before the first body. Writes ``docs/results/bodies.json``.

    .venv/bin/python benchmarks/bench_bodies.py
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
from results import write_result

REPO = Path(__file__).resolve().parents[1]
MB = 1_000_000
TICKS = os.sysconf("SC_CLK_TCK")


def _yaml_list(size: int) -> bytes:
    lines = ["version: 1", "name: big", "board: {studs: [48, 48]}", "bricks:"]
    n, i = sum(len(x) + 1 for x in lines), 0
    while n < size - 60:
        x, y, z = (i % 24) * 2, (i // 24) % 12 * 4, i // 288 + 1
        lines.append(f"  - {{type: 2x4, at: [{x}, {y}, {z}]}}")
        n, i = n + len(lines[-1]) + 1, i + 1
    return ("\n".join(lines) + "\n").encode()


def _json_list(size: int) -> bytes:
    bricks, n = [], 0
    while n < size - 200:
        b = {"type": "1x1", "at": [n % 48, (n // 48) % 48, n // 2304 + 1]}
        bricks.append(b)
        n += len(json.dumps(b)) + 2
    return json.dumps(
        {"version": 1, "name": "j", "board": {"studs": [48, 48]}, "bricks": bricks}
    ).encode()


def _stacked(layers: int, per_layer: int) -> bytes:
    return f"""version: 1
name: stacked
board: {{studs: [400, 400]}}
stock: {{studs: [400, 400]}}
bricks:
  - repeat: {layers}
    offset: [0, 0, 1]
    items:
      - repeat: {per_layer}
        offset: [4, 0, 0]
        items:
          - {{type: 2x2, at: [0, 0, 1]}}
""".encode()


BOMB = b"""version: 1
name: bomb
board: {studs: [16, 16]}
bricks:
  - repeat: 10000
    offset: [0, 0, 0]
    items:
      - repeat: 100
        offset: [0, 0, 0]
        items:
          - {type: 1x1, at: [1, 1, 1]}
"""

BODIES: list[tuple[str, str, bytes]] = [
    ("YAML, 1 MB list of 2x4s (over max_bricks)", "application/yaml", _yaml_list(MB)),
    ("JSON, 1 MB list of 1x1s (over max_bricks)", "application/json", _json_list(MB)),
    ("JSON nested 1 MB deep", "application/json", b"[" * (MB // 2) + b"]" * (MB // 2)),
    ("YAML, repeat 10000 of repeat 100 (130 B)", "application/yaml", BOMB),
    ("YAML, 9,900 bricks stacked 99 high (valid)", "application/yaml", _stacked(99, 100)),
    ("YAML, 10,000 overlapping 1x1s", "application/yaml", BOMB.replace(b"10000", b"100")),
]


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def _kb(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise KeyError(key)


def _answer(body: dict[str, Any]) -> str:
    """An error answer as the user reads it: its first problem where and what (a 422's
    ``errors``), else its ``detail``."""
    errors = body.get("errors") or []
    if errors:
        e = errors[0]
        more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
        return f"{e['file']}:{e['line']}:{e['column']}: {e['message']}"[:140] + more
    return str(body.get("detail", ""))[:140]


def main() -> int:
    print(f"load average at the start: {os.getloadavg()}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "EIF_RECORD": "false"}
        rows: list[dict[str, Any]] = []
        for _ in range(3):  # a free port may be taken by another process before the bind
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            with (Path(tmp) / "serve.log").open("wb") as err:
                proc = subprocess.Popen(
                    [sys.executable, "-m", "eif_exec", "serve", "--sim", "--port", str(port),
                     "--data", str(Path(tmp) / "svc")],
                    cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=err,
                )  # fmt: skip
            base = f"http://127.0.0.1:{port}"
            deadline = time.monotonic() + 300
            while proc.poll() is None and time.monotonic() < deadline:
                with contextlib.suppress(httpx.HTTPError):
                    if httpx.get(f"{base}/readyz", timeout=5).status_code == 200:
                        break
                time.sleep(0.5)
            else:
                if proc.poll() is None:
                    proc.kill()
                proc.wait()
                continue
            break
        else:
            log = (Path(tmp) / "serve.log").read_text()
            raise RuntimeError(f"the service did not start: {log}")
        try:
            with httpx.Client(base_url=base, timeout=600) as c:
                c.post("/api/v1/plans/validate", content=BODIES[-1][2],
                       headers={"content-type": "application/yaml"})  # fmt: skip
                rss0 = _kb(proc.pid, "VmRSS")
                for name, kind, body in BODIES:
                    cpu0, t0 = _cpu_s(proc.pid), time.monotonic()
                    r = c.post("/api/v1/plans/validate", content=body,
                               headers={"content-type": kind})  # fmt: skip
                    took, cpu = time.monotonic() - t0, _cpu_s(proc.pid) - cpu0
                    peak = (_kb(proc.pid, "VmHWM") - rss0) / 1024
                    detail = "ok" if r.status_code == 200 else _answer(r.json())
                    row = {
                        "body": name, "bytes": len(body), "status": r.status_code,
                        "seconds": round(took, 2), "server CPU (s)": round(cpu, 2),
                        "server peak over start (MB)": round(peak), "answer": detail,
                    }  # fmt: skip
                    print(row, flush=True)
                    rows.append(row)
        finally:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    write_result(
        "bodies",
        {
            "bodies": rows,
            "slowest answer (s)": max(r["seconds"] for r in rows),
            "most server CPU (s)": max(r["server CPU (s)"] for r in rows),
            "server peak over start (MB)": max(r["server peak over start (MB)"] for r in rows),
            "every answer a 200 or 4xx": all(r["status"] < 500 for r in rows),
        },
        targets={
            "slowest answer (s)": "under 2",
            "server peak over start (MB)": "under 200",
            "every answer a 200 or 4xx": "yes",
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
