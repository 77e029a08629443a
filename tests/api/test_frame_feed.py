"""The MJPEG feed's viewers wait on one shared future a part (``api/frame_feed.py``): a
part wakes every viewer, a viewer who goes (its task cancelled mid-wait) leaves the others
streaming, and closing ends every stream."""

from __future__ import annotations

import asyncio
import threading

from api.frame_feed import FrameFeed

VIEWERS = 5
PARTS = 6
HANG_GUARD_S = 60.0


class _Closing:
    def __init__(self) -> None:
        self.flag = threading.Event()

    def is_set(self) -> bool:
        return self.flag.is_set()


async def _view(feed: FrameFeed, closing: _Closing, got: list[bytes], made: list[int]) -> None:
    def source() -> bytes:
        made[0] += 1
        return b"part %d" % made[0]

    feed.open()
    try:
        async for part in feed.parts(source, closing):
            got.append(part)
    finally:
        feed.close()


def test_a_viewer_who_goes_leaves_the_others_streaming_and_closing_ends_all() -> None:
    async def run() -> tuple[list[list[bytes]], int, int, int]:
        feed, closing, made = FrameFeed(0.01), _Closing(), [0]
        got: list[list[bytes]] = [[] for _ in range(VIEWERS)]
        leaver: list[bytes] = []
        tasks = [asyncio.create_task(_view(feed, closing, g, made)) for g in got]
        gone = asyncio.create_task(_view(feed, closing, leaver, made))
        while len(leaver) < 2:
            await asyncio.sleep(0.005)
        gone.cancel()  # mid-wait: the shared future must not be cancelled with it
        left_at, had = made[0], len(leaver)
        while min(len(g) for g in got) < PARTS + 2 or made[0] < left_at + PARTS:
            await asyncio.sleep(0.005)
        closing.flag.set()
        await asyncio.gather(*tasks)  # every stream ends by itself
        assert len(leaver) == had  # nothing sent after it went
        return got, had, made[0], feed.viewers

    got, had, made, viewers = asyncio.run(asyncio.wait_for(run(), HANG_GUARD_S))
    assert had >= 2
    assert viewers == 0
    for parts in got:
        # each viewer saw the parts made after the leaver went, in order, none twice
        numbers = [int(p.split()[1]) for p in parts]
        assert numbers == sorted(set(numbers))
        assert numbers[-1] >= made - 1
    # one source call a part, whoever reads it
    assert made <= max(len(g) for g in got) + 2
