"""The labelled evaluation on a few real frames, and the CLI (``eval perception``, labelled
and sweep)."""

from __future__ import annotations

import argparse
import io
import json
import shutil
import statistics
from pathlib import Path

import numpy as np
import pytest

from eif_exec.app.perceive_cli import evaluate
from eif_exec.core.errors import PerceptionError
from perception.camera import CameraConfig
from perception.evaluate import LabelledReport, evaluate_labelled, legoscope_config
from perception.labels import list_labelled
from perception.pipeline import make_segmenter
from perception.segment.base import Image, Mask, Segmenter
from sim.experiments.sweep import OracleSegmenter, SweepReport, rendered_sweep

FRAMES = 3


@pytest.fixture
def few_frames(datasets: Path, tmp_path: Path) -> Path:
    """A copy of the first labelled legoscope-studs frames in the images/ + labels/ layout."""
    (tmp_path / "images").mkdir()
    (tmp_path / "labels").mkdir()
    for frame in list_labelled(datasets / "legoscope-studs")[:FRAMES]:
        shutil.copy(frame.image, tmp_path / "images")
        shutil.copy(frame.label, tmp_path / "labels")
    return tmp_path


def check_report(report: LabelledReport) -> None:
    """What the shipped segmenter gives on the first ``FRAMES`` frames, with room a broken
    one cannot use: today mean IoU 0.945, a pair in 3 of 3, midpoint errors 0.31, 0.44 and
    1.97 px (median 0.44) against the labelled masks' pairs."""
    assert report.n_frames == FRAMES
    assert report.frame_size == (640, 542)
    assert report.frames_with_labelled_pair == FRAMES
    assert report.mean_iou > 0.85
    assert report.frames_with_pair == FRAMES
    errors = [r.midpoint_error_px for r in report.frames if r.midpoint_error_px is not None]
    assert len(errors) == FRAMES
    assert max(errors) < 4.0, errors
    assert report.median_midpoint_error_px == statistics.median(errors)
    assert report.median_midpoint_error_px < 1.5


def test_labelled_evaluation_on_real_frames(few_frames: Path) -> None:
    config = legoscope_config()
    report = evaluate_labelled(few_frames, make_segmenter(config), config)
    check_report(report)
    assert all(r.timings_ms["total"] > 0 for r in report.frames)
    json.dumps(report.as_json())
    # a held-out split of the folder: only those frames are measured
    subset = list_labelled(few_frames)[:1]
    assert evaluate_labelled(few_frames, make_segmenter(config), config, subset).n_frames == 1


class NoKnobs:
    """A broken segmenter: never a mask."""

    def segment(self, image: Image) -> list[Mask]:
        return []


class Shifted:
    """A broken segmenter: the shipped one's masks 8 px to the right."""

    def __init__(self, inner: Segmenter) -> None:
        self.inner = inner

    def segment(self, image: Image) -> list[Mask]:
        return [np.roll(m, 8, axis=1) for m in self.inner.segment(image)]


@pytest.mark.parametrize("broken", ["no knobs", "shifted 8 px"])
def test_a_broken_segmenter_fails_the_check(few_frames: Path, broken: str) -> None:
    """``check_report`` can fail: a segmenter that finds nothing, and one whose masks are
    off by 8 px (both would have passed the check this test file had before)."""
    config = legoscope_config()
    segmenter = NoKnobs() if broken == "no knobs" else Shifted(make_segmenter(config))
    report = evaluate_labelled(few_frames, segmenter, config)
    with pytest.raises(AssertionError):
        check_report(report)


def test_labelled_evaluation_needs_frames(tmp_path: Path) -> None:
    (tmp_path / "images").mkdir()
    with pytest.raises(PerceptionError, match="no labelled frames"):
        evaluate_labelled(tmp_path, OracleSegmenter(), CameraConfig())


def test_legoscope_config_has_square_pixels_at_the_frames_aspect() -> None:
    intr = legoscope_config().intrinsics
    assert (intr.width, intr.height) == (640, 542)
    assert intr.fx == intr.fy
    assert intr.centre == (320.0, 271.0)


def _args(**kw: object) -> argparse.Namespace:
    base: dict[str, object] = {
        "labelled": None,
        "sweep": False,
        "config": None,
        "backend": None,
        "model": None,
        "json": False,
        "seed": None,
    }
    return argparse.Namespace(**{**base, **kw})


def test_cli_labelled_table_and_json(few_frames: Path) -> None:
    out = io.StringIO()
    assert evaluate(_args(labelled=str(few_frames)), out) == 0
    assert "mean matched IoU" in out.getvalue()
    assert f"{FRAMES} frames at 640x542 px" in out.getvalue()
    out = io.StringIO()
    assert evaluate(_args(labelled=str(few_frames), json=True), out) == 0
    assert json.loads(out.getvalue())["n_frames"] == FRAMES


def test_cli_sweep_runs_both_segmenters(monkeypatch: pytest.MonkeyPatch) -> None:
    import eif_exec.app.perceive_cli as cli

    def reduced(segmenter: Segmenter, config: CameraConfig, seed: int) -> SweepReport:
        return rendered_sweep(segmenter, config, seed, xy_steps=0, yaw_steps=1, tilt_steps=0)

    monkeypatch.setattr(cli, "rendered_sweep", reduced)
    out = io.StringIO()
    assert evaluate(_args(sweep=True, seed=3), out) == 0
    text = out.getvalue()
    assert "OnnxKnobSegmenter" in text
    assert "oracle" in text
    out = io.StringIO()
    assert evaluate(_args(sweep=True, json=True), out) == 0
    assert [r["segmenter"] for r in json.loads(out.getvalue())] == ["OnnxKnobSegmenter", "oracle"]
