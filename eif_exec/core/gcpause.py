"""Pausing the cyclic garbage collector around bulk, acyclic allocation.

Parsing and compiling a plan allocates hundreds of thousands of small containers and no
reference cycles; each generation-2 collection triggered meanwhile walks the whole heap,
which made a 10k-brick plan several times slower (see docs/performance-history.md). Reference
counting still frees everything as usual while the collector is paused.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager

PAUSE = True
"""Set to False to leave the collector running (the benchmark measures both)."""


@contextmanager
def paused_gc() -> Iterator[None]:
    """Disable the cyclic collector inside the block, restoring its previous state after."""
    if not PAUSE:
        yield
        return
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
