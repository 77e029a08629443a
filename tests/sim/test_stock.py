"""Stock in the simulated cell, through the command line: the compiler and the cell agree on
the storage plate (a slot the compiler accepts is picked from, out to the plate's far edges
and corners; one off it is rejected before any motion: tests/eif_exec/test_compiler.py); a
station feeds brick after brick; an empty slot or a station run out pauses the job with
"refill SLOT", and the resume picks there again and redoes nothing else."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import REPO

# the far edges of a 48x48 storage plate, each slot its last stud on the plate, and the
# slot of the lab task that used to fail ("still in view after 2 pick attempts")
EDGES = """\
version: 1
name: stock-edges
board: {studs: [48, 48]}
stock:
  studs: [48, 48]
  slots:
    - {id: far-along, type: 1x8, at: [4, 36, 1]}
    - {id: far-y, type: 1x8, at: [0, 40, 1]}
    - {id: far-corner, type: 1x8, at: [40, 47, 1], rot: 90}
    - {id: far-x, type: 2x4, at: [46, 0, 1]}
bricks:
  - {type: 1x8, at: [10, 10, 1], stock: far-along}
  - {type: 1x8, at: [14, 10, 1], stock: far-y}
  - {type: 1x8, at: [18, 10, 1], stock: far-corner}
  - {type: 2x4, at: [22, 10, 1], stock: far-x}
"""


STATIONS = """\
version: 1
name: stations
stock:
  slots: [{id: lone, type: 2x4, at: [0, 0, 1]}]
  stations: [{id: feed, type: 2x2, at: [6, 0, 1]}]
bricks:
  - {type: 2x4, at: [4, 4, 1]}
  - {type: 2x2, at: [8, 4, 1]}
  - {type: 2x2, at: [10, 4, 1]}
  - {type: 2x2, at: [12, 4, 1]}
"""


def _run(data: Path, *args: str, code: int = 0) -> dict[str, Any]:
    cmd = [
        sys.executable, "-m", "eif_exec", "run", *args, "--sim", "--json", "--no-record",
        "--data", str(data), "--time-scale", "50",
    ]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, check=False, timeout=300)
    assert r.returncode == code, r.stdout[-2000:] + r.stderr[-2000:]
    summary: dict[str, Any] = json.loads(r.stdout.strip().splitlines()[-1])
    return summary


def _steps(data: Path) -> list[tuple[str, int]]:
    with sqlite3.connect(data / "eif.sqlite") as db:
        return list(db.execute("SELECT step_id, ok FROM steps ORDER BY seq"))


def test_every_edge_of_the_storage_plate_is_picked_from(tmp_path: Path) -> None:
    plan = tmp_path / "edges.yaml"
    plan.write_text(EDGES)
    summary = _run(tmp_path, str(plan), "--calibration-error", "1.5")
    assert summary["state"] == "completed"
    assert summary["bricks_placed"] == summary["bricks_total"] == 4
    assert summary["failures"] == []
    assert summary["defects"] == []


@pytest.mark.parametrize(("empty", "brick"), [("feed:1", "b3"), ("lone", "b1")])
def test_an_empty_slot_or_station_pauses_for_a_refill_and_the_resume_picks_again(
    tmp_path: Path, empty: str, brick: str
) -> None:
    plan = tmp_path / "stations.yaml"
    plan.write_text(STATIONS)
    paused = _run(tmp_path, str(plan), "--calibration-error", "1.5", "--stock-empty", empty,
                  code=3)  # fmt: skip
    slot = empty.split(":")[0]
    assert paused["state"] == "paused"
    assert paused["error"].startswith(f"refill stock slot {slot}: it is empty")
    assert [(d["kind"], d["brick"], d["action"]) for d in paused["defects"]] == [
        ("pick_failed", brick, "pause")
    ]
    before = _steps(tmp_path)
    assert before[-1] == (f"{brick}/pick", 0)
    resumed = _run(tmp_path, "--resume", paused["job_id"])  # the simulated operator refilled it
    assert resumed["state"] == "completed"
    assert resumed["bricks_placed"] == resumed["bricks_total"] == 4
    after = _steps(tmp_path)
    assert after[: len(before)] == before
    redone = [step for step, ok in after[len(before) :] if step in dict(before)]
    assert redone == [f"{brick}/pick"]  # the pick again, nothing else done twice
    picks = [step for step, ok in after if ok and step.endswith("/pick")]
    assert picks == ["b1/pick", "b2/pick", "b3/pick", "b4/pick"]  # three from the station


def test_a_stock_empty_that_names_no_slot_is_an_error(tmp_path: Path) -> None:
    plan = tmp_path / "stations.yaml"
    plan.write_text(STATIONS)
    cmd = [sys.executable, "-m", "eif_exec", "run", str(plan), "--sim", "--no-record",
           "--data", str(tmp_path), "--stock-empty", "nope"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, check=False, timeout=120)
    assert r.returncode != 0
    assert "no stock slot or station nope" in r.stderr
    assert "its slots: feed, lone" in r.stderr
