"""``Deadline``: one point in time by which a whole operation must be done.

A socket timeout bounds one read; a peer that sends a byte just before each timeout keeps
a loop of reads alive forever. So the drivers take one ``Deadline`` per operation (a
capture, a request, a handshake, a reply line) and give every blocking step inside it the
time that is left (``left``, or ``cap`` of the step's own timeout), so the operation as a
whole ends by ``limit_s`` seconds after it began, however the peer paces its bytes.
"""

from __future__ import annotations

import time


class Deadline:
    """``limit_s`` seconds from now on the monotonic clock."""

    __slots__ = ("at", "limit_s")

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        self.at = time.monotonic() + limit_s

    def left(self) -> float:
        """Seconds until the deadline, 0 once it has passed."""
        return max(self.at - time.monotonic(), 0.0)

    @property
    def expired(self) -> bool:
        return time.monotonic() >= self.at

    def cap(self, timeout_s: float | None) -> float:
        """A step's own timeout (``None``: none), shortened to the time left."""
        left = self.left()
        return left if timeout_s is None else min(timeout_s, left)
