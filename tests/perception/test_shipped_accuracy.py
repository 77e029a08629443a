"""An accuracy guard for the shipped knob model on the shared real labelled frames.

The whole pose pipeline (``evaluate_labelled`` with ``legoscope_config``, as
``benchmarks/bench_robust.py``'s "as recorded" row and ``bench_sweep.py`` measure it) on
``../shared/datasets/legoscope-studs``: the held-out split (``split_by_source(frames, 0.25,
seed 0)``: 16 frames of 9 source frames the model was not trained on) and all 65 labelled
frames. For each: how many frames with a labelled pair give a pair (found), the median
distance between the pair midpoint from the model's masks and from the labelled masks, and
the mean matched mask IoU.

Each bound is today's figure (the model of ``perception/models/MODEL_CARD.md``, sha256
``303dc0c3...``, measured with this test's code) plus a stated margin: one frame of the
found count (two of the 61 labelled pairs in all 65), 0.4 px of the median, 0.02-0.025 of
the IoU. The margins leave room for numeric drift between onnxruntime and OpenCV versions
(hundredths of a pixel) and are narrower than what a model gone wrong gives, measured with
the same code: its masks shifted 2 px sideways, held-out 2.64 px; eroded by 2 px, IoU
0.893; the classical segmenter, 11 of 16 found, 3.75 px, IoU 0.75; no masks, nothing
found. A better model moves the figures the other way: update them (and the card) with it.
``test_a_broken_model_fails_the_guard`` shows the check fails for two such models.
Runtime: about 5 s.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from perception.evaluate import LabelledReport, evaluate_labelled, legoscope_config
from perception.labels import LabelledFrame, list_labelled, split_by_source
from perception.segment.base import Image, Mask
from perception.segment.onnx_model import OnnxKnobSegmenter


@dataclass(frozen=True)
class Guard:
    """Today's figures on one set of frames, and the margins a reading may lose."""

    frames: int
    labelled_pairs: int
    found: int
    found_margin: int
    median_px: float
    median_margin_px: float
    iou: float
    iou_margin: float


GUARDS = {
    "held-out": Guard(16, 16, 16, 1, 2.143, 0.4, 0.924, 0.02),
    "all 65": Guard(65, 61, 61, 2, 1.973, 0.4, 0.902, 0.025),
}


def frames_of(datasets: Path, which: str) -> list[LabelledFrame]:
    frames = list_labelled(datasets / "legoscope-studs")
    if which == "held-out":
        frames = split_by_source(frames, 0.25, 0)[1]
    assert len(frames) == GUARDS[which].frames  # the data set and split that were measured
    return frames


def check(report: LabelledReport, guard: Guard) -> None:
    """``report`` within ``guard``'s figures and margins."""
    assert report.frames_with_labelled_pair == guard.labelled_pairs
    found = sum(r.midpoint_error_px is not None for r in report.frames)
    median = report.median_midpoint_error_px
    figures = f"found {found}/{guard.labelled_pairs}, median {median} px, IoU {report.mean_iou}"
    assert found >= guard.found - guard.found_margin, figures
    assert median is not None, figures
    assert median <= guard.median_px + guard.median_margin_px, figures
    assert report.mean_iou >= guard.iou - guard.iou_margin, figures


@pytest.mark.parametrize("which", list(GUARDS))
def test_the_shipped_model_keeps_its_accuracy_on_the_real_frames(
    datasets: Path, which: str
) -> None:
    studs = datasets / "legoscope-studs"
    segmenter = OnnxKnobSegmenter(threads=1)
    report = evaluate_labelled(studs, segmenter, legoscope_config(), frames_of(datasets, which))
    check(report, GUARDS[which])


class Broken:
    """The shipped model gone wrong: no masks at all, or its masks ``shift`` px sideways."""

    def __init__(self, shift: int | None) -> None:
        self.inner, self.shift = OnnxKnobSegmenter(threads=1), shift

    def segment(self, image: Image) -> list[Mask]:
        if self.shift is None:
            return []
        return [np.roll(m, self.shift, axis=1) for m in self.inner.segment(image)]


@pytest.mark.parametrize("shift", [None, 3])
def test_a_broken_model_fails_the_guard(datasets: Path, shift: int | None) -> None:
    """The guard can fail: no masks, or masks 3 px off (held-out median 3.21 px)."""
    studs = datasets / "legoscope-studs"
    frames = frames_of(datasets, "held-out")
    report = evaluate_labelled(studs, Broken(shift), legoscope_config(), frames)
    with pytest.raises(AssertionError):
        check(report, GUARDS["held-out"])
