"""Slow and many clients: uvicorn's HTTP/1.1 protocol (h11) with deadlines and connection
caps, so that half-sent requests from one address cannot hold the service.

uvicorn has no deadline for receiving a request (its keep-alive timer is cancelled by any
byte, so a header line every few seconds holds a connection for good) and no cap per
client. ``Guard`` holds one server's counts: ``guard.protocol`` is the protocol class to
serve with (``http=`` of ``uvicorn.Config``) and ``guard.listener(sock)`` the listening
socket to serve on (``sockets=`` of ``uvicorn.Server.run``):

- **Headers deadline.** A connection's request headers must be complete within
  ``header_timeout_s`` of its opening (or of the previous response's end, on a kept-alive
  connection): else a 408 and the connection closed.
- **Body deadline.** A request's body must be complete within ``body_timeout_s`` of its
  headers: else a 408 and closed (the handler sees a disconnect).
- **Caps.** At most ``per_address`` open connections from one address and ``total`` in
  all (below the process's descriptor limit: ``accept`` never fails for want of one): a
  connection past either gets a 503 at once, naming the setting, and is closed. Open
  streams (SSE, MJPEG) count: they are connections.

**Refused at the accept.** A flood of refused connections is what a slowloris from one
address becomes once its cap is reached, so refusing one must cost little. The listener's
``accept`` (asyncio's accept loop calls it) counts a connection in, or refuses it there: the
503 written on the bare socket, its writing end shut, the socket closed a second later with
whatever the client sent meanwhile read and dropped (closing with unread data would reset
the connection and could lose the answer), every refused one of that second closed by one
timer. A refused connection thus never gets asyncio's transport, its task, its selector
registration or a protocol. After a refusal, once no more connections wait, the listener is
unwatched for ``FLOOD_PAUSE_S``: a flood's connections are then taken a batch a turn of the
event loop, not a turn each. At 350 refusals a second that is about 130 µs of the service's
CPU a refusal, 210 µs without the pause and 340 µs refused by the protocol
(``benchmarks/bench_refusal.py``, docs/security.md). The protocol checks the caps too for a
connection that did not come through the listener (an event loop that accepts by itself,
as uvloop does), and refuses it through its transport.
"""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import resource
import socket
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
FLOOD_PAUSE_S = 0.02
"""After refusing, once no more connections wait, the listener is not watched for this
long: a flood's connections are then accepted (and refused) together, a turn of the event
loop for many, not one each; a connection let in meanwhile waits this long at most."""
REFUSALS_A_CALL = 64
"""At most this many connections refused by one ``accept`` call before it hands the event
loop back (a flood cannot hold the loop: the listener stays readable, the rest wait for
the loop's next turn)."""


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


class Guard:
    """The connection caps and deadlines of one server: its counts, its protocol class
    (``protocol``) and its listening sockets (``listener``)."""

    def __init__(
        self, *, header_timeout_s: float, body_timeout_s: float, per_address: int, total: int
    ) -> None:
        limit = descriptor_limit() - DESCRIPTOR_RESERVE
        if total > limit:
            log.warning("max_connections %d is over the descriptor limit less %d: %d used",
                        total, DESCRIPTOR_RESERVE, limit)  # fmt: skip
            total = max(1, limit)
        self.per_address, self.total = per_address, total
        self.counts: Counter[str] = Counter()
        """Open connections by address (let in: counted at the accept or by the protocol)."""
        self.open_total = 0
        self.accepted: Counter[str] = Counter()
        """Connections the listener let in whose protocol has not taken them up yet."""
        self.refusals = _RefusalLog()
        self.lingering: collections.deque[tuple[float, socket.socket]] = collections.deque()
        """Refused sockets and when to close them, oldest first."""
        self.linger_max = max(0, limit - total)
        """Refused sockets held at most (the descriptors the connections leave): past it a
        refused one is closed at once."""
        self._sweep: asyncio.TimerHandle | None = None
        self.protocol = _protocol_class(self, header_timeout_s, body_timeout_s)

    def listener(self, sock: socket.socket, flood_pause_s: float = FLOOD_PAUSE_S) -> socket.socket:
        """``sock`` (listening, bound) as the guard's listener: the same socket, whose
        ``accept`` refuses past the caps (``sock`` itself is detached: use the result)."""
        out = _Listener(sock.family, sock.type, sock.proto, fileno=sock.detach())
        out.guard = self
        out.flood_pause_s = flood_pause_s
        return out

    def admit(self, address: str) -> tuple[str, str] | None:
        """Count a connection from ``address`` in; or the setting and the reason that refuse
        it."""
        if self.open_total >= self.total:
            return "max_connections", f"the service holds {self.total} connections"
        if self.counts[address] >= self.per_address:
            return (
                "max_connections_per_address",
                f"{address} holds {self.per_address} connections",
            )
        self.counts[address] += 1
        self.open_total += 1
        return None

    def release(self, address: str) -> None:
        self.counts[address] -= 1
        if self.counts[address] <= 0:
            del self.counts[address]
        self.open_total -= 1

    def refusal(self, setting: str, why: str) -> bytes:
        """The 503 of a connection refused by ``setting`` (noted in the log)."""
        why = f"{why} (setting {setting})"
        self.refusals.note(setting, why)
        return _raw_response(503, "Service Unavailable", why, 5)

    def refuse_socket(self, conn: socket.socket, answer: bytes) -> None:
        """The listener's refusal: the 503 on the bare socket, its writing end shut, and
        the socket closed after ``LINGER_S`` by the sweep (at once when ``linger_max`` are
        held already)."""
        try:
            conn.send(answer, socket.MSG_DONTWAIT)
            conn.shutdown(socket.SHUT_WR)
        except OSError:
            conn.close()
            return
        if len(self.lingering) >= self.linger_max:
            _drain_and_close(conn)
            return
        self.lingering.append((time.monotonic() + LINGER_S, conn))
        if self._sweep is None:
            self._sweep = asyncio.get_running_loop().call_later(LINGER_S, self._close_lingering)

    def _close_lingering(self) -> None:
        now = time.monotonic()
        held = self.lingering
        while held and held[0][0] <= now:
            _drain_and_close(held.popleft()[1])
        self._sweep = None
        if held:
            self._sweep = asyncio.get_running_loop().call_later(
                max(held[0][0] - now, 0.05), self._close_lingering
            )

    def close(self) -> None:
        """Close the refused sockets still held (the server's end)."""
        if self._sweep is not None:
            self._sweep.cancel()
            self._sweep = None
        while self.lingering:
            _drain_and_close(self.lingering.popleft()[1])


def _drain_and_close(conn: socket.socket) -> None:
    """Read what the client sent (so that the close is a FIN, not a reset), then close."""
    try:
        while conn.recv(65536, socket.MSG_DONTWAIT):
            pass
    except OSError:
        pass
    conn.close()


class _Listener(socket.socket):
    """A listening socket whose ``accept`` returns only the connections its guard lets in,
    refusing the others itself (see the module's docstring)."""

    guard: Guard
    flood_pause_s: float = FLOOD_PAUSE_S
    _refusing = False
    """A connection was refused since the listener last paused."""

    def accept(self) -> tuple[socket.socket, Any]:
        guard = self.guard
        for _ in range(REFUSALS_A_CALL):
            try:
                fd, addr = self._accept()  # type: ignore[attr-defined]
            except BlockingIOError:
                if self._refusing:  # a flood: the next ones taken together
                    self._refusing = False
                    self._pause()
                raise
            conn = socket.socket(self.family, self.type, self.proto, fileno=fd)
            address = str(addr[0]) if isinstance(addr, tuple) else "?"
            refused = guard.admit(address)
            if refused is None:
                guard.accepted[address] += 1
                return conn, addr
            guard.refuse_socket(conn, guard.refusal(*refused))
            self._refusing = True
        raise BlockingIOError  # the loop's next turn takes up the rest

    def _pause(self) -> None:
        """The event loop stops watching this socket for ``flood_pause_s``, then watches it
        again with its own accept callback. Only on asyncio's selector loops (the
        callback is read from the selector's key); elsewhere, nothing."""
        if self.flood_pause_s <= 0:
            return
        loop = asyncio.get_running_loop()
        fd = self.fileno()
        try:
            handle = loop._selector.get_key(fd).data[0]  # type: ignore[attr-defined]
            callback, args = handle._callback, handle._args
        except (AttributeError, KeyError, ValueError, IndexError, TypeError):
            return
        if callback is None or handle.cancelled():
            return
        loop.remove_reader(fd)
        loop.call_later(self.flood_pause_s, self._resume, loop, callback, args)

    def _resume(self, loop: asyncio.AbstractEventLoop, callback: Any, args: Any) -> None:
        if self.fileno() >= 0 and not loop.is_closed():  # not closed meanwhile (shut down)
            loop.add_reader(self.fileno(), callback, *args)


def _protocol_class(
    guard: Guard, header_timeout_s: float, body_timeout_s: float
) -> type[H11Protocol]:
    """The protocol class of ``guard``'s server."""

    class GuardedH11Protocol(H11Protocol):
        _counted: str | None = None
        _refused = False
        _set_up = False
        _deadline: asyncio.TimerHandle | None = None

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            # uvicorn's set-up (an h11 connection, the server's bookkeeping) is made only
            # for a connection that is let in
            self._args, self._kwargs = args, kwargs

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            peer = transport.get_extra_info("peername")
            address = str(peer[0]) if isinstance(peer, tuple) else "?"
            if guard.accepted[address] > 0:  # counted in by the listener
                guard.accepted[address] -= 1
                if guard.accepted[address] <= 0:
                    del guard.accepted[address]
            elif (refused := guard.admit(address)) is not None:
                self._refuse(transport, guard.refusal(*refused))
                return
            super().__init__(*self._args, **self._kwargs)
            self._set_up = True
            self._counted = address
            super().connection_made(transport)
            self._arm(header_timeout_s, "request headers")

        def _refuse(self, transport: asyncio.Transport, answer: bytes) -> None:
            """The 503 through the transport (a connection the listener did not see), then
            our end closed for writing: the request the client sends meanwhile is read and
            dropped, and the connection closed after ``LINGER_S``."""
            self._refused = True
            transport.write(answer)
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
                guard.release(self._counted)
                self._counted = None
            super().connection_lost(exc)

    return GuardedH11Protocol


def guard_for(settings: Any) -> Guard:
    """The ``Guard`` of a server with the service's settings."""
    return Guard(
        header_timeout_s=settings.header_timeout_s,
        body_timeout_s=settings.body_timeout_s,
        per_address=settings.max_connections_per_address,
        total=settings.max_connections,
    )
