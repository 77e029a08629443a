"""The compiler and the simulated cell agree on the storage plate: a stock slot the compiler
accepts is one the simulated cell picks from, out to the plate's far edges and corners (a
slot off the plate is rejected before any motion: tests/eif_exec/test_compiler.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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


def test_every_edge_of_the_storage_plate_is_picked_from(tmp_path: Path) -> None:
    plan = tmp_path / "edges.yaml"
    plan.write_text(EDGES)
    cmd = [
        sys.executable, "-m", "eif_exec", "run", str(plan), "--sim", "--json", "--no-record",
        "--data", str(tmp_path), "--calibration-error", "1.5", "--time-scale", "50",
    ]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, check=False, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["state"] == "completed"
    assert summary["bricks_placed"] == summary["bricks_total"] == 4
    assert summary["failures"] == []
    assert summary["defects"] == []
