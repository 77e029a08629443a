"""The learned-calibration series end to end: a small plan built with learning on and off
against an injected shift and yaw, judged by the simulated world."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest

from eif_exec.app.cli import main
from tests.conftest import THREE_SPREAD


@pytest.mark.timeout(600)
def test_the_series_builds_with_and_without_learning_and_learning_saves_iterations(
    tmp_path: Path,
) -> None:
    plan = tmp_path / "three.yaml"
    plan.write_text(THREE_SPREAD)
    out = io.StringIO()
    status = main([
        "experiment", "calibration-learning", "--plan", str(plan), "--magnitudes", "2.0",
        "--yaw-deg", "0.4", "--seeds", "1", "--out", str(tmp_path / "out"),
    ], out)  # fmt: skip
    assert status == 0
    assert "| 2 mm, 0.4 deg | on | 1/1 |" in out.getvalue()
    with (tmp_path / "out" / "calibration_learning.csv").open() as f:
        rows = list(csv.DictReader(f))
    by = {r["learn"]: r for r in rows}
    assert set(by) == {"1", "0"}
    assert by["1"]["built"] == by["0"]["built"] == "1"
    assert int(by["1"]["servo_iterations"]) < int(by["0"]["servo_iterations"])
    assert float(by["1"]["est_error_mm"]) < 0.1
    assert float(by["1"]["median_iterations_per_peek"]) == 1.0
