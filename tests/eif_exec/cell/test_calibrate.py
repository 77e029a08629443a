"""Writing a job's learned plate poses into a cell config: in place, comments kept, the old
lines in a comment and the old file beside it; refused (file untouched) when the config is
not the one the job ran with."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from eif_exec.app.cli import main
from eif_exec.cell.calibrate import CalibrateError, updated_text, write_poses
from eif_exec.cell.config import load_cell_config, parse_cell_config
from eif_exec.core.errors import ConfigError
from eif_exec.core.geometry import Pose
from eif_exec.store import SqliteStore
from tests.conftest import THREE_SPREAD

CELL = """\
version: 1
name: left  # the cell by the window
arm: {type: ur, host: 127.0.0.1}
tool: {type: modbus, host: 127.0.0.1}
camera: {type: http, url: "http://127.0.0.1:8081/snapshot.jpg"}
board:
  # measured with the jig, March
  pose:
    x_mm: 250.0
    y_mm: 100.0
stock:
  pose: {x_mm: 250.0, y_mm: -200.0}
executor:
  servo: {threshold_mm: 0.08}  # the paper's
"""
NEW_BOARD = Pose(x_mm=248.0436, y_mm=97.7254, yaw_deg=0.4987)


def test_only_the_plates_change_and_the_old_lines_stay_as_comments() -> None:
    text = updated_text(CELL, {"board": NEW_BOARD}, "calibrated from job J")
    config = parse_cell_config(text)
    assert config.board.pose == NEW_BOARD
    assert config.stock.pose == Pose(x_mm=250.0, y_mm=-200.0)
    assert "name: left  # the cell by the window\n" in text
    assert "  servo: {threshold_mm: 0.08}  # the paper's\n" in text
    assert (
        "# calibrated from job J; it was:\n#   board:\n#     # measured with the jig, March\n"
        in text
    )
    assert "#       x_mm: 250.0\n" in text
    # a plate the file does not name is added
    added = updated_text(CELL.replace("stock:\n  pose: {x_mm: 250.0, y_mm: -200.0}\n", ""),
                         {"stock": Pose(x_mm=1.5)}, "n")  # fmt: skip
    assert parse_cell_config(added).stock.pose == Pose(x_mm=1.5)


def test_write_keeps_a_backup_and_refuses_another_config(tmp_path: Path) -> None:
    path = tmp_path / "cell.yaml"
    path.write_text(CELL)
    ran_with = {"board": Pose(x_mm=250.0, y_mm=100.0)}
    backup = write_poses(path, ran_with, {"board": NEW_BOARD}, "calibrated")
    assert backup.read_text() == CELL
    assert load_cell_config(path).board.pose == NEW_BOARD
    after = path.read_text()
    with pytest.raises(CalibrateError, match="the job ran with"):
        write_poses(path, ran_with, {"board": NEW_BOARD}, "again")  # already corrected
    assert path.read_text() == after
    broken = tmp_path / "broken.yaml"
    broken.write_text(CELL.replace("name: left", "nmae: left"))
    with pytest.raises(ConfigError, match="nmae"):
        write_poses(broken, ran_with, {"board": NEW_BOARD}, "x")
    assert not (tmp_path / "broken.yaml.bak").exists()


@pytest.mark.timeout(400)
def test_calibrate_from_a_simulated_job_finds_the_injected_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data, cell, plan = tmp_path / "data", tmp_path / "cell.yaml", tmp_path / "three.yaml"
    plan.write_text(THREE_SPREAD)
    error_mm, yaw_deg = 2.0, 0.4
    status = main([
        "run", str(plan), "--sim", "--calibration-error", str(error_mm),
        "--calibration-yaw-deg", str(yaw_deg), "--time-scale", "50", "--data", str(data),
        "--no-record", "--json",
    ])  # fmt: skip
    summary = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert status == 0, summary
    assert summary["calibration"]["board"]["peeks"] == 3
    with SqliteStore(data / "eif.sqlite") as store:
        board = store.job_program(summary["job_id"]).board_pose
    pose = f"x_mm: {board.x_mm}\n    y_mm: {board.y_mm}"
    cell.write_text(CELL.replace("x_mm: 250.0\n    y_mm: 100.0", pose))
    assert main(["calibrate", "--from-job", summary["job_id"], "--cell", str(cell), "--data",
                 str(data), "--plates", "board", "--json"]) == 0  # fmt: skip
    result = json.loads(capsys.readouterr().out)
    now = load_cell_config(cell).board.pose
    assert result["plates"]["board"]["now"] == now.model_dump()
    # the truth: the plate shifted error_mm towards the seeded direction and turned yaw_deg
    a = math.radians(float(np.random.default_rng(0).uniform(0.0, 360.0)))
    assert now.x_mm == pytest.approx(board.x_mm + error_mm * math.cos(a), abs=0.1)
    assert now.y_mm == pytest.approx(board.y_mm + error_mm * math.sin(a), abs=0.1)
    assert now.yaw_deg == pytest.approx(board.yaw_deg + yaw_deg, abs=0.1)
    assert (tmp_path / "cell.yaml.bak").exists()
    assert main(["calibrate", "--from-job", summary["job_id"], "--cell", str(cell), "--data",
                 str(data)]) == 1  # fmt: skip
    assert "the job ran with" in capsys.readouterr().err
