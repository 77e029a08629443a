"""Slowloris against the service (``api/guard.py``): one address (127.0.0.1) opens
``--attackers`` connections, each sending a request's headers a line at a time every
``--trickle`` seconds and never ending them; meanwhile another address (127.0.0.2) asks
``GET /healthz`` twice a second. Prints how the attack fared (connections accepted, refused
with a 503, closed with a 408) and the other address's answer times. Targets only
127.0.0.x, and stops by itself after ``--seconds``.

    .venv/bin/python benchmarks/bench_slowloris.py --attackers 3000 --seconds 30
"""

from __future__ import annotations

import argparse
import contextlib
import socket
import statistics
import tempfile
import threading
import time
from pathlib import Path

from api.server import BackgroundServer
from api.settings import Settings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--attackers", type=int, default=3000)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--trickle", type=float, default=5.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(sim=True, port=0, data_dir=Path(tmp), record=False)
        with BackgroundServer(settings) as server:
            port = server.port
            assert port is not None
            stop = threading.Event()
            outcome = {"accepted": 0, "refused_503": 0, "closed_408": 0, "error": 0}
            lock = threading.Lock()
            socks: list[socket.socket] = []

            def attack() -> None:
                for _ in range(args.attackers):
                    if stop.is_set():
                        return
                    try:
                        s = socket.create_connection(("127.0.0.1", port), timeout=2,
                                                     source_address=("127.0.0.1", 0))  # fmt: skip
                        s.sendall(f"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n".encode())
                        s.setblocking(False)
                    except OSError:
                        with lock:
                            outcome["error"] += 1
                        continue
                    with lock:
                        socks.append(s)

            def trickle() -> None:
                while not stop.wait(args.trickle):
                    with lock:
                        alive = list(socks)
                    for s in alive:
                        with contextlib.suppress(OSError):
                            s.send(b"X-a: b\r\n")

            threads = [threading.Thread(target=f, daemon=True) for f in (attack, trickle)]
            for t in threads:
                t.start()
            times: list[float] = []
            statuses: dict[int, int] = {}
            t_end = time.monotonic() + args.seconds
            while time.monotonic() < t_end:
                t0 = time.monotonic()
                try:
                    other = ("127.0.0.2", 0)
                    with socket.create_connection(("127.0.0.1", port), 10, other) as s:
                        s.sendall(f"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                                  "Connection: close\r\n\r\n".encode())  # fmt: skip
                        data = b""
                        while chunk := s.recv(65536):
                            data += chunk
                    status = int(data.split(b" ", 2)[1])
                except (OSError, ValueError, IndexError):
                    status = 0
                times.append(time.monotonic() - t0)
                statuses[status] = statuses.get(status, 0) + 1
                time.sleep(0.5)
            stop.set()
            for s in socks:
                got: bytes | None
                try:
                    got = s.recv(4096)
                except BlockingIOError:
                    got = None
                except OSError:
                    got = b""
                if got is None:
                    outcome["accepted"] += 1  # still open, waiting
                elif got.startswith(b"HTTP/1.1 503"):
                    outcome["refused_503"] += 1
                elif got.startswith(b"HTTP/1.1 408"):
                    outcome["closed_408"] += 1
                else:
                    outcome["closed_408"] += 1 if got == b"" else 0
                s.close()
    times.sort()
    print(f"attack from 127.0.0.1: {len(socks)} connections opened; at the end: {outcome}")
    print(
        f"127.0.0.2 GET /healthz: {len(times)} requests, statuses {statuses}, median "
        f"{statistics.median(times) * 1000:.1f} ms, max {times[-1] * 1000:.1f} ms"
    )


if __name__ == "__main__":
    main()
