"""Which knob model a cell's perception runs: what ``GET /api/v1/cell`` and the dashboard
show, so an operator can tell the shipped model from one ``eif-exec adapt`` made (and
which one: its sha256, and the sha256 of the model it was adapted from)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cache
from pathlib import Path

from perception.pipeline import Perception
from perception.segment.onnx_model import default_model_path

ADAPTED_FROM_KEY = "eif.adapted_from"
ADAPT_MODE_KEY = "eif.adapt_mode"


@dataclass(frozen=True)
class ModelInfo:
    backend: str
    """``onnx`` (the knob model), ``yolo`` or ``classical`` (no model file)."""
    model: str | None
    """The model file's name (None: the classical segmenter)."""
    path: str | None
    sha256: str | None
    shipped: bool
    """The model shipped with eif-exec (``perception/models/knobseg.onnx``)."""
    adapted: bool
    """Made by ``eif-exec adapt`` (its metadata says from which model)."""
    adapted_from: str | None
    """The sha256 of the model it was adapted from."""
    adapt_mode: str | None
    """How: ``labels``, ``robot-labels``, ``robot-labels (sim)``."""
    min_confidence: float
    """The threshold readings are accepted at (``Perception.min_confidence``)."""


@cache
def _sha256(path: str, mtime_ns: int, size: int) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def file_sha256(path: str | Path) -> str:
    """The file's sha256 (cached while its modification time and size stay)."""
    st = Path(path).stat()
    return _sha256(str(Path(path).resolve()), st.st_mtime_ns, st.st_size)


def model_info(perception: Perception) -> ModelInfo:
    """What ``perception`` segments with (see ``ModelInfo``)."""
    seg = perception.config.segmentation
    path = getattr(perception.segmenter, "path", None)
    if path is None and seg.backend != "classical" and seg.model is not None:
        path = Path(seg.model)
    metadata = getattr(perception.segmenter, "metadata", None)
    meta = metadata if isinstance(metadata, dict) else {}
    if not isinstance(path, Path) or not path.is_file():
        return ModelInfo(
            seg.backend, None, None, None, False, False, None, None, perception.min_confidence
        )
    return ModelInfo(
        backend=seg.backend,
        model=path.name,
        path=str(path),
        sha256=file_sha256(path),
        shipped=path.resolve() == default_model_path().resolve(),
        adapted=ADAPTED_FROM_KEY in meta,
        adapted_from=meta.get(ADAPTED_FROM_KEY),
        adapt_mode=meta.get(ADAPT_MODE_KEY),
        min_confidence=perception.min_confidence,
    )
