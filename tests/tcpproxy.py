"""A TCP proxy on loopback in front of a simulated device's port, for fault tests: the
subclass decides what becomes of each chunk either way (a link gone silent, a peer that
answers garbage), the connections stay open."""

from __future__ import annotations

import asyncio
import contextlib


class TcpProxy:
    """Listens on an ephemeral loopback port (``start`` returns it) and pipes each client to
    its own connection to ``upstream_port``; ``stop`` aborts every connection."""

    def __init__(self, upstream_port: int) -> None:
        self.upstream_port = upstream_port
        self._writers: list[asyncio.StreamWriter] = []

    async def start(self) -> int:
        self._server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
        port: int = self._server.sockets[0].getsockname()[1]
        return port

    async def stop(self) -> None:
        self._server.close()
        for w in self._writers:
            w.transport.abort()
        await self._server.wait_closed()
        await asyncio.sleep(0.01)

    def upstream(
        self, data: bytes, client: asyncio.StreamWriter, server: asyncio.StreamWriter
    ) -> None:
        """A chunk from the client: to the server (``client`` for an answer of the proxy's)."""
        server.write(data)

    def downstream(self, data: bytes, client: asyncio.StreamWriter) -> None:
        """A chunk from the server: to the client."""
        client.write(data)

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream_port)
        self._writers += [writer, up_writer]

        async def down() -> None:
            while data := await up_reader.read(4096):
                self.downstream(data, writer)

        task = asyncio.ensure_future(down())
        try:
            while data := await reader.read(4096):
                self.upstream(data, writer, up_writer)
        except ConnectionError:
            pass
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await task
            for w in (writer, up_writer):
                w.close()
