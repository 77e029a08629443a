"""The guard's two refusals (``api/guard.py``) on a bare app, and the API's priority below
its worker's (``api.server.lower_api_priority``): connections past the per-address cap are
refused by the listener at the accept, without a protocol, and each still reads its whole
503 and then the end of the stream (not a reset); a connection the listener did not see is
refused by the protocol; a flood larger than one accept call's share is refused whole.
Real sockets on 127.0.0.x; the waits only guard against hangs."""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import uvicorn

from api.guard import REFUSALS_A_CALL, Guard
from api.server import listen_socket

REPO = Path(__file__).resolve().parents[2]
HANG_GUARD_S = 30.0


async def app(scope: dict[str, Any], receive: Any, send: Any) -> None:
    if scope["type"] == "http":
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"ok"})


class _Server(uvicorn.Server):
    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


@contextlib.contextmanager
def serving(guard: Guard, *, through_listener: bool) -> Iterator[int]:
    """``app`` served with ``guard``'s protocol, on its listener or on a plain socket."""
    sock = listen_socket("127.0.0.1", 0)
    if through_listener:
        sock = guard.listener(sock)
    port: int = sock.getsockname()[1]
    config = uvicorn.Config(app, lifespan="off", http=guard.protocol, ws="none",
                            log_config=None, log_level="critical", access_log=False)  # fmt: skip
    server = _Server(config)
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + HANG_GUARD_S
    while not server.started:
        assert thread.is_alive(), "the server did not start"
        assert time.monotonic() < deadline, "the server did not start"
        time.sleep(0.01)
    try:
        yield port
    finally:
        server.should_exit = True
        thread.join(HANG_GUARD_S)
        sock.close()
        guard.close()


def half_sent(port: int, source: str = "127.0.0.1") -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), HANG_GUARD_S, (source, 0))
    s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n")
    return s


def answer(s: socket.socket) -> bytes:
    """Everything the server sends until it closes (a reset fails the test)."""
    chunks = []
    while chunk := s.recv(65536):
        chunks.append(chunk)
    s.close()
    return b"".join(chunks)


def get(port: int, source: str = "127.0.0.1") -> bytes:
    s = socket.create_connection(("127.0.0.1", port), HANG_GUARD_S, (source, 0))
    s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
    return answer(s)


def new_guard(per_address: int = 2) -> Guard:
    return Guard(header_timeout_s=60, body_timeout_s=60, per_address=per_address, total=1000)


def test_the_listener_refuses_past_the_cap_before_any_protocol() -> None:
    guard = new_guard()
    made: list[object] = []
    connection_made = guard.protocol.connection_made

    def spy(self: Any, transport: Any) -> None:
        made.append(self)
        connection_made(self, transport)

    guard.protocol.connection_made = spy  # type: ignore[method-assign]
    with serving(guard, through_listener=True) as port:
        held = [half_sent(port), half_sent(port)]
        deadline = time.monotonic() + HANG_GUARD_S
        while len(made) < 2:  # both taken up by their protocol
            assert time.monotonic() < deadline
            time.sleep(0.01)
        refused = half_sent(port)
        data = answer(refused)  # the whole 503, then the end of the stream
        assert data.startswith(b"HTTP/1.1 503"), data
        assert b"127.0.0.1 holds 2 connections (setting max_connections_per_address)" in data
        assert b"retry-after: 5" in data
        assert len(made) == 2, "the refused connection got a protocol"
        assert get(port, source="127.0.0.2").startswith(b"HTTP/1.1 200")  # another address
        assert guard.counts["127.0.0.1"] == 2
        for s in held:
            s.close()
        deadline = time.monotonic() + HANG_GUARD_S
        while not get(port).startswith(b"HTTP/1.1 200"):  # the closed ones counted out
            assert time.monotonic() < deadline, guard.counts
            time.sleep(0.05)


def test_a_flood_past_the_cap_is_refused_whole() -> None:
    """More refusals at once than one ``accept`` call makes: the rest on the loop's next
    turns, every one a 503."""
    guard = new_guard(per_address=1)
    with serving(guard, through_listener=True) as port:
        held = half_sent(port)
        flood = [half_sent(port) for _ in range(3 * REFUSALS_A_CALL)]
        answers = [answer(s) for s in flood]
        held.close()
    assert all(a.startswith(b"HTTP/1.1 503") for a in answers)


def test_a_connection_the_listener_did_not_see_is_refused_by_the_protocol() -> None:
    guard = new_guard()
    with serving(guard, through_listener=False) as port:
        held = [half_sent(port), half_sent(port)]
        deadline = time.monotonic() + HANG_GUARD_S
        while guard.counts["127.0.0.1"] < 2:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        data = answer(half_sent(port))
        assert data.startswith(b"HTTP/1.1 503"), data
        assert b"(setting max_connections_per_address)" in data
        assert not guard.lingering  # not the listener's
        assert get(port, source="127.0.0.2").startswith(b"HTTP/1.1 200")
        for s in held:
            s.close()


PRIORITY = """
import os, subprocess, sys, threading
from api.embedded import SUPERVISOR_THREAD
from api.server import lower_api_priority

def nice(tid=0):
    return os.getpriority(os.PRIO_PROCESS, tid)

go, done = threading.Event(), threading.Event()
out = {}

def supervisor():
    go.wait()
    child = subprocess.run([sys.executable, "-c", "import os; print(os.nice(0))"],
                           capture_output=True, text=True, check=True)
    out["worker"] = int(child.stdout)
    out["supervisor"] = nice()
    done.set()

def other():
    go.wait()
    out["other"] = nice()
    done.wait()

threads = [threading.Thread(target=supervisor, name=SUPERVISOR_THREAD),
           threading.Thread(target=other)]
for t in threads:
    t.start()
base = nice()
lowered = lower_api_priority(int(sys.argv[1]))
out["main"] = nice()
later = threading.Thread(target=lambda: out.update(later=nice()))
later.start(); later.join()
go.set()
for t in threads:
    t.join()
print(base, len(lowered), out["main"], out["other"], out["later"], out["supervisor"],
      out["worker"])
"""


@pytest.mark.parametrize("by", [5, 0])
def test_the_api_runs_below_its_worker(by: int) -> None:
    """``lower_api_priority``: every thread but the supervisor's (the main thread, another,
    one started later) at ``by`` above; the supervisor and the worker it starts keep theirs
    (in a process of its own: nice values cannot be raised back)."""
    run = subprocess.run([sys.executable, "-c", PRIORITY, str(by)], capture_output=True,
                         text=True, cwd=REPO, timeout=120, check=True)  # fmt: skip
    base, lowered, main, other, later, supervisor, worker = map(int, run.stdout.split())
    target = min(19, base + by)
    assert (main, other, later) == (target, target, target), run.stdout
    assert (supervisor, worker) == (base, base), run.stdout
    assert (lowered >= 2) if target > base else (lowered == 0), run.stdout  # main and other
