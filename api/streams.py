"""Streaming responses counted for as long as they are being sent (the caps on SSE and
MJPEG streams, ``docs/security.md``).

A count kept by the stream's async generator (``+1`` on start, ``-1`` in its ``finally``)
is given back only when the generator is closed: after a client goes mid-send, Starlette
leaves it suspended, and its ``finally`` runs whenever the event loop's finaliser gets to
it (later still if a reference cycle holds it). ``CountedStreamingResponse`` counts the
response itself instead: ``open`` when Starlette starts sending it, ``close`` in a
``finally`` around the whole send, however it ends (the stream finished, the client gone,
the task cancelled), and the body's generator closed there too, so that what it holds (a
hub subscription, a viewer's place) is let go of at once.
"""

from __future__ import annotations

import contextlib
from typing import Any, Protocol

from starlette.types import Receive, Scope, Send

from api._fastapi import StreamingResponse


class Counter(Protocol):
    """What counts the open streams of one kind."""

    def open(self) -> None: ...

    def close(self) -> None: ...


class OpenStreams:
    """A plain count of open streams (``count``)."""

    def __init__(self) -> None:
        self.count = 0

    def open(self) -> None:
        self.count += 1

    def close(self) -> None:
        self.count -= 1


class CountedStreamingResponse(StreamingResponse):
    """A ``StreamingResponse`` counted in ``counter`` while it is being sent."""

    def __init__(self, content: Any, counter: Counter, **kwargs: Any) -> None:
        super().__init__(content, **kwargs)
        self.counter = counter

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        self.counter.open()
        try:
            await super().__call__(scope, receive, send)
        finally:
            self.counter.close()
            aclose = getattr(self.body_iterator, "aclose", None)
            if aclose is not None:
                with contextlib.suppress(Exception):
                    await aclose()
