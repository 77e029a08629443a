"""The simulator's other-cell look is one the shipped model does not know: on its rendered
recording the pair midpoint is far off (``sim.experiments.new_look``)."""

from __future__ import annotations

from pathlib import Path

from perception.labels import label_format, list_labelled, load_yolo_polygons
from sim.experiments.new_look import read_recording, write_recording


def test_the_shipped_model_misreads_the_other_cells_look(tmp_path: Path) -> None:
    truths = write_recording(tmp_path, 10)
    frames = list_labelled(tmp_path)
    assert len(frames) == 10
    assert all(label_format(f.label) == "polygon" for f in frames)
    assert all(len(load_yolo_polygons(f.label, 640, 480)) >= 2 for f in frames)
    result = read_recording(tmp_path, truths, None)
    # the default look's rendered frames read within about a pixel (MODEL_CARD.md)
    median = result["median_px"]
    assert isinstance(median, float)
    assert median > 5.0, result
