"""The perception pipeline and ``eif-exec perceive`` on real EiF frames."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest

from eif_exec.app.cli import main
from eif_exec.core.errors import ConfigError, PerceptionError
from perception.camera import CameraConfig, load_camera_config
from perception.pipeline import Perception, make_segmenter, read_frame
from perception.segment.base import Image, Mask

KEYS = {"image", "knobs", "pair_midpoint", "yaw_deg", "offset_mm", "reflection", "tilt_deg"}


class Discs:
    """A stand-in segmenter returning fixed disc masks (the pipeline's own logic is tested)."""

    def __init__(self, centres: list[tuple[float, float]], radius: float) -> None:
        self.centres, self.radius = centres, radius

    def segment(self, image: Image) -> list[Mask]:
        vv, uu = np.mgrid[0 : image.shape[0], 0 : image.shape[1]]
        return [
            np.asarray((uu - u) ** 2 + (vv - v) ** 2 <= self.radius**2, dtype=np.bool_)
            for u, v in self.centres
        ]


def test_a_pair_one_stud_apart_is_measured_in_mm() -> None:
    config = CameraConfig()
    pitch = config.intrinsics.fx * 8.0 / config.peek_height_mm
    frame = np.zeros((480, 640, 3), np.uint8)
    seg = Discs([(335.0, 240 - pitch / 2), (335.0, 240 + pitch / 2)], config.knob_radius_px())
    m = Perception(config, seg).measure(frame, "synthetic", tilt=False)
    assert m.error is None
    assert m.pair is not None
    assert m.pair.offset_mm[0] == pytest.approx(15 * 25 / 830, abs=0.02)
    assert m.pair.offset_mm[1] == pytest.approx(0.0, abs=0.02)
    assert m.pair.yaw_deg == pytest.approx(0.0, abs=0.2)
    assert set(m.report(config).cli_json()) >= KEYS | {"timings_ms", "error"}


def test_the_knobs_reported_are_the_pairs_as_measured() -> None:
    """Knobs 8 % smaller than the peek height's (the camera farther): the pair's centres
    across it come from their chords, and the knobs reported (and drawn) are those, so the
    midpoint is their middle; a third knob is reported as fitted."""
    config = CameraConfig()
    pitch = config.intrinsics.fx * 8.0 / config.peek_height_mm
    frame = np.zeros((480, 640, 3), np.uint8)
    centres = [(380.0, 240 - pitch / 2), (380.0, 240 + pitch / 2), (100.0, 100.0)]
    seg = Discs(centres, 0.92 * config.knob_radius_px())
    m = Perception(config, seg).measure(frame, "synthetic", tilt=False)
    assert m.pair is not None
    report = m.report(config)
    (a, b), third = report.knobs[:2], report.knobs[2]
    assert m.pair.midpoint_px[0] == pytest.approx((a.u + b.u) / 2, abs=1e-3)
    assert m.pair.midpoint_px[0] == pytest.approx(380.0, abs=0.2)
    assert third.u != pytest.approx(100.0, abs=1.0)  # fitted at the peek height's radius


def test_no_pair_is_reported_not_guessed() -> None:
    config = CameraConfig()
    seg = Discs([(320.0, 240.0)], config.knob_radius_px())
    m = Perception(config, seg).measure(np.zeros((480, 640, 3), np.uint8), "one", tilt=False)
    assert m.pair is None
    assert m.error is not None
    assert "no knob pair" in m.error
    assert len(m.knobs) == 1  # the knob is still reported


def test_backends_are_chosen_by_config(tmp_path: Path) -> None:
    assert type(make_segmenter(CameraConfig())).__name__ == "OnnxKnobSegmenter"
    classical = CameraConfig.model_validate({"segmentation": {"backend": "classical"}})
    assert type(make_segmenter(classical)).__name__ == "ClassicalSegmenter"
    cfg = tmp_path / "camera.yaml"
    cfg.write_text("segmentation: {backend: yolo}\npeek_height_mm: 30\n")
    with pytest.raises(PerceptionError, match=r"needs segmentation\.model"):
        make_segmenter(load_camera_config(cfg))
    cfg.write_text("segmentation: {backend: yolo, model: missing.onnx}\n")
    with pytest.raises(PerceptionError):
        make_segmenter(load_camera_config(cfg))
    cfg.write_text("intrinsics: {fx: -1}\npeek_hieght_mm: 30\n")
    with pytest.raises(ConfigError) as info:
        load_camera_config(cfg)
    assert [str(i).split("/")[-1] for i in info.value.issues] == [
        "camera.yaml:1:18: intrinsics.fx: input should be greater than 0, got -1",
        "camera.yaml:2:1: unknown key 'peek_hieght_mm'; expected one of: intrinsics, "
        "peek_height_mm, calibration, knob_fit, segmentation, pitch_range, opening_mask, frames",
    ]


def test_read_frame_refuses_what_is_not_an_image(tmp_path: Path) -> None:
    bad = tmp_path / "notes.png"
    bad.write_text("not an image")
    with pytest.raises(PerceptionError, match="not a readable image"):
        read_frame(bad)


def test_perceive_command_on_real_frames(
    datasets: Path, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    sample = datasets / "legoscope-studs" / "sample.jpg"  # 640x640, non-square pixels
    missing = tmp_path / "missing.png"
    camera = tmp_path / "legoscope.yaml"
    camera.write_text("intrinsics: {width: 640, height: 542}\nframes: stretch\n")
    out = io.StringIO()
    status = main(
        [
            "perceive",
            str(sample),
            str(missing),
            "--json",
            "--annotate",
            str(tmp_path / "ann"),
            "--config",
            str(camera),
        ],
        out,
    )
    lines = [json.loads(line) for line in out.getvalue().splitlines()]
    assert status == 1  # the missing image
    assert set(lines[0]) >= KEYS
    assert lines[1] == {"image": str(missing), "error": f"{missing}: no such image file"}
    assert (tmp_path / "ann" / "sample.png").is_file()
    err = capfd.readouterr().err
    assert "no such image file" in err
    assert "WARN" not in err  # OpenCV is not asked to open a missing file


def test_perceive_refuses_a_frame_of_another_aspect_naming_both_sizes(
    datasets: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    sample = datasets / "legoscope-studs" / "sample.jpg"
    out = io.StringIO()
    assert main(["perceive", str(sample), "--json"], out) == 1
    (line,) = [json.loads(x) for x in out.getvalue().splitlines()]
    assert line["image"] == str(sample)
    assert line["error"].startswith(f"{sample}: the frame is 640x640 px but the camera config's")
    assert "intrinsics are 640x480 px" in line["error"]
    assert "640x640" in capfd.readouterr().err
