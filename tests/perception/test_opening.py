"""The tool's opening measured from frames of different views (``measure_opening``): on the
simulator's other-cell recording it is the simulated tool's own, which the frames never
show on its own."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from eif_exec.core.errors import PerceptionError
from perception.metrics import mask_iou
from perception.opening import measure_opening
from sim.eif_render import simulated_opening
from sim.experiments.new_look import camera, write_recording


def test_the_opening_measured_from_a_few_frames_is_the_tools(tmp_path: Path) -> None:
    write_recording(tmp_path, 6)
    images = [
        np.asarray(cv2.imread(str(p)), np.uint8) for p in sorted((tmp_path / "images").iterdir())
    ]
    truth = simulated_opening(camera())
    assert mask_iou(measure_opening(images), truth) > 0.9
    with pytest.raises(PerceptionError, match="4 frames or more"):
        measure_opening(images[:3])
    with pytest.raises(PerceptionError, match="nothing changes"):
        measure_opening([images[0]] * 5)
    with pytest.raises(PerceptionError, match="one size"):
        measure_opening([*images[:4], images[0][:100]])
