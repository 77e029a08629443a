"""The live view's MJPEG parts, made once for every viewer.

One producer task per app captures, annotates and encodes a frame each ``period_s`` while
at least one ``camera.mjpg`` stream is open, and every stream sends the newest part: the
camera, the perception overlay and the JPEG encoder work at the stream rate whatever the
number of viewers, so watching does not take the executor's CPU (``docs/security.md``).
A viewer that falls behind skips to the newest part rather than queueing old ones.

``viewers`` counts the streams being sent: the feed is the ``api.streams.Counter`` of their
``CountedStreamingResponse``, so a viewer who goes mid-send is counted out at once (and the
producer stops with the last one).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from typing import Protocol

from starlette.concurrency import run_in_threadpool

from drivers.errors import DeviceError

Source = Callable[[], bytes]
"""One encoded part (a frame and its headers), called in a worker thread."""

WAIT_S = 1.0
"""How often a waiting viewer looks whether the service is closing."""


class Closing(Protocol):
    def is_set(self) -> bool: ...


class FrameFeed:
    """Parts of one live view for many viewers (see the module docstring)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.viewers = 0
        self.produced = 0
        """Parts made since the feed was created (what the viewers share)."""
        self._part: bytes | None = None
        self._ended = False
        self._cond = asyncio.Condition()
        self._task: asyncio.Task[None] | None = None

    async def _produce(self, source: Source) -> None:
        try:
            while self.viewers > 0:
                try:
                    part = await run_in_threadpool(source)
                except DeviceError:
                    part = None
                async with self._cond:
                    if part is None:
                        self._ended = True  # the camera is gone: every stream ends
                    else:
                        self._part, self.produced = part, self.produced + 1
                    self._cond.notify_all()
                if part is None:
                    return
                await asyncio.sleep(self.period_s)
        finally:
            self._task = None

    def open(self) -> None:
        """A viewer's stream starts being sent."""
        self.viewers += 1

    def close(self) -> None:
        """A viewer's stream ended, however it did."""
        self.viewers -= 1

    def _newer(self, seen: int) -> Callable[[], bool]:
        return lambda: self.produced > seen or self._ended

    async def parts(self, source: Source, closing: Closing) -> AsyncIterator[bytes]:
        """The newest part each time one is made, until ``closing``, the camera is lost or
        the client goes (counted by the response that sends them: ``open``, ``close``)."""
        if self._task is None:
            self._ended = False
            self._task = asyncio.get_running_loop().create_task(self._produce(source))
        seen = self.produced - 1 if self._part is not None else self.produced
        while not closing.is_set():
            async with self._cond:
                try:
                    await asyncio.wait_for(self._cond.wait_for(self._newer(seen)), WAIT_S)
                except TimeoutError:
                    continue
                if self.produced <= seen or self._part is None:
                    return  # ended
                part, seen = self._part, self.produced
            yield part
