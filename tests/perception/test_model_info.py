"""Which knob model a cell reads with (``perception.model_info``, shown by ``GET
/api/v1/cell``): the shipped one, one ``eif-exec adapt`` made (told by its metadata, with
the sha256 of the model it came from), or none (the classical segmenter)."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import onnx

from perception.camera import CameraConfig
from perception.model_info import file_sha256, model_info
from perception.pipeline import Perception
from perception.segment.onnx_model import default_model_path


def _with(config: CameraConfig, **seg: object) -> CameraConfig:
    return config.model_copy(update={"segmentation": config.segmentation.model_copy(update=seg)})


def test_the_shipped_model() -> None:
    info = model_info(Perception(CameraConfig()))
    shipped = default_model_path()
    assert (info.backend, info.model, info.shipped, info.adapted) == (
        "onnx", "knobseg.onnx", True, False,
    )  # fmt: skip
    assert info.sha256 == hashlib.sha256(shipped.read_bytes()).hexdigest()
    assert info.adapted_from is None


def test_an_adapted_model_says_what_it_was_adapted_from(tmp_path: Path) -> None:
    proto = onnx.load(str(default_model_path()))
    for key, value in {
        "eif.adapted_from": file_sha256(default_model_path()),
        "eif.adapt_mode": "robot-labels",
        "eif.min_confidence": "0.4200",
    }.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    path = tmp_path / "cell.onnx"
    onnx.save(proto, str(path))
    info = model_info(Perception(_with(CameraConfig(), model=str(path))))
    assert (info.model, info.shipped, info.adapted) == ("cell.onnx", False, True)
    assert info.adapted_from == file_sha256(default_model_path())
    assert info.adapt_mode == "robot-labels"
    assert info.min_confidence == 0.42
    assert info.sha256 == hashlib.sha256(path.read_bytes()).hexdigest() != info.adapted_from


def test_a_copy_of_the_shipped_model_elsewhere_is_not_shipped(tmp_path: Path) -> None:
    path = tmp_path / "knobseg.onnx"
    shutil.copy(default_model_path(), path)
    info = model_info(Perception(_with(CameraConfig(), model=str(path))))
    assert not info.shipped
    assert info.sha256 == file_sha256(default_model_path())  # the same weights, told by sha


def test_the_classical_segmenter_has_no_model() -> None:
    info = model_info(Perception(_with(CameraConfig(), backend="classical")))
    assert (info.backend, info.model, info.sha256, info.adapted) == (
        "classical", None, None, False,
    )  # fmt: skip
