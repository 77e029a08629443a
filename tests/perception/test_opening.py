"""The tool's opening measured from frames of different views (``measure_opening``): on the
simulator's other-cell recording it is the simulated tool's own, which the frames never
show on its own, at one exposure or several; ``eif-exec adapt`` refuses one that
contradicts the labelled frames (``perception.adapt.opening_contradicts``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from eif_exec.core.errors import PerceptionError
from perception.adapt import load_cell_frames, opening_contradicts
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


def _exposed(image: np.ndarray, gain: float) -> np.ndarray:
    return np.asarray(np.clip(image.astype(np.float32) * gain, 0, 255), np.uint8)


def test_an_exposure_change_between_frames_is_not_the_scene_moving(tmp_path: Path) -> None:
    # a recording's frames at three exposures (an LED level, a labelling tool's copies):
    # the tool's pixels change with them, and are still the tool (0.98 against the
    # simulated tool's opening; 0.93 with each frame's brightness as it came)
    write_recording(tmp_path, 6)
    paths = sorted((tmp_path / "images").iterdir())
    images = [
        _exposed(np.asarray(cv2.imread(str(p)), np.uint8), gain)
        for p, gain in zip(paths, (1.0, 0.6, 1.5) * 2, strict=True)
    ]
    assert mask_iou(measure_opening(images), simulated_opening(camera())) > 0.96


def test_an_opening_that_contradicts_the_labels_is_refused(tmp_path: Path) -> None:
    write_recording(tmp_path, 6)
    frames = load_cell_frames(tmp_path / "images", tmp_path / "labels", camera())
    opening = measure_opening([f.image for f in frames])
    assert opening_contradicts(opening, frames) is None
    h, w = opening.shape
    # the frames' labelled knob tops cut off: a measured opening too small for them
    small = np.zeros_like(opening)
    small[h // 2 - 20 : h // 2 + 20, w // 2 - 20 : w // 2 + 20] = True
    why = opening_contradicts(small, frames)
    assert why is not None
    assert "of the labelled knob pixels out" in why
    labelled = next(f for f in frames if f.truth is not None)
    without_knobs = opening & ~np.any(np.stack(labelled.masks), axis=0)
    why = opening_contradicts(without_knobs, [labelled])
    assert why is not None
    assert "of the labelled knob pixels out" in why
    # pose and geometry labels are whole discs, parts of them behind the tool: not checked
    discs = dataclasses.replace(labelled, label_format="pose")
    assert opening_contradicts(without_knobs, [discs]) is None
