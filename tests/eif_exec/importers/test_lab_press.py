"""The lab's ``press_side``: a lab task is pressed where the lab's tool pressed it.

The expected pairs are worked out by hand from the lab's ``Lego::calc_brick_grab_pose``
(see ``eif_exec.importers.lab.lab_pressed_studs``): the tool sits at the middle of the
brick's -x (1), +x (4), +y (2) or -y (3) face in the brick's own frame, which at ``ori`` 1
is turned 90 degrees (its +y face is then the board's -x end), and engages the row of
studs along that face beside it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from eif_exec.compiler import compile_plan
from eif_exec.core.errors import PlanError
from eif_exec.importers.lab import export_lab
from eif_exec.plan.stability import analyse_plan
from eif_exec.sources import load_file

# brick_id, ori, press_side, press_offset (None: none in the step), the pair pressed (None:
# the plan leaves it to the compiler)
CASES = [
    # 2x4 (lab id 2: height 2 along its x, width 4 along its y); our pairs are its rows
    (2, 0, 3, None, 0),  # -y face: the row at y
    (2, 0, 2, None, 3),  # +y face: the row at y + 3
    (2, 0, 1, None, None),  # long face: the lab takes two studs along it, no row of ours
    (2, 0, 4, None, None),
    (2, 1, 2, None, 0),  # turned: its +y face is the board's low x end
    (2, 1, 3, None, 3),
    # 1x4 (lab id 5): our pairs are studs k, k+1 along it
    (5, 0, 1, None, 1),  # a long face: the middle two studs
    (5, 0, 4, None, 1),
    (5, 0, 2, None, 2),  # the +y end: the lab's tool takes the end stud, half off the brick
    (5, 0, 3, None, 0),
    (5, 1, 2, None, 0),  # turned: the board's low x end
    (5, 1, 3, None, 2),
    (6, 0, 1, None, 2),  # 1x6: the middle pair
    (10, 0, 2, None, None),  # a 1x1 has one knob
    # APEX-MR's press_offset k: the face's studs k and k+1
    (5, 0, 1, 0, 0),
    (5, 0, 4, 2, 2),
    (2, 0, 2, 0, 3),
    (5, 0, 1, 5, None),  # beyond the brick
    (5, 0, 7, None, None),  # not a side
    (5, 0, "1", None, None),
]


def write_task(tmp_path: Path, steps: list[dict[str, Any]]) -> Path:
    path = tmp_path / "task.json"
    path.write_text(json.dumps({str(n): s for n, s in enumerate(steps, start=1)}, indent=1))
    return path


@pytest.mark.parametrize(("brick_id", "ori", "side", "offset", "pair"), CASES)
def test_press_side_gives_the_pair_the_lab_pressed(
    tmp_path: Path, brick_id: int, ori: int, side: object, offset: int | None, pair: int | None
) -> None:
    step: dict[str, Any] = {"x": 4, "y": 4, "z": 1, "brick_id": brick_id, "ori": ori}
    step["press_side"] = side
    if offset is not None:
        step["press_offset"] = offset
    path = write_task(tmp_path, [step])
    (b,) = load_file(str(path)).bricks
    if pair is None:
        assert (b.grasp, b.grasp_given) == ("start", False)
    else:
        assert (b.grasp, b.grasp_given) == (pair, True)
    assert export_lab(load_file(str(path))) == json.loads(path.read_text())


def overhang(tmp_path: Path, side: int | None) -> Path:
    """A 1x4 on the plate and a 1x4 on it, two studs out beyond its -y end."""
    top: dict[str, Any] = {"x": 0, "y": 0, "z": 2, "brick_id": 5, "ori": 0}
    if side is not None:
        top["press_side"] = side
    return write_task(tmp_path, [{"x": 0, "y": 2, "z": 1, "brick_id": 5, "ori": 0}, top])


def test_a_press_side_is_kept_where_another_pair_would_need_no_hold(tmp_path: Path) -> None:
    """The lab pressed the overhanging end (side 3, pair 0): the compiler keeps that pair,
    which needs a hold (rejected without a support arm), where left to choose it takes a
    pair over the brick below."""
    rp = load_file(str(overhang(tmp_path, 3)))
    row = analyse_plan(rp)[1]
    assert (row.brick, row.needs_support, row.grasp) == ("b2", True, None)
    with pytest.raises(PlanError, match="support"):
        compile_plan(rp, support_arm=False)

    free = analyse_plan(load_file(str(overhang(tmp_path, None))))[1]
    assert free.needs_support is False
    assert free.grasp in (1, 2)  # the compiler's own choice, not the default pair 0
    pressed_over = load_file(str(overhang(tmp_path, 2)))
    assert pressed_over.bricks[1].grasp == 2
    row = analyse_plan(pressed_over)[1]
    assert (row.needs_support, row.grasp) == (False, None)
    compile_plan(pressed_over, support_arm=False)
