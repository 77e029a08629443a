"""An HTTP peer that misbehaves on purpose (slow, silent, garbage, half-closing), for the
camera drivers' deadline tests; raw asyncio streams on the test's loop thread."""

from __future__ import annotations

import asyncio
import itertools
import random

import cv2

from . import counter_image

JPEG = bytes(cv2.imencode(".jpg", counter_image(5))[1])

PEER_TIMEOUT_S = 1.0
"""The capture timeout against misbehaving peers."""
TRICKLE_S = 0.25
"""A slow peer's pause between bytes: well inside the per-read timeout, so only a deadline
on the whole request ends the capture."""
PEER_LIFETIME_S = 30.0
"""A misbehaving connection gives up by itself after this long (the test has failed by then)."""


def returned_in_time(elapsed_s: float, timeout_s: float) -> bool:
    """Generous for a loaded machine: the point is that the call returns at all."""
    return elapsed_s <= 3 * timeout_s + 1.0


def _good_answer() -> bytes:
    head = (
        "HTTP/1.1 200 OK\r\nContent-Type: image/jpeg\r\n"
        f"Content-Length: {len(JPEG)}\r\nConnection: close\r\n\r\n"
    )
    return head.encode() + JPEG


class MisbehavingCamera:
    """An HTTP peer (raw asyncio streams, on the test's loop): each connection's request
    gets the next behaviour of ``modes`` (``good`` once the list runs out)."""

    def __init__(self, modes: list[str]) -> None:
        self.modes = list(modes)
        self.url = ""
        self.hung_up_on: list[str] = []  # the modes whose connection the camera closed
        self._server: asyncio.Server | None = None
        self._writers: list[asyncio.StreamWriter] = []
        self._closed = asyncio.Condition()

    async def start(self) -> str:
        self._server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
        port = self._server.sockets[0].getsockname()[1]
        return f"http://127.0.0.1:{port}/snapshot.jpg"

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers.append(writer)
        try:
            await reader.readuntil(b"\r\n\r\n")
            mode = self.modes.pop(0) if self.modes else "good"
            behave = asyncio.ensure_future(self._behave(mode, writer))
            gone = asyncio.ensure_future(reader.read())  # b"": the client closed its side
            done, _ = await asyncio.wait(
                {behave, gone}, timeout=PEER_LIFETIME_S, return_when=asyncio.FIRST_COMPLETED
            )
            if gone in done and behave not in done:
                async with self._closed:
                    self.hung_up_on.append(mode)
                    self._closed.notify_all()
            for task in (behave, gone):
                task.cancel()
            await asyncio.gather(behave, gone, return_exceptions=True)
        except (asyncio.IncompleteReadError, ConnectionError):
            pass
        finally:
            writer.close()

    async def _behave(self, mode: str, w: asyncio.StreamWriter) -> None:
        good = _good_answer()
        head, body = good[: good.index(b"\r\n\r\n") + 4], good[good.index(b"\r\n\r\n") + 4 :]
        if mode == "good":
            w.write(good)
            await w.drain()
            w.close()
            await asyncio.sleep(PEER_LIFETIME_S)  # the client's EOF ends the handler
        elif mode == "slow headers":  # a byte per TRICKLE_S, headers that never end
            for byte in itertools.chain(head[:-2], itertools.repeat(ord("a"))):
                w.write(bytes([byte]))
                await w.drain()
                await asyncio.sleep(TRICKLE_S)
        elif mode == "slow body":
            w.write(head)
            for byte in body:
                w.write(bytes([byte]))
                await w.drain()
                await asyncio.sleep(TRICKLE_S)
        elif mode == "silent":
            await asyncio.sleep(PEER_LIFETIME_S)
        elif mode == "garbage":  # random bytes, then a blank line: not an HTTP answer
            w.write(random.Random(13).randbytes(200) + b"\r\n\r\n")
            await w.drain()
            await asyncio.sleep(PEER_LIFETIME_S)
        elif mode == "wrong protocol":  # an SSH server's banner, then it waits for us
            w.write(b"SSH-2.0-OpenSSH_9.6\r\n")
            await w.drain()
            await asyncio.sleep(PEER_LIFETIME_S)
        elif mode in ("half-closed mid-headers", "half-closed mid-body"):
            w.write(good[: len(head) // 2] if mode.endswith("headers") else head + body[:100])
            w.write_eof()  # our write side only: the connection stays open for reading
            await asyncio.sleep(PEER_LIFETIME_S)
        else:
            raise AssertionError(mode)

    async def wait_hung_up_on(self, mode: str) -> None:
        async with self._closed:
            await self._closed.wait_for(lambda: mode in self.hung_up_on)

    async def stop(self) -> None:
        if self._server is not None:
            self._server.close()
        for w in self._writers:
            w.transport.abort()
        await asyncio.sleep(0.01)
