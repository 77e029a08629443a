"""Timing helpers shared by the benchmarks (run them as scripts: this folder is on sys.path)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from perception.segment.base import Segmenter


def median_ms(
    segmenter: Segmenter, frames: Sequence[NDArray[np.uint8]], n: int, warmup: int = 3
) -> float:
    """Median wall time of ``segment`` over ``n`` calls cycling through ``frames``, in ms."""
    for frame in frames[:warmup]:
        segmenter.segment(frame)
    times = []
    for k in range(n):
        start = time.perf_counter()
        segmenter.segment(frames[k % len(frames)])
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)
