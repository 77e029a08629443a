"""The labelled evaluation on a few real frames, and the CLI (``eval perception``, labelled
and sweep)."""

from __future__ import annotations

import argparse
import io
import json
import shutil
from pathlib import Path

import pytest

from eif_exec.app.perceive_cli import evaluate
from eif_exec.core.errors import PerceptionError
from perception.camera import CameraConfig
from perception.evaluate import evaluate_labelled, legoscope_config
from perception.labels import list_labelled
from perception.pipeline import make_segmenter
from perception.segment.base import Segmenter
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


def test_labelled_evaluation_on_real_frames(few_frames: Path) -> None:
    config = legoscope_config()
    report = evaluate_labelled(few_frames, make_segmenter(config), config)
    assert report.n_frames == FRAMES
    assert report.frame_size == (640, 542)
    assert 0.0 < report.mean_iou <= 1.0
    assert report.frames_with_labelled_pair == FRAMES
    assert all(r.timings_ms["total"] > 0 for r in report.frames)
    errors = [r.midpoint_error_px for r in report.frames if r.midpoint_error_px is not None]
    assert len(errors) == sum(r.pair is not None for r in report.frames)
    if errors:
        assert report.median_midpoint_error_px is not None
    json.dumps(report.as_json())
    # a held-out split of the folder: only those frames are measured
    subset = list_labelled(few_frames)[:1]
    assert evaluate_labelled(few_frames, make_segmenter(config), config, subset).n_frames == 1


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
