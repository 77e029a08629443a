"""Readings that refuse rather than mislead: what ``accepted`` says, and its contract on the
shared labelled real frames (no accepted reading more than 8 px off the labelled pair)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import onnx
import pytest

from eif_exec.app.cli import main
from eif_exec.core.errors import PerceptionError
from perception.camera import CameraConfig
from perception.evaluate import evaluate_labelled, legoscope_config
from perception.labels import list_labelled
from perception.pipeline import Perception
from perception.quality import (
    CALIBRATION_MARGIN,
    DEFAULT_MIN_CONFIDENCE,
    MAX_ACCEPTED_ERROR_PX,
    MIN_CONFIDENCE_KEY,
    calibrated_threshold,
)
from perception.segment.onnx_model import OnnxKnobSegmenter, default_model_path


def with_threshold(config: CameraConfig, value: float | None) -> CameraConfig:
    seg = config.segmentation.model_copy(update={"min_confidence": value})
    return config.model_copy(update={"segmentation": seg})


def test_the_calibrated_threshold_refuses_every_reading_too_far_off() -> None:
    readings = [(0.9, 1.0), (0.55, 12.0), (0.5, 2.0), (0.3, 30.0), (0.2, 0.5)]
    t = calibrated_threshold(readings)
    assert t == pytest.approx(0.55 + CALIBRATION_MARGIN)
    assert all(e <= MAX_ACCEPTED_ERROR_PX for c, e in readings if c >= t)
    assert calibrated_threshold([(0.9, 1.0), (0.2, 0.5)]) == DEFAULT_MIN_CONFIDENCE
    assert calibrated_threshold([(0.995, 40.0)]) == 1.0


def model_with(tmp_path: Path, metadata: dict[str, str], name: str = "adapted") -> Path:
    model = onnx.load(str(default_model_path()))
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    out = tmp_path / f"{name}.onnx"
    onnx.save(model, str(out))
    return out


def test_the_threshold_comes_from_the_config_then_the_models_metadata(tmp_path: Path) -> None:
    assert Perception(CameraConfig()).min_confidence == DEFAULT_MIN_CONFIDENCE
    path = model_with(tmp_path, {MIN_CONFIDENCE_KEY: "0.42"})
    config = CameraConfig().model_copy(
        update={"segmentation": CameraConfig().segmentation.model_copy(update={"model": str(path)})}
    )
    assert Perception(config).min_confidence == 0.42
    assert Perception(with_threshold(config, 0.7)).min_confidence == 0.7
    bad = model_with(tmp_path, {MIN_CONFIDENCE_KEY: "high"}, "bad")
    config_bad = config.model_copy(
        update={"segmentation": config.segmentation.model_copy(update={"model": str(bad)})}
    )
    with pytest.raises(PerceptionError, match=r"eif\.min_confidence must be in"):
        Perception(config_bad)
    assert OnnxKnobSegmenter(path).metadata == {MIN_CONFIDENCE_KEY: "0.42"}


def test_perceive_json_reports_accepted_at_the_camera_configs_threshold(
    datasets: Path, tmp_path: Path
) -> None:
    image = str(list_labelled(datasets / "legoscope-studs")[0].image)
    seen = []
    for threshold in (0.0, 0.999):
        config = tmp_path / f"camera-{threshold}.yaml"
        config.write_text(
            "intrinsics: {width: 640, height: 542}\nframes: stretch\nopening_mask: null\n"
            f"segmentation: {{min_confidence: {threshold}}}\n"
        )
        out = io.StringIO()
        assert main(["perceive", "--json", "--config", str(config), image], out) == 0
        (line,) = out.getvalue().splitlines()
        result = json.loads(line)
        assert 0 < result["confidence"] < 0.999
        seen.append(result["accepted"])
    assert seen == [True, False]


def test_no_accepted_reading_is_more_than_8_px_off_on_the_labelled_real_frames(
    datasets: Path,
) -> None:
    """All 65 labelled frames, the shipped model at the camera config's threshold (the
    default). A threshold of 0 accepts every reading; the frames whose pair the model
    misses stay refused (no reading), and a reading off by more than 8 px would fail it."""
    folder = datasets / "legoscope-studs"
    config = legoscope_config()
    report = evaluate_labelled(folder, OnnxKnobSegmenter(), config, list_labelled(folder))
    accepted = [r for r in report.frames if r.accepted and r.midpoint_error_px is not None]
    assert len(accepted) >= 55  # refusing everything would meet the contract trivially
    worst = max(r.midpoint_error_px or 0.0 for r in accepted)
    assert worst <= MAX_ACCEPTED_ERROR_PX, worst
    for r in report.frames:
        assert r.accepted == (r.confidence is not None and r.confidence >= DEFAULT_MIN_CONFIDENCE)
