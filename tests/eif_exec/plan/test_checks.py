"""Structural checks: every impossible brick is named with the reason, before any motion."""

from __future__ import annotations

import pytest

from eif_exec.core.errors import PlanError
from eif_exec.plan.checks import check_assembly

from ...conftest import compile_text, resolve_text


def rejection(text: str) -> list[str]:
    with pytest.raises(PlanError) as info:
        compile_text(text)
    return [str(i) for i in info.value.issues]


def test_off_plate_below_plate_duplicate_ids() -> None:
    errs = rejection(
        """\
        version: 1
        board: {studs: [8, 8]}
        bricks:
          - {id: a, type: 2x4, at: [7, 0, 1]}
          - {id: a, type: 2x4, at: [0, 0, 1]}
          - {type: 2x4, at: [4, 0, 0]}
        """
    )
    assert errs == [
        "plan.yaml:4:5: brick a (2x4 at [7, 0, 1]): off the plate: it covers studs x 7..8, y 0..3 "
        "but the board has x 0..7, y 0..7",
        "plan.yaml:5:5: brick a (2x4 at [0, 0, 1]): duplicate id 'a' (first used at plan.yaml:4)",
        "plan.yaml:6:5: brick b1 (2x4 at [4, 0, 0]): layer 0 is below the plate (layer 1 stands "
        "on the plate)",
    ]


def test_overlap_names_the_other_brick() -> None:
    (err,) = rejection(
        "version: 1\nbricks:\n  - {type: 2x4, at: [0, 0, 1]}\n  - {type: 1x2, at: [1, 3, 1]}\n"
    )
    assert err == "plan.yaml:4:5: brick b2 (1x2 at [1, 3, 1]): overlaps b1 (plan.yaml:3)"


def test_floating_brick_and_plan_order() -> None:
    text = """\
        version: 1
        {order}
        bricks:
          - {{type: 2x4, at: [0, 0, 2]}}
          - {{type: 2x4, at: [0, 0, 1]}}
        """
    floats, blocked = rejection(text.format(order=""))
    assert "brick b1 (2x4 at [0, 0, 2]): floats when it is placed" in floats
    assert (
        "b2 (plan.yaml:5) below it come later in the plan: place them first or use order: auto"
        in floats
    )
    assert "brick b2 (2x4 at [0, 0, 1]): cannot be pressed into place under b1" in blocked
    program = compile_text(text.format(order="order: auto"))
    assert [s.brick for s in program.steps if s.kind == "place"] == ["b2", "b1"]


def test_brick_hanging_from_above_needs_pressing_up() -> None:
    errs = rejection(
        """\
        version: 1
        bricks:
          - {type: 2x4, at: [0, 0, 1]}
          - {type: 2x4, at: [0, 2, 2]}
          - {type: 2x2, at: [0, 5, 1], id: under}
          - {type: 2x2, at: [0, 7, 2], id: hang}
        """
    )
    assert errs == [
        "plan.yaml:5:5: brick under (2x2 at [0, 5, 1]): cannot be pressed into place under b2 "
        "(plan.yaml:4), already in place above",
        "plan.yaml:6:5: brick hang (2x2 at [0, 7, 2]): floats when it is placed: nothing on "
        "layer 1 under it, and nothing ever will be: a plan that continues a structure needs "
        "that structure as existing bricks, or its lowest layer on the plate",
    ]
    (err,) = rejection(
        """\
        version: 1
        bricks:
          - {type: 2x4, at: [0, 0, 1]}
          - {type: 2x2, at: [0, 2, 2]}
          - {type: 2x4, at: [0, 2, 3]}
          - {type: 2x2, at: [0, 4, 2], id: hang}
        """
    )
    assert err.startswith(
        "plan.yaml:6:5: brick hang (2x2 at [0, 4, 2]): hangs from b3 (plan.yaml:5)"
    )
    assert "needs pressing up from below" in err


def test_floats_until_bricks_above_are_added() -> None:
    (err,) = rejection(
        """\
        version: 1
        bricks:
          - {type: 2x4, at: [0, 0, 1]}
          - {type: 2x2, at: [0, 2, 2]}
          - {type: 2x2, at: [0, 4, 2], id: hanging}
          - {type: 2x4, at: [0, 2, 3]}
        """
    )
    assert "brick hanging (2x2 at [0, 4, 2]): floats when it is placed" in err
    assert "it only hangs from b3 (plan.yaml:6) added later above it" in err
    assert "needs pressing up from below, which a tool that presses down cannot do" in err


def test_a_site_with_one_knob_gets_a_single_knob_peek() -> None:
    program = compile_text(
        """\
        version: 1
        bricks:
          - {type: 1x1, at: [0, 0, 1]}
          - {type: 1x2, at: [4, 0, 1]}
          - {type: 1x2, at: [4, 4, 1]}
          - {type: 1x4, at: [4, 1, 2], id: bridge}
        """
    )
    steps = {s.id: s for s in program.steps}
    # the 1x1: one knob everywhere, taken in the tool's +x cavity half a stud off its axis,
    # from the side with room (its -y side is off the plate: yaw -90 puts the tool's other
    # half over (0, 1))
    one = [steps[f"b1/{k}"] for k in ("peek", "pick", "place", "inspect")]
    assert [s.knobs for s in one] == [1, 1, 1, 1]
    peek, place = steps["b1/peek"].target, steps["b1/place"].target
    assert (peek.x_mm, peek.y_mm, peek.yaw_deg) == (4.0, 8.0, -90.0)
    assert (place.x_mm, place.y_mm, place.z_mm) == (4.0, 8.0, 11.3)
    reflection = steps["b1/inspect"].reflection
    assert reflection is not None
    assert (reflection.x_mm, reflection.y_mm) == (4.0, 4.0 + 3.2)  # the ring around the knob
    # the bridge's supports are single knobs (4, 1) and (4, 4): the peek views one of them
    # where a pair's knob would be; the place engages the brick's pair as always
    assert steps["bridge/peek"].knobs == 1
    assert steps["bridge/place"].knobs == 2
    bridge_peek = steps["bridge/peek"].target
    assert (bridge_peek.x_mm, bridge_peek.y_mm, bridge_peek.z_mm) == (36.0, 8.0, 11.3)


def test_the_peek_takes_the_knobs_that_best_constrain_the_placement() -> None:
    program = compile_text(
        """\
        version: 1
        bricks:
          - {type: 1x2, at: [2, 0, 1], id: leg}
          - {type: 2x2, at: [1, 1, 2], id: cap}
          - {type: 1x1, at: [8, 4, 1], id: p1}
          - {type: 1x1, at: [8, 7, 1], id: p2}
          - {type: 1x4, at: [8, 4, 2], id: span}
        """
    )
    peeks = [s for s in program.steps if s.kind == "peek"]
    by = {s.id: s for s in peeks}
    # the cap stands on one stud, (2, 1), the leg's; the leg's other knob (2, 0) is beside
    # the cap's footprint at the same height: that pair, not the knob alone
    cap = by["cap/peek"]
    assert (cap.relation, cap.knobs) == ("neighbour_pair", 2)
    assert (cap.target.x_mm, cap.target.y_mm, cap.target.z_mm) == (20.0, 8.0, 11.3)
    # the span bridges the gap between two single-knob pillars: a peek at each, combined
    assert [s.id for s in peeks if s.brick == "span"] == ["span/peek", "span/peek-2"]
    one, two = by["span/peek"], by["span/peek-2"]
    assert one.relation == two.relation == "supports"
    assert one.knobs == two.knobs == 1
    assert two.site == one.site + "/2"
    assert two.target.y_mm - one.target.y_mm == 24.0  # the supports, 3 studs apart
    # the pillars themselves: a single knob on the plate
    assert by["p1/peek"].relation == "knob"


def test_a_1x1_beside_a_wall_is_taken_from_the_free_side() -> None:
    program = compile_text(
        """\
        version: 1
        board: {studs: [8, 8]}
        bricks:
          - {type: 2x4, at: [2, 0, 1], id: w1}
          - {type: 2x4, at: [2, 0, 2], id: w2}
          - {type: 2x4, at: [2, 0, 3], id: w3}
          - {type: 1x1, at: [4, 1, 1], id: low}
          - {type: 1x1, at: [4, 1, 2], id: high}
        """
    )
    steps = {s.id: s for s in program.steps}
    # the wall covers x 2..3 up to layer 3; below (4, 1) is (4, 0), free: the tool's
    # preferred yaw 90 puts its other half there, away from the wall
    assert steps["low/place"].target.yaw_deg == 90.0
    assert (steps["low/place"].target.x_mm, steps["low/place"].target.y_mm) == (36.0, 8.0)
    enclosed = """\
        version: 1
        board: {studs: [8, 8]}
        bricks:
          - {type: 2x4, at: [0, 0, 1]}
          - {type: 2x4, at: [3, 0, 1]}
          - {type: 1x2, at: [2, 0, 1]}
          - {type: 1x1, at: [2, 3, 1]}
          - {type: 2x4, at: [0, 0, 2], id: a}
          - {type: 2x4, at: [3, 0, 2], id: b}
          - {type: 1x2, at: [2, 0, 2], id: c}
          - {type: 1x1, at: [2, 3, 2], id: d}
          - {type: 1x1, at: [2, 2, 1], id: boxed}
        """
    (err,) = rejection(enclosed)
    assert err.startswith("plan.yaml:12:5: brick boxed (1x1 at [2, 2, 1]): the tool takes a 1x1's")
    assert "its other half has no room on any side" in err
    assert (
        "above layer 1: c (plan.yaml:10), d (plan.yaml:11), a (plan.yaml:8), "
        "b (plan.yaml:9) beside it" in err
    )
    # beside bricks on its own layer only, their knobs go into the tool's empty cavity
    alongside = compile_text(enclosed.split("          - {type: 2x4, at: [0, 0, 2]")[0]
                             + "          - {type: 1x1, at: [2, 2, 1], id: boxed}\n")  # fmt: skip
    assert [s.knobs for s in alongside.steps if s.brick == "boxed"] == [1, 1, 1, 1]


def test_peek_falls_back_to_a_supported_pair_when_the_grasp_end_overhangs() -> None:
    program = compile_text(
        """\
        version: 1
        bricks:
          - {type: 2x4, at: [0, 0, 1]}
          - {type: 2x4, at: [0, 2, 2], grasp: end}
        """
    )
    peek = program.steps[4]
    assert peek.kind == "peek"
    assert (peek.target.x_mm, peek.target.y_mm) == (8.0, 20.0)  # pair in row y=2, over b1
    place = program.steps[6]
    assert (place.target.x_mm, place.target.y_mm) == (8.0, 44.0)  # the engaged end, row y=5


def test_existing_structure_must_be_sound() -> None:
    errs = rejection(
        """\
        version: 1
        existing:
          - {type: 2x4, at: [0, 0, 1]}
          - {type: 2x4, at: [0, 0, 1]}
          - {type: 2x2, at: [9, 9, 3]}
        bricks:
          - {type: 2x4, at: [0, 0, 2]}
        """
    )
    assert errs == [
        "plan.yaml:4:5: brick e2 (2x4 at [0, 0, 1]): overlaps e1 (plan.yaml:3)",
        "plan.yaml:5:5: brick e3 (2x2 at [9, 9, 3]): is not connected to the plate through the "
        "bricks of the existing structure",
    ]


def test_disassembly_order_and_rules() -> None:
    base = """\
        version: 1
        mode: disassemble
        {order}
        existing:
          - {{type: 2x4, at: [0, 0, 1]}}
          - {{type: 2x4, at: [0, 2, 2]}}
          - {{type: 1x1, at: [10, 10, 1]}}
        bricks:
          - {{type: 2x4, at: [0, 0, 1]}}
          - {{type: 2x4, at: [0, 2, 2]}}
        """
    (err,) = rejection(base.format(order=""))
    assert err == (
        "plan.yaml:9:5: brick e1 (2x4 at [0, 0, 1]): cannot be removed while e2 (plan.yaml:6) "
        "above it is in place"
    )
    program = compile_text(base.format(order="order: auto").replace("1x1", "1x2"))
    assert [s.id for s in program.steps] == [
        f"{b}/{k}" for b in ("e2", "e1") for k in ("peek", "peek-slot", "pick", "place")
    ]
    (err,) = rejection(
        "version: 1\nmode: disassemble\nexisting: [{type: 2x4, at: [0, 0, 1]}]\n"
        "bricks: [{type: 2x4, at: [0, 1, 1]}]\n"
    )
    assert err == (
        "plan.yaml:4:10: brick b1 (2x4 at [0, 1, 1]): is not part of the existing structure"
    )
    ones = compile_text("version: 1\nmode: disassemble\nexisting: [{type: 1x1, at: [1, 1, 1]}]\n")
    assert [(s.id, s.kind, s.knobs) for s in ones.steps] == [
        ("e1/peek", "peek", 1),
        ("e1/peek-slot", "peek", 1),
        ("e1/pick", "pick", 1),
        ("e1/place", "place", 1),
    ]


def test_a_bridges_farthest_supports_in_view_are_one_spanning_pair() -> None:
    rp = resolve_text(
        """\
        version: 1
        bricks:
          - {type: 1x1, at: [8, 4, 1], id: p1}
          - {type: 1x1, at: [8, 6, 1], id: p2}
          - {type: 1x3, at: [8, 4, 2], id: span}
        """
    )
    span = check_assembly(rp.board.studs, rp.existing, rp.bricks)[-1]
    assert (span.peek_kind, span.peeks) == ("supports", (((8, 4),), ((8, 6),)))
    asked: list[int] = []

    def two_studs(n: int) -> bool:
        asked.append(n)
        return n == 2

    span = check_assembly(rp.board.studs, rp.existing, rp.bricks, two_studs)[-1]
    assert (span.peek_kind, span.peeks) == ("spanning_pair", (((8, 4), (8, 6)),))
    assert asked == [2]  # only the bridge asks, for its supports' spacing
    out_of_view = check_assembly(rp.board.studs, rp.existing, rp.bricks, lambda n: n == 3)[-1]
    assert out_of_view.peek_kind == "supports"
