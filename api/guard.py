"""Slow and many clients: uvicorn's HTTP/1.1 protocol (h11) with deadlines and connection
caps, so that half-sent requests from one address cannot hold the service.

uvicorn has no deadline for receiving a request (its keep-alive timer is cancelled by any
byte, so a header line every few seconds holds a connection for good) and no cap per
client. ``guarded_protocol(...)`` is the protocol class to serve with (``http=`` of
``uvicorn.Config``):

- **Headers deadline.** A connection's request headers must be complete within
  ``header_timeout_s`` of its opening (or of the previous response's end, on a kept-alive
  connection): else a 408 and the connection closed.
- **Body deadline.** A request's body must be complete within ``body_timeout_s`` of its
  headers: else a 408 and closed (the handler sees a disconnect).
- **Caps.** At most ``per_address`` open connections from one address and ``total`` in
  all (below the process's descriptor limit: ``accept`` never fails for want of one): a
  connection past either gets a 503 at once, naming the setting, and is closed. Open
  streams (SSE, MJPEG) count: they are connections.
"""

from __future__ import annotations

import asyncio
import json
import logging
import resource
import time
from collections import Counter
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger(__name__)

LINGER_S = 1.0
"""A refused connection stays open this long for its request to be read and dropped."""
LOG_EVERY_S = 10.0
"""Refused connections are logged at most once this often (with their count)."""
DESCRIPTOR_RESERVE = 64
"""Descriptors kept free of connections (the store, the cell, logs, the worker link)."""


def descriptor_limit() -> int:
    return resource.getrlimit(resource.RLIMIT_NOFILE)[0]


def _raw_response(status: int, reason: str, detail: str, retry_after: int | None) -> bytes:
    body = json.dumps({"detail": detail}).encode()
    head = [
        f"HTTP/1.1 {status} {reason}",
        "content-type: application/json",
        f"content-length: {len(body)}",
        "connection: close",
        "x-frame-options: DENY",
        "x-content-type-options: nosniff",
    ]
    if retry_after is not None:
        head.append(f"retry-after: {retry_after}")
    return ("\r\n".join(head) + "\r\n\r\n").encode() + body


class _RefusalLog:
    """The refused connections logged without a line each (a flood of them would cost more
    in logging than in refusing): the first of each setting, then at most one line each
    ``LOG_EVERY_S`` with how many were refused since the last."""

    def __init__(self) -> None:
        self._last: dict[str, float] = {}
        self._since: Counter[str] = Counter()

    def note(self, setting: str, why: str) -> None:
        now = time.monotonic()
        last = self._last.get(setting)
        if last is not None and now - last < LOG_EVERY_S:
            self._since[setting] += 1
            return
        more = self._since.pop(setting, 0)
        self._last[setting] = now
        if more:
            log.warning("connection refused: %s; %d more refused in the last %.0f s",
                        why, more, now - last if last is not None else 0.0)  # fmt: skip
        else:
            log.warning("connection refused: %s", why)


def guarded_protocol(
    *, header_timeout_s: float, body_timeout_s: float, per_address: int, total: int
) -> type[H11Protocol]:
    """The protocol class for one server (its counts are its own)."""
    limit = descriptor_limit() - DESCRIPTOR_RESERVE
    if total > limit:
        log.warning("max_connections %d is over the descriptor limit less %d: %d used",
                    total, DESCRIPTOR_RESERVE, limit)  # fmt: skip
        total = max(1, limit)
    counts: Counter[str] = Counter()
    open_total = [0]

    refusals = _RefusalLog()

    class GuardedH11Protocol(H11Protocol):
        _counted: str | None = None
        _refused = False
        _set_up = False
        _deadline: asyncio.TimerHandle | None = None

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            # uvicorn's set-up (an h11 connection, the server's bookkeeping) is made only
            # for a connection that is let in: a refused one costs its accept, the 503
            # and its close (a flood of them is what a slowloris from one address is)
            self._args, self._kwargs = args, kwargs

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            peer = transport.get_extra_info("peername")
            address = str(peer[0]) if peer else "?"
            if open_total[0] >= total:
                self._refuse(transport, "max_connections",
                             f"the service holds {total} connections")  # fmt: skip
                return
            if counts[address] >= per_address:
                self._refuse(transport, "max_connections_per_address",
                             f"{address} holds {per_address} connections")  # fmt: skip
                return
            super().__init__(*self._args, **self._kwargs)
            self._set_up = True
            super().connection_made(transport)
            counts[address] += 1
            open_total[0] += 1
            self._counted = address
            self._arm(header_timeout_s, "request headers")

        def _refuse(self, transport: asyncio.Transport, setting: str, why: str) -> None:
            """The 503, then our end closed for writing: the request the client sends
            meanwhile is read and dropped (closing at once would reset the connection and
            lose the answer), and the connection closed after ``LINGER_S``."""
            why = f"{why} (setting {setting})"
            refusals.note(setting, why)
            self._refused = True
            transport.write(_raw_response(503, "Service Unavailable", why, 5))
            if transport.can_write_eof():
                transport.write_eof()
            asyncio.get_running_loop().call_later(LINGER_S, transport.close)

        def _arm(self, seconds: float, what: str) -> None:
            self._disarm()
            self._deadline = self.loop.call_later(seconds, self._expired, seconds, what)

        def _disarm(self) -> None:
            if self._deadline is not None:
                self._deadline.cancel()
                self._deadline = None

        def _expired(self, seconds: float, what: str) -> None:
            self._deadline = None
            if self.transport.is_closing():
                return
            waiting_headers = self.cycle is None or self.cycle.response_complete
            waiting_body = not waiting_headers and self.conn.their_state is h11.SEND_BODY
            if not (waiting_headers or waiting_body):
                return
            why = f"{what} not received within {seconds:g} s"
            log.warning("%s: %s: closed", self.client[0] if self.client else "?", why)
            if self.cycle is not None and not self.cycle.response_complete:
                self.cycle.disconnected = True
                self.cycle.message_event.set()
            cycle = self.cycle
            if cycle is None or cycle.response_complete or not cycle.response_started:
                self.transport.write(_raw_response(408, "Request Timeout", why, None))
            self._refused = True  # what more comes is dropped
            if self.transport.can_write_eof():
                self.transport.write_eof()
            self.loop.call_later(LINGER_S, self.transport.close)

        def handle_events(self) -> None:
            before = self.cycle
            super().handle_events()
            if self.cycle is not None and self.cycle is not before:  # headers complete
                if self.conn.their_state is h11.SEND_BODY:
                    self._arm(body_timeout_s, "the request body")
                else:
                    self._disarm()

        def data_received(self, data: bytes) -> None:
            if self._refused:
                return
            super().data_received(data)
            if (
                self._deadline is not None
                and self.cycle is not None
                and not self.cycle.response_complete
                and self.conn.their_state is not h11.SEND_BODY
            ):
                self._disarm()  # the body is complete

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing():
                self._arm(header_timeout_s, "request headers")

        def pause_writing(self) -> None:
            if self._set_up:  # a refused one writes its 503 only
                super().pause_writing()

        def resume_writing(self) -> None:
            if self._set_up:
                super().resume_writing()

        def connection_lost(self, exc: Exception | None) -> None:
            if not self._set_up:
                return  # refused before uvicorn's set-up: nothing of it to undo
            self._disarm()
            if self._counted is not None:
                counts[self._counted] -= 1
                if counts[self._counted] <= 0:
                    del counts[self._counted]
                open_total[0] -= 1
                self._counted = None
            super().connection_lost(exc)

    return GuardedH11Protocol


def protocol_for(settings: Any) -> type[H11Protocol]:
    """``guarded_protocol`` with the service's settings."""
    return guarded_protocol(
        header_timeout_s=settings.header_timeout_s,
        body_timeout_s=settings.body_timeout_s,
        per_address=settings.max_connections_per_address,
        total=settings.max_connections,
    )
