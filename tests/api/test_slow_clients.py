"""Slow and many clients (``api/guard.py``): half-sent requests are closed after the
headers deadline, a body that does not come after the body deadline; one address holding
its cap of connections gets a 503 naming the setting while another address is answered;
the global cap likewise. Real sockets on 127.0.0.x (Linux routes all of 127/8 to lo); the
deadlines in the waits only guard against hangs."""

from __future__ import annotations

import contextlib
import logging
import socket
import time
from collections.abc import Callable, Iterator
from urllib.parse import urlsplit

import pytest

from api import errors

from .support import PLANS, Running

HANG_GUARD_S = 30.0


def connect(server: Running, source: str = "127.0.0.1") -> socket.socket:
    port = urlsplit(server.url).port
    assert port is not None
    return socket.create_connection(("127.0.0.1", port), timeout=HANG_GUARD_S,
                                    source_address=(source, 0))  # fmt: skip


def half_sent(server: Running, source: str = "127.0.0.1") -> socket.socket:
    s = connect(server, source)
    s.sendall(f"GET /healthz HTTP/1.1\r\nHost: {urlsplit(server.url).netloc}\r\n".encode())
    return s


def get(server: Running, path: str, source: str = "127.0.0.1") -> tuple[int, bytes]:
    with contextlib.closing(connect(server, source)) as s:
        host = urlsplit(server.url).netloc
        s.sendall(f"GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n".encode())
        data = read_all(s)
    status = int(data.split(b" ", 2)[1])
    return status, data


def read_all(s: socket.socket) -> bytes:
    chunks = []
    while chunk := s.recv(65536):
        chunks.append(chunk)
    return b"".join(chunks)


@contextlib.contextmanager
def sockets(items: list[socket.socket]) -> Iterator[list[socket.socket]]:
    try:
        yield items
    finally:
        for s in items:
            s.close()


def test_one_address_holding_its_cap_does_not_starve_another(
    make_server: Callable[..., Running],
) -> None:
    server = make_server(max_connections_per_address=20, max_connections=35, header_timeout_s=60)
    with sockets([half_sent(server) for _ in range(20)]):
        status, data = get(server, "/healthz")
        assert status == 503, data
        assert b"max_connections_per_address" in data
        assert b"retry-after: 5" in data.lower()
        assert get(server, "/healthz", source="127.0.0.2")[0] == 200  # another address
        with sockets([half_sent(server, "127.0.0.3") for _ in range(15)]):
            status, data = get(server, "/healthz", source="127.0.0.4")
            assert status == 503, data
            assert b"(setting max_connections)" in data
    deadline = time.monotonic() + HANG_GUARD_S
    while get(server, "/healthz")[0] != 200:  # the closed ones are counted out
        assert time.monotonic() < deadline
        time.sleep(0.05)


REFUSED = 30


def test_a_flood_of_refused_connections_is_logged_in_a_line_or_two(
    make_server: Callable[..., Running], caplog: pytest.LogCaptureFixture
) -> None:
    """Past its cap an address's connections each get their 503, but the log gets one line
    for the first and then a count (``LOG_EVERY_S``), not a line each: a slowloris flood
    would otherwise cost the service more in logging than in refusing."""
    server = make_server(max_connections_per_address=5, header_timeout_s=60)
    with (
        caplog.at_level(logging.WARNING, logger="api.guard"),
        sockets([half_sent(server) for _ in range(5)]),
    ):
        answers = [get(server, "/healthz") for _ in range(REFUSED)]
    assert all(status == 503 for status, _ in answers)
    assert all(b"(setting max_connections_per_address)" in data for _, data in answers)
    lines = [r for r in caplog.records if "connection refused" in r.getMessage()]
    assert 1 <= len(lines) < REFUSED // 10, [r.getMessage() for r in lines]
    assert "setting max_connections_per_address" in lines[0].getMessage()


def test_half_sent_headers_and_bodies_are_closed_after_their_deadlines(
    make_server: Callable[..., Running],
) -> None:
    server = make_server(header_timeout_s=0.5, body_timeout_s=0.5)
    with sockets([half_sent(server) for _ in range(5)]) as slow:
        for s in slow:  # a trickle does not extend it
            s.sendall(b"X-Slow: 1\r\n")
        for s in slow:
            data = read_all(s)  # the server closes it (recv returns at the end)
            assert data.startswith(b"HTTP/1.1 408"), data
            assert b"request headers not received within 0.5 s" in data
    body = connect(server)
    with sockets([body]):
        host = urlsplit(server.url).netloc
        body.sendall(
            f"POST /api/v1/plans/validate HTTP/1.1\r\nHost: {host}\r\n"
            "Content-Type: application/yaml\r\nContent-Length: 1000\r\n\r\nversion: 1\n".encode()
        )
        data = read_all(body)
        assert b"the request body not received within 0.5 s" in data or data == b"", data
    kept = connect(server)  # a kept-alive connection: the deadline starts again after each
    with sockets([kept]):
        host = urlsplit(server.url).netloc
        kept.sendall(f"GET /healthz HTTP/1.1\r\nHost: {host}\r\n\r\n".encode())
        first = b""
        while b'{"status":"ok"}' not in first:  # the whole first answer
            chunk = kept.recv(65536)
            assert chunk, first
            first += chunk
        assert first.startswith(b"HTTP/1.1 200"), first
        kept.sendall(b"GET /healthz HTTP/1.1\r\n")  # then silence
        rest = read_all(kept)
        assert rest == b"" or rest.startswith(b"HTTP/1.1 408"), rest
    assert get(server, "/healthz")[0] == 200


def test_event_streams_are_capped(
    make_server: Callable[..., Running], caplog: pytest.LogCaptureFixture
) -> None:
    """Past ``max_event_streams`` open SSE streams a new one is a 503 naming the setting
    (logged once, not a line each); once one closes, a new one is served."""
    errors._retry_logged.clear()
    server = make_server(max_event_streams=2)
    c = server.client
    job = c.post(
        "/api/v1/jobs", content=(PLANS / "tower.yaml").read_bytes(),
        headers={"content-type": "application/yaml"},
    ).json()["id"]  # fmt: skip
    path = f"/api/v1/jobs/{job}/events"
    with server.new_client() as a, server.new_client() as b:
        with a.stream("GET", path) as first, b.stream("GET", path) as second:
            assert (first.status_code, second.status_code) == (200, 200)
            with caplog.at_level(logging.INFO, logger="api.errors"):
                for _ in range(5):
                    r = c.get(path)
                    assert r.status_code == 503, r.text
            assert "setting max_event_streams" in r.json()["detail"]
            assert r.headers["retry-after"] == "5"
            refused = [x for x in caplog.records if "max_event_streams" in x.getMessage()]
            assert [x.levelname for x in refused] == ["WARNING"]  # the first; then counted
        deadline = time.monotonic() + HANG_GUARD_S
        while True:  # the closed streams are counted out
            with c.stream("GET", path) as again:
                if again.status_code == 200:
                    break
            assert time.monotonic() < deadline, "the closed streams were never counted out"
            time.sleep(0.05)
    assert c.post(f"/api/v1/jobs/{job}/cancel").status_code == 200
