from __future__ import annotations

import json
from pathlib import Path

import pytest

from eif_exec.core.bricks import brick_type, by_lab_id, by_ldraw, by_size, library, to_board

REQUIRED = ["1x1", "1x2", "1x3", "1x4", "1x6", "1x8", "2x2", "2x3", "2x4", "2x6", "2x8", "2x10"]


def test_library_holds_the_required_bricks_with_part_numbers() -> None:
    lib = library()
    for name in REQUIRED:
        t = lib[name]
        assert t.ldraw.isdigit()
        a, b = (int(v) for v in name.split("x"))
        assert (t.studs_x, t.studs_y) == (a, b)
    assert by_ldraw()["3001"].name == "2x4"
    assert len(by_ldraw()) == len(lib), "LDraw part numbers are unique"


def test_lab_ids_agree_with_the_lab_library(datasets: Path) -> None:
    lab = json.loads((datasets / "lab-tasks" / "lego_library.json").read_text())
    for key, entry in lab.items():
        t = by_lab_id()[int(key)]
        assert (t.studs_x, t.studs_y) == (entry["height"], entry["width"])


def test_footprint_and_rotation() -> None:
    t = brick_type("2x4")
    assert t.size(0) == (2, 4)
    assert t.size(90) == (4, 2)
    assert sorted(t.footprint(3, 5, 90)) == [(x, y) for x in range(3, 7) for y in range(5, 7)]
    assert by_size(4, 2) == (t, 90)
    assert by_size(3, 3) is None


@pytest.mark.parametrize(
    ("name", "pairs", "first"),
    [
        ("1x1", 0, None),
        ("1x2", 1, ((0, 0), (0, 1))),
        ("1x4", 3, ((0, 0), (0, 1))),
        ("2x4", 4, ((0, 0), (1, 0))),
    ],
)
def test_knob_pairs(name: str, pairs: int, first: tuple[tuple[int, int], ...] | None) -> None:
    t = brick_type(name)
    assert t.pair_count == pairs
    if first is not None:
        assert t.pair_cells(0) == first
    with pytest.raises(ValueError, match="has knob pairs"):
        t.pair_cells(pairs)


def test_reflection_targets_follow_the_paper() -> None:
    assert len(brick_type("1x4").reflection_cells(0)) == 2
    assert brick_type("2x4").reflection_cells(3) == ((0, 2), (1, 2), (0, 3), (1, 3))
    assert to_board((1, 2), 10, 20, 0) == (11, 22)
    assert to_board((1, 2), 10, 20, 90) == (12, 21)
