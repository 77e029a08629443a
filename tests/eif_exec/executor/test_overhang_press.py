"""A press on an overhang, built by the executor on the simulated cell: unsupported it pulls
the studs below out (the contact model breaks the joint, ``sim.contact``), held from below
it does not. The program is compiled without the stability analysis (``compile_plan``'s
default): with it, the plan is rejected before motion (``tests/eif_exec/plan``). The hold is
set on the simulated world by the test, where a support arm would hold: no executor drives
one yet."""

from __future__ import annotations

from eif_exec.core.geometry import STUD_PITCH_MM
from eif_exec.executor.runner import Job
from sim.world import SupportHold
from tests.eif_exec.executor.conftest import misplaced_bricks, rig

# mid overhangs base by two studs (y 8, 9); top is pressed at its first pair (y 8, 9), on
# that overhang: 7.5 N on each of base's two studs under mid at the 15 N press, over 6.5 N
OVERHANG = """
version: 1
name: press-on-an-overhang
board: {studs: [16, 16], pose: {x_mm: 300.0}}
stock: {studs: [16, 16], pose: {y_mm: -200.0}}
bricks:
  - {id: base, type: 1x4, at: [4, 4, 1]}
  - {id: mid, type: 1x4, at: [4, 6, 2]}
  - {id: top, type: 1x4, at: [4, 8, 3]}
"""


def test_an_unsupported_press_on_an_overhang_breaks_it_in_the_simulator() -> None:
    with rig(OVERHANG, seed=3) as r:
        Job("j", r.program, r.cell, r.bus).run()
        broken = [e for e in r.world.events if e.kind == "joint_broken"]
        assert [e.brick for e in broken] == ["mid"]
        assert r.world.brick("mid").loose
        assert "mid" in misplaced_bricks(r.plan, r.world)  # it stays broken


def test_the_same_press_held_from_below_does_not_break() -> None:
    with rig(OVERHANG, seed=3) as r:
        # under mid's stud (4, 8), at mid's underside: where the stability analysis holds
        r.world.support = SupportHold("board", 4.5 * STUD_PITCH_MM, 8.5 * STUD_PITCH_MM, 2)
        result = Job("j", r.program, r.cell, r.bus).run()
        assert result.state == "completed", result
        assert not [e for e in r.world.events if e.kind == "joint_broken"]
        assert r.world.brick("mid").seated
        assert misplaced_bricks(r.plan, r.world) == []
