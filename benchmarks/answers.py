"""The attackers' side of the refusal benchmarks: what each refused or closed connection
answered (``bench_hostile.py``'s slowloris, ``bench_refusal.py``)."""

from __future__ import annotations

import selectors
import socket
from collections.abc import Iterator


def answered(sel: selectors.BaseSelector, timeout: float) -> Iterator[bytes]:
    """The first bytes of each connection in ``sel`` that answered within ``timeout`` (b"" for
    one reset or closed without a word), each unregistered and closed once read."""
    for key, _ in sel.select(timeout):
        conn = key.fileobj
        assert isinstance(conn, socket.socket)
        try:
            got = conn.recv(4096)
        except BlockingIOError:
            continue
        except OSError:
            got = b""
        sel.unregister(conn)
        conn.close()
        yield got
