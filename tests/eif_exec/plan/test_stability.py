"""The stability analysis (``eif_exec.plan.stability``): hand-worked cantilevers, the
straight-down shortcut against the full linear program, rejected plans, the command."""

from __future__ import annotations

import io
import json
import textwrap
from pathlib import Path

import pytest

import eif_exec.plan.stability as stability
from eif_exec.app.cli import main
from eif_exec.plan.expand import ResolvedPlan, resolve
from eif_exec.plan.loader import parse_plan
from eif_exec.plan.stability import StabilityModel, analyse_plan
from eif_exec.sources import load_file


def _plan(body: str) -> ResolvedPlan:
    text = "version: 1\nboard: {studs: [32, 32]}\n" + textwrap.dedent(body)
    return resolve(parse_plan(text, "t.yaml"))


# a 1x4 on a 1x4 column, two studs over its end; the next one two more out
CORBEL = """\
bricks:
  - {id: base, type: 1x4, at: [4, 4, 1]}
  - {id: over, type: 1x4, at: [4, 6, 2], grasp: end}
"""


def test_a_press_on_an_overhang_loads_the_studs_by_the_lever() -> None:
    # "over" covers y 6..9 on base's y 6, 7; pressed at its end pair (y 8, 9: midpoint 9.0)
    # it tips about y 8, the overlap's edge, lever 1 stud; the clutch holds at y 6.5 and
    # 7.5 (arms 1.5 and 0.5): 15 N * 1 = p * (1.5 + 0.5), p = 7.5 N on each stud
    rows = analyse_plan(_plan(CORBEL))
    assert [r.brick for r in rows] == ["base", "over"]
    assert rows[0].max_load == 0.0
    assert rows[0].stable
    assert not rows[0].needs_support
    over = rows[1]
    assert over.max_load == pytest.approx(7.5 / stability.STUD_CAPACITY_N, rel=1e-4)
    assert over.stable
    assert over.needs_support
    assert over.joint == ("over", "base")
    # base stands on the plate: no pusher gets under it, and one under over itself would
    # take the press off the studs it seats on
    assert over.hold is None
    # a stronger stud holds it, a weaker press too; a press at the other end needs no clutch
    assert not analyse_plan(_plan(CORBEL), StabilityModel(stud_capacity_n=8.0))[1].needs_support
    assert not analyse_plan(_plan(CORBEL), StabilityModel(press_force_n=12.0))[1].needs_support
    start = analyse_plan(_plan(CORBEL.replace("grasp: end", "grasp: start")))[1]
    assert start.max_load == 0.0
    assert not start.needs_support


STAIRS = """\
bricks:
  - {id: c1, type: 2x4, at: [2, 15, 1]}
  - {id: s1, type: 2x4, at: [2, 13, 2]}
  - {id: s2, type: 2x4, at: [2, 11, 3]}
"""


def test_a_wide_brick_on_four_studs_and_a_second_level_of_overhang() -> None:
    # stairs: a 2x4 two studs over the end of a 2x4 column, pressed at its outer row
    # (y 13.5), tips about y 15; clutch at 15.5 (two studs, arm 0.5) and 16.5 (two, 1.5):
    # 15 N * 1.5 = 4 p, p = 5.625 N. The next one out presses 3.5 studs from y 15
    plan = _plan(STAIRS)
    rows = analyse_plan(plan, regrasp=False)  # every press at the first pair (row y 11 for s2)
    assert rows[1].max_load == pytest.approx(5.625 / stability.STUD_CAPACITY_N, rel=1e-4)
    assert not rows[1].needs_support
    # s2's press: 15 N * 3.5 studs about the c1 edge = 4 p (arms summed 4): p = 13.125 N
    assert rows[2].max_load == pytest.approx(13.125 / stability.STUD_CAPACITY_N, rel=1e-3)
    assert rows[2].needs_support
    assert rows[2].joint == ("s1", "c1")
    # the compiler's choice: s2 leaves its grasp to it, and its last row (y 14, 0.5 studs
    # from the c1 edge: 15 * 0.5 / 4 = 1.9 N) needs no hold; an explicit grasp is kept
    chosen = analyse_plan(plan)
    assert chosen[2].grasp == 3
    assert not chosen[2].needs_support
    assert chosen[2].max_load == pytest.approx(1.875 / stability.STUD_CAPACITY_N, abs=0.01)
    assert chosen[1].grasp is None  # it needed none
    explicit = STAIRS.replace("at: [2, 11, 3]}", "at: [2, 11, 3], grasp: start}")
    kept = analyse_plan(_plan(explicit))
    assert kept[2].needs_support
    assert kept[2].grasp is None


def test_stablelegos_contact_points_and_capacity() -> None:
    # StableLego's contact model: push and clutch at its points, each clutch at most its
    # T (100 g-force). Under the 1-wide "over" four points a stud, a quarter stud out along
    # x and y: it tips about y 7.75 (stud 7's outer point); the press at y 9.0, 1.25 out:
    # 15 N * 1.25 = c * (1.5 + 1.25 + 1.25 + 1 + 0.5 + 0.25 + 0.25 + 0), c = 3.125 N a point
    cap = stability.POINT_CAPACITY_N
    model = StabilityModel(point_capacity_n=cap)
    over = analyse_plan(_plan(CORBEL), model)[1]
    assert over.max_load == pytest.approx(3.125 / cap, rel=1e-3)  # and the weights
    assert over.joint == ("over", "base")
    # under the 2-wide s1 three, at y -1/8, 0, +1/8 of each stud's centre: it tips about
    # y 15.375, the press (y 13.5) 1.875 out; per x column the levers of rows 15 and 16 sum
    # to 0 + 1/8 + 1/4 + 1 + 9/8 + 5/4 = 3.75: 15 N * 1.875 = 2 * 3.75 c, c = 3.75 N a point.
    # It needs a hold, where 6.5 N studs take its 5.6 N (the test above)
    s1 = analyse_plan(_plan(STAIRS), model, regrasp=False)[1]
    assert s1.max_load == pytest.approx(3.75 / cap, rel=1e-3)
    assert s1.needs_support
    assert model.unit_n == cap
    with pytest.raises(ValueError, match="point_capacity_n"):
        StabilityModel(point_capacity_n=0.0)


def test_the_straight_down_shortcut_agrees_with_the_full_program(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    plan = _plan("""\
        bricks:
          - {type: 2x4, at: [0, 0, 1]}
          - {type: 2x4, at: [2, 0, 1]}
          - {type: 2x4, at: [1, 2, 2]}
          - {type: 1x4, at: [0, 1, 2], rot: 90, grasp: end}
          - {type: 2x4, at: [1, 4, 3], rot: 90, grasp: end}
          - {type: 1x6, at: [2, 3, 4], grasp: end}
          - {type: 1x1, at: [3, 4, 4]}
        """)
    fast = analyse_plan(plan)
    assert all(r.error is None for r in fast)
    assert sum(r.needs_support for r in fast) >= 1
    assert min(r.max_load or 0 for r in fast) == 0
    monkeypatch.setattr(stability._Analysis, "_straight_down", lambda self, i, x, y: False)
    full = analyse_plan(plan)
    for f, g in zip(fast, full, strict=True):
        assert f.stable == g.stable
        assert f.needs_support == g.needs_support
        # the shortcut reports the gravity load bound where the press adds none
        assert f.max_load is not None
        assert g.max_load is not None
        assert g.max_load <= f.max_load + 1e-6
        assert f.max_load == pytest.approx(g.max_load, abs=1e-3)


def test_a_structure_too_weak_for_its_own_weight_is_unstable() -> None:
    # a 1x8 held by one stud at its end: its weight (3.08 g) tips it about the stud
    plan = _plan("""\
        bricks:
          - {id: post, type: 1x1, at: [4, 4, 1]}
          - {id: arm, type: 1x8, at: [4, 4, 2]}
        """)
    rows = analyse_plan(plan, StabilityModel(stud_capacity_n=0.01))
    assert rows[0].stable
    assert not rows[1].stable
    assert not rows[1].needs_support
    assert rows[1].gravity_load is not None
    assert rows[1].gravity_load > 1


def test_a_column_taller_than_the_recursion_limit_is_analysed() -> None:
    """A load's way straight down is searched, not recursed: 2,000 bricks stacked (far fewer
    than max_bricks) each stand on the one below."""
    plan = _plan("""\
        bricks:
          - repeat: 2000
            offset: [0, 0, 1]
            items: [{type: 2x2, at: [4, 4, 1]}]
        """)
    rows = analyse_plan(plan)
    assert len(rows) == 2000
    assert all(r.stable and not r.needs_support for r in rows)


def test_a_plan_the_checks_reject_gives_every_brick_a_row() -> None:
    plan = _plan("""\
        bricks:
          - {id: a, type: 2x4, at: [0, 0, 1]}
          - {id: float, type: 2x4, at: [10, 10, 3]}
          - {id: b, type: 1x4, at: [0, 3, 2], grasp: end}
          - {id: edge, type: 2x4, at: [31, 0, 1]}
        """)
    rows = {r.brick: r for r in analyse_plan(plan)}
    assert list(rows) == ["a", "float", "b", "edge"]
    assert rows["float"].error is not None
    assert "floats" in rows["float"].error
    assert rows["edge"].error is not None
    assert "off the plate" in rows["edge"].error
    assert rows["float"].max_load is None
    assert not rows["float"].stable
    assert rows["b"].error is None
    assert rows["b"].needs_support


def test_the_lab_stairs_are_pressed_where_the_lab_pressed(datasets: Path) -> None:
    rp = load_file(str(datasets / "lab-tasks" / "assembly_tasks" / "stairs.json"))
    sides = [(b.meta or {}).get("press_side") for b in rp.bricks]
    # side 2, a 2x4's +y end: its last row; side 1, its long face: no row of ours lies
    # there, the compiler chooses
    assert [(b.grasp, b.grasp_given) for b in rp.bricks] == [
        (3, True) if s == 2 else ("start", False) for s in sides
    ]
    rows = analyse_plan(rp)
    assert all(r.stable for r in rows)
    assert all(r.grasp is None for r in rows)  # none pressed at another pair
    held = [b.id for b in rp.bricks if (b.meta or {}).get("sup_robot_id", 0) != 0]
    assert held == ["b9", "b10"]
    # the lab held b9 too, pressed at the same row: there our model finds no need
    # (docs/stability.md, "Where our default model and the lab disagree"); StableLego's
    # contact points, inside the contact face, and its 0.98 N a point do
    assert [r.brick for r in rows if r.needs_support] == ["b10"]
    assert rows[8].max_load is not None
    assert 0.2 < rows[8].max_load < 0.4
    points = StabilityModel(point_capacity_n=stability.POINT_CAPACITY_N)
    assert [r.brick for r in analyse_plan(rp, points) if r.needs_support] == held


def test_the_command_prints_one_object_per_brick(tmp_path: Path) -> None:
    path = tmp_path / "corbel.yaml"
    path.write_text("version: 1\nboard: {studs: [32, 32]}\n" + CORBEL)
    out = io.StringIO()
    assert main(["stability", str(path), "--json"], out) == 1  # one press needs support
    rows = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [r["brick"] for r in rows] == ["base", "over"]
    assert {"brick", "stable", "needs_support", "max_load"} <= set(rows[1])
    assert rows[1]["needs_support"] is True
    assert rows[1]["max_load"] > 1
    out = io.StringIO()
    assert main(["stability", str(path), "--stud-capacity", "8"], out) == 0
    assert "0 presses need support" in out.getvalue()
    assert main(["stability", str(path), "--press-force", "-1"], io.StringIO()) == 2


def test_the_compiler_presses_another_pair_or_rejects_naming_support() -> None:
    from eif_exec.compiler import compile_plan
    from eif_exec.core.errors import PlanError

    program = compile_plan(_plan(STAIRS), support_arm=False)
    place = next(s for s in program.steps if s.id == "s2/place")
    assert place.target.y_mm == pytest.approx(14.5 * 8.0)  # its last row, not y 11
    assert compile_plan(_plan(STAIRS)).steps[place.index].target.y_mm == pytest.approx(11.5 * 8)
    with pytest.raises(PlanError) as info:
        compile_plan(_plan(CORBEL), support_arm=False)  # grasp: end is the plan's
    (issue,) = info.value.issues
    assert issue.message.startswith("brick over (1x4 at [4, 6, 2]): its 15 N press loads")
    assert "needs support" in issue.message
    assert "115 % of their 6.5 N capacity" in issue.message


@pytest.mark.parametrize("name", ["stairs_rotated", "bridge"])
def test_the_local_bound_decides_as_the_whole_structure_does(
    datasets: Path, name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    rp = load_file(str(datasets / "lab-tasks" / "assembly_tasks" / f"{name}.json"))
    bounded = analyse_plan(rp)
    monkeypatch.setattr(
        stability, "_solve_press_local", lambda *a: stability._Solution(float("inf"))
    )
    exact = analyse_plan(rp)
    assert [r.needs_support for r in bounded] == [r.needs_support for r in exact]
    for b, e in zip(bounded, exact, strict=True):
        assert b.max_load is not None
        assert e.max_load is not None
        assert e.max_load - 1e-6 <= b.max_load <= e.max_load + 0.01


@pytest.mark.parametrize("name", ["bridge", "stairs"])
def test_every_press_that_needs_support_is_relieved_by_its_hold(datasets: Path, name: str) -> None:
    rp = load_file(str(datasets / "lab-tasks" / "assembly_tasks" / f"{name}.json"))
    needing = [r for r in analyse_plan(rp) if r.needs_support]
    assert needing
    for r in needing:
        assert r.hold is not None
        assert r.held_load is not None
        assert r.held_load <= 1.0
        assert r.max_load is not None
        assert r.max_load > 1.0


TIE = """\
order: {order}
bricks:
  - {{id: w, type: 1x1, at: [0, 9, 1]}}
  - {{id: p, type: 1x2, at: [0, 6, 1]}}
  - {{id: x, type: 1x4, at: [0, 4, 2], grasp: end}}
  - {{id: y, type: 1x2, at: [0, 8, 2]}}
  - {{id: s, type: 1x2, at: [0, 4, 3]}}
  - {{id: z, type: 1x4, at: [0, 6, 3]}}
"""
"""x overhangs its post p by two studs; s is pressed on that overhang. z, on x's back end
and on y (on w), ties x down: with z in place first, s's press needs no hold."""


def test_order_auto_places_a_brick_after_the_one_that_ties_its_support_down() -> None:
    from eif_exec.compiler import compile_plan
    from eif_exec.core.errors import PlanError

    with pytest.raises(PlanError) as info:
        compile_plan(_plan(TIE.format(order="plan")), support_arm=False)
    assert [i.message.split(" (")[0] for i in info.value.issues] == ["brick s"]
    # the serpentine would press s first in layer 3 (row y 4 before y 6): auto defers it
    program = compile_plan(_plan(TIE.format(order="auto")), support_arm=False)
    places = [st.brick for st in program.steps if st.kind == "place"]
    assert places.index("z") < places.index("s")
    rows = analyse_plan(_plan(TIE.format(order="auto")))
    assert [r.brick for r in rows][-2:] == ["z", "s"]
    assert not any(r.needs_support for r in rows)


def test_with_a_support_arm_the_compiler_holds_under_each_press_that_needs_it(
    tmp_path: Path,
) -> None:
    from eif_exec.compiler import compile_plan
    from eif_exec.core.errors import PlanError
    from eif_exec.program import program_from_json, program_json

    explicit = STAIRS.replace("at: [2, 11, 3]}", "at: [2, 11, 3], grasp: start}")
    program = compile_plan(_plan(explicit), support_arm=True)
    held = [st.id for st in program.steps if st.hold is not None]
    assert held == ["s2/place"]
    hold = program.steps[[st.id for st in program.steps].index("s2/place")].hold
    assert hold is not None
    # under s1's stud (2, 13), the one nearest the press with nothing below, at s1's underside
    assert (hold.frame, hold.x_mm, hold.y_mm) == ("board", 20.0, 108.0)
    assert hold.z_mm == pytest.approx(9.6)
    assert program_from_json(program_json(program)) == program
    # a press no hold seats is rejected even with a support arm
    with pytest.raises(PlanError) as info:
        compile_plan(_plan(CORBEL), support_arm=True)
    assert "no brick under it has a stud with room below" in str(info.value)
    path = tmp_path / "stairs.yaml"
    path.write_text("version: 1\nboard: {studs: [32, 32]}\n" + explicit)
    out = io.StringIO()
    assert main(["compile", str(path), "--support-arm"], out) == 0
    assert "held under 20,108,9.6" in out.getvalue()
    assert main(["compile", str(path)], io.StringIO()) == 1
