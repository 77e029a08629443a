"""The segmenter interface shared by every backend."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray

Image = NDArray[np.uint8]
"""A BGR frame, H x W x 3, as OpenCV reads it."""
Mask = NDArray[np.bool_]
"""One knob's instance mask, H x W, at the frame's resolution."""


class Segmenter(Protocol):
    """Finds the knobs in a frame."""

    def segment(self, image: Image) -> list[Mask]:
        """Instance masks of the knob tops visible in ``image`` (any order, maybe none)."""
        ...
