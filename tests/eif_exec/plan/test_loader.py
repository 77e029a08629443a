"""Schema errors name the file, line and column, and say what was expected."""

from __future__ import annotations

import textwrap

import pytest

from eif_exec.core.errors import PlanError
from eif_exec.plan.loader import parse_plan


def errors_of(text: str) -> list[str]:
    with pytest.raises(PlanError) as info:
        parse_plan(textwrap.dedent(text), "plans/house.yaml")
    return [str(i) for i in info.value.issues]


def test_unknown_brick_type_points_at_the_value() -> None:
    errs = errors_of(
        """\
        version: 1
        bricks:
          - {type: 2x4, at: [0, 0, 1]}
          - type: 2x5
            at: [0, 0, 1]
        """
    )
    assert len(errs) == 1
    assert errs[0].startswith(
        "plans/house.yaml:4:11: brick type '2x5' is unknown; known types: 1x1,"
    )


def test_unknown_key_points_at_the_key_and_lists_the_allowed_ones() -> None:
    (err,) = errors_of("version: 1\nbricks:\n  - {type: 2x4, at: [0, 0, 1], colour: red}\n")
    assert err.startswith("plans/house.yaml:3:32: unknown key 'colour'; expected one of: type, at")


def test_every_problem_is_reported_in_order() -> None:
    errs = errors_of(
        """\
        version: 1
        board: {studs: [32, -1]}
        bricks:
          - {type: 2x4, at: [0, 0], rot: 45}
          - {at: [1, 1, 1]}
          - 7
        """
    )
    assert errs == [
        "plans/house.yaml:2:21: board.studs[1]: input should be greater than or equal to 1, got -1",
        "plans/house.yaml:4:21: bricks[0].at: expected [x, y, layer]: three integers, got [0, 0]",
        "plans/house.yaml:4:34: bricks[0].rot: expected 0 or 90, got 45",
        "plans/house.yaml:5:5: missing required key 'type'",
        "plans/house.yaml:6:5: bricks[2]: expected a brick (type, at), a repeat block or an "
        "include, got 7",
    ]


@pytest.mark.parametrize(
    ("text", "where", "what"),
    [
        ("", "1:1", "the plan is empty"),
        ("- 1\n", "1:1", "a plan is a mapping"),
        ("version: 2\n", "1:10", "expected 1"),
        ("version: 1\nbricks: [\n", "3:1", "YAML syntax error"),
        ("version: 1\nname: a\nname: b\n", "3:1", "duplicate key 'name'"),
        ("version: 1\nx: &a [1]\ny: *a\n", "2:4", "anchors and aliases are not supported"),
        ("version: 1\nname: !!python/object:os.system x\n", "2:7", "is not supported"),
        ("version: 1\n1: x\n", "2:1", "is not a name"),
        ("version: 1\nrepeat: " + "[" * 100 + "]" * 100 + "\n", "2:73", "deeper than"),
    ],
)
def test_refused_documents(text: str, where: str, what: str) -> None:
    (err,) = errors_of(text)
    assert err.startswith(f"plans/house.yaml:{where}: "), err
    assert what in err


def test_a_valid_plan_loads_with_defaults() -> None:
    loaded = parse_plan("version: 1\nbricks: [{type: 2x2, at: [1, 2, 1]}]\n", "p.yaml")
    assert loaded.plan.board is not None
    assert loaded.plan.board.studs == (32, 32)
    assert loaded.plan.mode == "assemble"
    assert loaded.source.value(("bricks", 0)).line == 2
