"""Repeats, includes, defaults and ids."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from eif_exec.core.errors import PlanError, SourcePos
from eif_exec.plan.expand import no_includes, resolve
from eif_exec.plan.loader import load_plan_file, parse_plan

from ...conftest import AMPLIFIER, resolve_text

WritePlan = Callable[[str, str], Path]


def test_repeat_unrolls_with_offsets_and_suffixed_ids() -> None:
    rp = resolve_text(
        """\
        version: 1
        bricks:
          - repeat: 3
            offset: [0, 2, 1]
            items: [{id: step, type: 2x4, at: [1, 1, 1]}, {type: 1x2, at: [5, 5, 1]}]
        """
    )
    assert [(b.id, b.x, b.y, b.layer) for b in rp.bricks] == [
        ("step-1", 1, 1, 1),
        ("b1", 5, 5, 1),
        ("step-2", 1, 3, 2),
        ("b2", 5, 7, 2),
        ("step-3", 1, 5, 3),
        ("b3", 5, 9, 3),
    ]
    assert all(b.pos.line == 5 for b in rp.bricks)


def test_defaults_apply_and_auto_ids_skip_explicit_ones() -> None:
    rp = resolve_text(
        """\
        version: 1
        defaults: {rot: 90, color: red, grasp: end, inspect: position}
        bricks:
          - {type: 2x4, at: [0, 0, 1], id: b2}
          - {type: 2x4, at: [0, 4, 1], rot: 0, color: 4}
          - {type: 2x4, at: [0, 8, 1]}
        """
    )
    assert [b.id for b in rp.bricks] == ["b2", "b1", "b3"]
    assert [b.rot for b in rp.bricks] == [90, 0, 90]
    assert [b.color for b in rp.bricks] == ["red", 4, "red"]
    assert {b.grasp for b in rp.bricks} == {"end"}
    assert {b.inspect for b in rp.bricks} == {"position"}


def test_include_shifts_prefixes_and_keeps_positions_in_the_included_file(
    write_plan: WritePlan,
) -> None:
    write_plan(
        "parts/leg.yaml",
        """\
        version: 1
        defaults: {color: blue}
        bricks:
          - {id: a, type: 2x2, at: [0, 0, 1]}
          - {id: b, type: 2x2, at: [0, 0, 2]}
        """,
    )
    main = write_plan(
        "table.yaml",
        """\
        version: 1
        defaults: {color: red, rot: 90}
        bricks:
          - {include: parts/leg.yaml, offset: [4, 4, 0], prefix: left-}
          - {include: parts/leg.yaml, offset: [10, 4, 0], prefix: right-}
        """,
    )
    rp = resolve(load_plan_file(main))
    assert [(b.id, b.x, b.y, b.layer, b.color, b.rot) for b in rp.bricks] == [
        ("left-a", 4, 4, 1, "blue", 90),
        ("left-b", 4, 4, 2, "blue", 90),
        ("right-a", 10, 4, 1, "blue", 90),
        ("right-b", 10, 4, 2, "blue", 90),
    ]
    assert rp.bricks[1].pos == SourcePos(str(main.parent / "parts" / "leg.yaml"), 5, 5)
    leg = str(main.parent / "parts" / "leg.yaml")
    assert rp.files == [str(main), leg, leg]  # every file read, an include once per use


def test_include_cycles_missing_files_and_inner_errors_are_reported(write_plan: WritePlan) -> None:
    write_plan("a.yaml", "version: 1\nbricks:\n  - {include: b.yaml}\n")
    write_plan("b.yaml", "version: 1\nbricks:\n  - {include: a.yaml}\n  - {include: nope.yaml}\n")
    bad = write_plan("bad.yaml", "version: 1\nbricks:\n  - {include: inner.yaml}\n")
    write_plan("inner.yaml", "version: 1\nbricks:\n  - {type: 9x9, at: [0, 0, 1]}\n")
    with pytest.raises(PlanError) as info:
        resolve(load_plan_file(bad.parent / "a.yaml"))
    text = str(info.value)
    assert "b.yaml:3:5: include cycle:" in text
    assert "a.yaml -> " in text
    assert "b.yaml:4:5: file" in text
    assert "does not exist" in text
    with pytest.raises(PlanError, match=r"inner\.yaml:3:12: brick type '9x9' is unknown"):
        resolve(load_plan_file(bad))


def test_untrusted_plans_can_refuse_includes() -> None:
    loaded = parse_plan("version: 1\nbricks: [{include: /etc/passwd}]\n", "upload.yaml")
    with pytest.raises(PlanError, match=r"upload\.yaml:2:10: include '/etc/passwd': includes are"):
        resolve(loaded, no_includes)


def test_the_expanded_size_is_counted_before_expanding_and_bounded(
    write_plan: WritePlan,
) -> None:
    """130 bytes that expand to a million bricks: refused from the tree, before a brick is
    made (the message names the size, the limit and its setting); includes count."""
    with pytest.raises(PlanError) as info:
        resolve(parse_plan(AMPLIFIER, "amp.yaml"), max_bricks=10_000, limit_name="max_bricks")
    assert str(info.value) == (
        "amp.yaml:1:1: the plan expands to 1000000 bricks (repeats multiplied, includes"
        " counted): over the limit of 10000 (setting max_bricks)"
    )
    write_plan("part.yaml", "version: 1\nbricks:\n" + "  - {type: 1x1, at: [0, 0, 1]}\n" * 3)
    main = write_plan(
        "main.yaml",
        "version: 1\nbricks:\n  - repeat: 4\n    offset: [0, 0, 0]\n"
        "    items: [{include: part.yaml}]\n",
    )
    assert len(resolve(load_plan_file(main), max_bricks=12).bricks) == 12
    with pytest.raises(PlanError, match=r"expands to 12 bricks .* over the limit of 11$"):
        resolve(load_plan_file(main), max_bricks=11)


def test_an_include_cycle_inside_big_repeats_is_refused_from_the_tree(
    write_plan: WritePlan,
) -> None:
    """The cycle is found once, by the count, not once per repetition."""
    a = write_plan(
        "a.yaml",
        "version: 1\nbricks:\n  - repeat: 1000\n    offset: [0, 0, 0]\n    items:\n"
        "      - repeat: 1000\n        offset: [0, 0, 0]\n        items: [{include: b.yaml}]\n",
    )
    write_plan("b.yaml", "version: 1\nbricks:\n  - {include: a.yaml}\n")
    with pytest.raises(PlanError) as info:
        resolve(load_plan_file(a))
    assert len(info.value.issues) == 1
    assert "include cycle" in str(info.value)
