"""Streams are counted per response (``api/streams.py``): SSE streams and MJPEG viewers whose
clients go mid-stream (a reset, not a polite close) are counted out, back to zero, and a
new stream past the cap's worth of vanished ones is served. Real sockets; the deadline
only guards against a hang."""

from __future__ import annotations

import socket
import struct
import time
from collections.abc import Callable
from urllib.parse import urlsplit

import api.routers.cell as cell_routes
import api.routers.jobs as job_routes

from .support import PLANS, YAML, Running

HANG_GUARD_S = 30.0
CLIENTS = 3


def _open_stream(server: Running, path: str) -> socket.socket:
    """A GET of ``path`` on a raw socket, read until some of the body has come."""
    url = urlsplit(server.url)
    assert url.port is not None
    s = socket.create_connection(("127.0.0.1", url.port), timeout=HANG_GUARD_S)
    s.sendall(f"GET {path} HTTP/1.1\r\nHost: {url.netloc}\r\n\r\n".encode())
    seen = b""
    while b"\r\n\r\n" not in seen or len(seen.partition(b"\r\n\r\n")[2]) < 10:
        chunk = s.recv(65536)
        assert chunk, seen
        seen += chunk
    assert seen.startswith(b"HTTP/1.1 200"), seen[:300]
    return s


def _reset(s: socket.socket) -> None:
    """Gone mid-stream: closed with a reset (SO_LINGER 0), unread data left behind."""
    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    s.close()


def _wait_for(what: str, done: Callable[[], bool]) -> None:
    deadline = time.monotonic() + HANG_GUARD_S
    while not done():
        assert time.monotonic() < deadline, what
        time.sleep(0.05)


def test_sse_streams_whose_clients_vanish_are_counted_out(
    make_server: Callable[..., Running],
) -> None:
    server = make_server(max_event_streams=CLIENTS)
    job = server.client.post(
        "/api/v1/jobs", content=(PLANS / "tower.yaml").read_bytes(), headers=YAML
    ).json()["id"]
    path = f"/api/v1/jobs/{job}/events"
    socks = [_open_stream(server, path) for _ in range(CLIENTS)]
    counter = job_routes._OPEN_STREAMS[id(server.state)]
    assert counter.count == CLIENTS
    assert server.client.get(path).status_code == 503  # the cap is full
    for s in socks:
        _reset(s)
    _wait_for("the vanished SSE clients were never counted out", lambda: counter.count == 0)
    again = _open_stream(server, path)  # served again: a whole cap's worth came free
    assert counter.count == 1
    _reset(again)
    _wait_for("the last SSE client was never counted out", lambda: counter.count == 0)
    assert server.client.post(f"/api/v1/jobs/{job}/cancel").status_code == 200


def test_mjpeg_viewers_who_vanish_are_counted_out(make_server: Callable[..., Running]) -> None:
    server = make_server(one_process=True, max_camera_streams=CLIENTS, mjpeg_fps=10.0)
    path = "/api/v1/cell/camera.mjpg"
    socks = [_open_stream(server, path) for _ in range(CLIENTS)]
    feed = cell_routes._FEEDS[id(server.state)]
    assert feed.viewers == CLIENTS
    for s in socks:
        _reset(s)
    _wait_for("the vanished viewers were never counted out", lambda: feed.viewers == 0)
    made = feed.produced
    time.sleep(3 / 10.0)
    assert feed.produced <= made + 1  # no viewer: the producer stopped making frames
    again = _open_stream(server, path)
    assert feed.viewers == 1
    _reset(again)
    _wait_for("the last viewer was never counted out", lambda: feed.viewers == 0)
