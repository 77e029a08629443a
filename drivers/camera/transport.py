"""An httpx transport with one deadline per request: connect, headers and body together.

httpx's timeouts bound each socket operation, not the request: a server that sends its
headers a byte at a time, each byte inside the read timeout, holds a request for as long
as it likes. ``DeadlineTransport`` runs httpcore's connection pool (the one httpx's own
transport runs) on a network backend whose every connect, read and write is given at most
the time left before the deadline of the request in progress (``DeadlineTransport.deadline``,
set by the caller around each request), and fails at once once it has passed. So a request
ends within its deadline plus one scheduling slice, on the caller's thread: no worker
thread to cancel, and the connection that missed it is closed by httpcore as it unwinds
(an unfinished HTTP/1.1 exchange is never returned to the pool).

Errors come out as httpcore's (``httpcore.TimeoutException``, ``NetworkError``,
``ProtocolError``); the deadline's own expiry is a ``ReadTimeout``/``WriteTimeout``/
``ConnectTimeout`` like the socket's. Not covered: name resolution (the system
resolver's own timeouts; give cameras an IP address) and, for a host name with several
addresses, each connection attempt gets the time left anew.
"""

from __future__ import annotations

import ssl
import typing
from collections.abc import Iterable, Iterator

import httpcore
import httpx

from drivers.deadline import Deadline

SocketOption = (
    tuple[int, int, int] | tuple[int, int, bytes | bytearray] | tuple[int, int, None, int]
)


class _Stream(httpcore.NetworkStream):
    """A connection whose operations are capped at the owning transport's deadline."""

    def __init__(self, inner: httpcore.NetworkStream, owner: DeadlineTransport) -> None:
        self._inner = inner
        self._owner = owner

    def read(self, max_bytes: int, timeout: float | None = None) -> bytes:
        return self._inner.read(max_bytes, self._owner.cap(timeout, httpcore.ReadTimeout))

    def write(self, buffer: bytes, timeout: float | None = None) -> None:
        self._inner.write(buffer, self._owner.cap(timeout, httpcore.WriteTimeout))

    def close(self) -> None:
        self._inner.close()

    def start_tls(
        self,
        ssl_context: ssl.SSLContext,
        server_hostname: str | None = None,
        timeout: float | None = None,
    ) -> httpcore.NetworkStream:
        capped = self._owner.cap(timeout, httpcore.ConnectTimeout)
        return _Stream(self._inner.start_tls(ssl_context, server_hostname, capped), self._owner)

    def get_extra_info(self, info: str) -> typing.Any:
        return self._inner.get_extra_info(info)


class _Backend(httpcore.NetworkBackend):
    def __init__(self, owner: DeadlineTransport) -> None:
        self._inner = httpcore.SyncBackend()
        self._owner = owner

    def connect_tcp(
        self,
        host: str,
        port: int,
        timeout: float | None = None,
        local_address: str | None = None,
        socket_options: Iterable[SocketOption] | None = None,
    ) -> httpcore.NetworkStream:
        capped = self._owner.cap(timeout, httpcore.ConnectTimeout)
        inner = self._inner.connect_tcp(host, port, capped, local_address, socket_options)
        return _Stream(inner, self._owner)

    def sleep(self, seconds: float) -> None:
        self._inner.sleep(seconds)


class _ResponseStream(httpx.SyncByteStream):
    def __init__(self, inner: Iterable[bytes]) -> None:
        self._inner = inner

    def __iter__(self) -> Iterator[bytes]:
        yield from self._inner

    def close(self) -> None:
        close = getattr(self._inner, "close", None)
        if close is not None:
            close()


class DeadlineTransport(httpx.BaseTransport):
    """Plain HTTP/1.1 over httpcore, every socket operation capped at ``deadline``
    (``None``: only the per-operation timeouts). Requests are expected one at a time (the
    deadline belongs to the transport, not to a request), as the camera serialises them."""

    def __init__(self) -> None:
        self.deadline: Deadline | None = None
        self._pool = httpcore.ConnectionPool(network_backend=_Backend(self), max_connections=1)

    def cap(self, timeout: float | None, expired: type[httpcore.TimeoutException]) -> float | None:
        """``timeout`` shortened to the deadline's time left; ``expired`` raised once the
        deadline has passed (a zero socket timeout would mean non-blocking, not expired)."""
        deadline = self.deadline
        if deadline is None:
            return timeout
        capped = deadline.cap(timeout)
        if capped <= 0:
            raise expired(f"deadline of {deadline.limit_s:g} s passed")
        return capped

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        assert isinstance(request.stream, httpx.SyncByteStream)
        core_request = httpcore.Request(
            method=request.method,
            url=httpcore.URL(
                scheme=request.url.raw_scheme,
                host=request.url.raw_host,
                port=request.url.port,
                target=request.url.raw_path,
            ),
            headers=request.headers.raw,
            content=request.stream,
            extensions=request.extensions,
        )
        response = self._pool.handle_request(core_request)
        assert isinstance(response.stream, Iterable)
        return httpx.Response(
            status_code=response.status,
            headers=response.headers,
            stream=_ResponseStream(response.stream),
            extensions=response.extensions,
        )

    def close(self) -> None:
        self._pool.close()
