"""No labels (``perception.pseudo_labels``): the shipped model's readings of another
cell's look labelled only where they pass the geometry and agreement checks; frames read
from a folder or a video."""

from __future__ import annotations

import math
import statistics
from pathlib import Path

import cv2
import numpy as np
import pytest

from eif_exec.core.errors import PerceptionError
from perception.pipeline import Perception
from perception.pseudo_labels import (
    agreement_readings,
    check_reading,
    pair_label,
    pseudo_labels,
    read_unlabelled,
)
from perception.quality import DEFAULT_MIN_CONFIDENCE, MAX_ACCEPTED_ERROR_PX, calibrated_threshold
from sim.experiments.new_look import camera, write_recording

Truths = dict[str, tuple[float, float] | None]


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Truths]:
    root = tmp_path_factory.mktemp("unlabelled")
    truths = dict(write_recording(root, 30, seed=2))
    return root, truths


def test_the_checks_keep_right_readings_and_drop_wrong_ones(
    recording: tuple[Path, Truths],
) -> None:
    """On the other-cell look the shipped model misreads many frames (tens of px off);
    the kept ones are mostly right (median within 3 px of the renderer's truth; a misreading
    that fits the geometry and agrees with itself under every change could pass: 11.8 px
    once in 120 frames before the edge check), and many the checks drop were more than 8 px
    off."""
    root, truths = recording
    config = camera()
    perception = Perception(config)
    frames = read_unlabelled(root / "images", config)
    assert [n for n, _ in frames] == sorted(f"{s}.png" for s in truths)
    kept, reasons = pseudo_labels(frames, perception)
    assert reasons["kept"] == len(kept) >= 3
    assert sum(reasons.values()) == len(frames)
    errors = []
    for f in kept:
        truth = truths[Path(f.name).stem]
        assert truth is not None
        assert f.truth is not None
        errors.append(math.dist(f.truth, truth))
        assert f.region is not None
        assert f.label_format == "pseudo"
    assert statistics.median(errors) <= 3.0
    assert sum(e > 8.0 for e in errors) <= 1
    dropped_wrong = 0
    names = {f.name for f in kept}
    for name, image in frames:
        truth = truths[Path(name).stem]
        if name in names or truth is None:
            continue
        m = perception.measure(image, name, tilt=False)
        if m.pair is not None and math.dist(m.pair.midpoint_px, truth) > 8.0:
            dropped_wrong += 1
    assert dropped_wrong >= 3


def test_the_no_labels_threshold_refuses_what_the_checks_flag_on_frames_it_did_not_see(
    recording: tuple[Path, Truths],
) -> None:
    """The threshold without labels: calibrated by the checks' agreement on the first half
    of the recording (``agreement_readings``: a reading the servo's geometry does not find,
    or that its changed frames agree is elsewhere, counts as too far off), then on the
    other half, against the renderer's truth: it accepts fewer of the shipped model's
    readings more than 8 px off than the default threshold does, at most one (a
    misreading that fits the geometry and agrees with itself is not seen), and not
    nothing. (The shipped model reads this look badly: its most confident reading the
    checks flag, 8.6 px off at 0.89, puts the threshold at 0.91.)"""
    root, truths = recording
    config = camera()
    perception = Perception(config)
    frames = read_unlabelled(root / "images", config)
    readings = agreement_readings(frames[:15], perception)
    assert len(readings) >= 10
    assert any(e == math.inf for _, e in readings)  # the geometry flags some
    threshold = calibrated_threshold(readings)
    assert threshold > DEFAULT_MIN_CONFIDENCE
    off = {DEFAULT_MIN_CONFIDENCE: 0, threshold: 0}
    right_accepted = 0
    for name, image in frames[15:]:
        truth = truths[Path(name).stem]
        m = perception.measure(image, name, tilt=False)
        if m.pair is None or m.quality is None or truth is None:
            continue
        error = math.dist(m.pair.midpoint_px, truth)
        for t in off:
            off[t] += m.quality.confidence >= t and error > MAX_ACCEPTED_ERROR_PX
        right_accepted += m.quality.confidence >= threshold and error <= MAX_ACCEPTED_ERROR_PX
    assert off[threshold] < off[DEFAULT_MIN_CONFIDENCE]
    assert off[threshold] <= 1
    assert right_accepted >= 1


def test_a_reading_whose_knobs_edge_lies_off_its_circle_is_not_kept(
    recording: tuple[Path, Truths], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The shipped model's reading of the recording's eighth frame: 22.7 px off the
    renderer's truth at confidence 0.74, its knobs' radii as the height says, and steady
    under the changes (it agrees with itself); one knob's mask runs past the knob, whose
    visible edge lies 23 px from its circle. The edge check drops it; without it
    (``MAX_EDGE_PX`` unbounded) it would pass the geometry."""
    import perception.pseudo_labels as pseudo_labels

    root, truths = recording
    config = camera()
    perception = Perception(config)
    name, image = read_unlabelled(root / "images", config)[7]
    truth = truths[Path(name).stem]
    assert truth is not None
    m = perception.measure(image, name, tilt=False)
    assert m.pair is not None
    assert m.quality is not None
    assert math.dist(m.pair.midpoint_px, truth) > MAX_ACCEPTED_ERROR_PX
    assert m.quality.radius_error <= pseudo_labels.MAX_RADIUS_ERROR
    pair, why = check_reading(perception, image, name)
    assert pair is None
    assert why == "a knob's edge off its circle"
    monkeypatch.setattr(pseudo_labels, "MAX_EDGE_PX", math.inf)
    assert pseudo_labels._read(perception, image, name) is not None


def test_a_frame_without_knobs_is_not_kept() -> None:
    config = camera()
    grey = np.full((config.intrinsics.height, config.intrinsics.width, 3), 90, np.uint8)
    pair, why = check_reading(Perception(config), grey, "grey")
    assert pair is None
    assert why == "no pair that fits the geometry"


def test_a_kept_readings_label_is_its_pair(recording: tuple[Path, Truths]) -> None:
    """The pose-form discs sit on the pair's knobs: their centres' midpoint is the pair's."""
    root, _ = recording
    config = camera()
    perception = Perception(config)
    for name, image in read_unlabelled(root / "images", config):
        m = perception.measure(image, name, tilt=False)
        if m.pair is None:
            continue
        h, w = image.shape[:2]
        masks, region = pair_label(m.pair, w, h)
        centres = [np.argwhere(mask).mean(axis=0)[::-1] for mask in masks]
        mid = (centres[0] + centres[1]) / 2
        assert math.dist(tuple(mid), m.pair.midpoint_px) < 1.0
        assert all(bool(region[mask].all()) for mask in masks)
        return
    pytest.fail("no pair read in the recording")


def test_frames_come_from_a_video_spread_over_it(tmp_path: Path) -> None:
    config = camera()
    w, h = config.intrinsics.width, config.intrinsics.height
    path = tmp_path / "knobs.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10, (w // 2, h // 2))
    for i in range(5):
        writer.write(np.full((h // 2, w // 2, 3), 40 * i, np.uint8))
    writer.release()
    frames = read_unlabelled(path, config.model_copy(update={"frames": "stretch"}))
    assert [n for n, _ in frames] == [f"knobs-{i:05d}" for i in range(5)]
    assert all(im.shape == (h, w, 3) for _, im in frames)
    with pytest.raises(PerceptionError, match="not a folder of frames or a video"):
        read_unlabelled(tmp_path / "none.txt", config)
