"""The live view's MJPEG parts, made once for every viewer.

One producer task per app captures, annotates and encodes a frame each ``period_s`` while
at least one ``camera.mjpg`` stream is open, and every stream sends the newest part: the
camera, the perception overlay and the JPEG encoder work at the stream rate whatever the
number of viewers, so watching does not take the executor's CPU (``docs/security.md``).
A viewer that falls behind skips to the newest part rather than queueing old ones; the
waiting viewers share one future a part, so a part wakes them all at once. The producer
looks at ``closing`` once a period and wakes them when it stops.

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
        self._next: asyncio.Future[None] | None = None
        """Done when the next part is made or the feed ends: every waiting viewer awaits
        this one future (a condition would wake each through its lock, a timeout each)."""
        self._task: asyncio.Task[None] | None = None

    def _wake(self) -> None:
        waiters, self._next = self._next, None
        if waiters is not None and not waiters.done():
            waiters.set_result(None)

    async def _produce(self, source: Source, closing: Closing) -> None:
        try:
            while self.viewers > 0 and not closing.is_set():
                try:
                    part = await run_in_threadpool(source)
                except DeviceError:
                    part = None
                if part is None:
                    self._ended = True  # the camera is gone: every stream ends
                else:
                    self._part, self.produced = part, self.produced + 1
                self._wake()
                if part is None:
                    return
                await asyncio.sleep(self.period_s)
        finally:
            self._task = None
            self._wake()  # closing: the waiting viewers look and end

    def open(self) -> None:
        """A viewer's stream starts being sent."""
        self.viewers += 1

    def close(self) -> None:
        """A viewer's stream ended, however it did."""
        self.viewers -= 1

    async def parts(self, source: Source, closing: Closing) -> AsyncIterator[bytes]:
        """The newest part each time one is made, until ``closing``, the camera is lost or
        the client goes (counted by the response that sends them: ``open``, ``close``)."""
        if self._task is None:
            self._ended = False
            self._task = asyncio.get_running_loop().create_task(self._produce(source, closing))
        seen = self.produced - 1 if self._part is not None else self.produced
        while not closing.is_set() and not self._ended:
            if self.produced > seen and self._part is not None:
                seen = self.produced
                yield self._part
                continue
            if self._task is None:
                return  # the producer stopped (closing) between two looks
            if self._next is None:
                self._next = asyncio.get_running_loop().create_future()
            # shielded: a viewer who goes cancels its own wait, not the others'
            await asyncio.shield(self._next)
