"""BrickGPT text import: the chair of the BrickGPT data set, the tolerated syntax, errors."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eif_exec.core.bricks import known_types
from eif_exec.core.errors import PlanError, SourcePos
from eif_exec.importers.brickgpt import load_brickgpt

from .support import BrickKey, assert_positions, dataset, keys, plan_bricks

CHAIR_BRICKS = 67
BRICK_LIKE = r"[0-9]{1,3}x[0-9]{1,3} ?\( ?-?[0-9]{1,7},[0-9]{1,3},[0-9]{1,3}\)"


def raised(text: str, file: str = "model.txt") -> PlanError:
    with pytest.raises(PlanError) as info:
        load_brickgpt(text, file)
    assert_positions(info.value)
    return info.value


def test_chair_imports_every_brick() -> None:
    loaded = load_brickgpt(dataset("chair.txt"), "chair.txt")
    assert len(plan_bricks(loaded)) == CHAIR_BRICKS
    assert loaded.plan.name == "chair"
    assert loaded.plan.board is not None
    assert loaded.plan.board.studs == (32, 32)
    assert keys(loaded)[0] == ("2x2", 6, 18, 1, 0)


def test_chair_brick_on_line_29_lies_along_x() -> None:
    loaded = load_brickgpt(dataset("chair.txt"), "chair.txt")
    text_line = dataset("chair.txt").split("\n")[28]
    assert text_line == "6x1 (1,19,6)"
    assert keys(loaded)[28] == ("1x6", 1, 19, 7, 90)
    assert loaded.source.value(("bricks", 28)) == SourcePos("chair.txt", 29, 1)


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("1x1 (0,0,0)", ("1x1", 0, 0, 1, 0)),
        ("1x2 (3,4,5)", ("1x2", 3, 4, 6, 0)),
        ("2x1 (3,4,5)", ("1x2", 3, 4, 6, 90)),
        ("2x2 (1,1,1)", ("2x2", 1, 1, 2, 0)),
        ("4x2 (0,0,19)", ("2x4", 0, 0, 20, 90)),
        ("2x4 (19,19,0)", ("2x4", 19, 19, 1, 0)),
    ],
)
def test_size_gives_type_and_rot(line: str, expected: BrickKey) -> None:
    assert keys(load_brickgpt(line, "one.txt")) == [expected]


def test_blank_lines_comments_and_spaces_are_tolerated() -> None:
    text = "# a chair\n\n  1x2 ( 1 , 2 , 0 )  \r\n\t# legs\n2x2(0,0,1)\n   \n"
    loaded = load_brickgpt(text, "dir/legs.txt")
    assert keys(loaded) == [("1x2", 1, 2, 1, 0), ("2x2", 0, 0, 2, 0)]
    assert loaded.plan.name == "legs"
    assert loaded.source.value(("bricks", 0)) == SourcePos("dir/legs.txt", 3, 1)
    assert loaded.source.value(("bricks", 1)) == SourcePos("dir/legs.txt", 5, 1)


def test_bad_line_is_an_error_at_its_line() -> None:
    error = raised("1x1 (0,0,0)\n1x2 (0,1,0)\nbrick at 3 4\n", "chair.txt")
    assert str(error) == "chair.txt:3:1: expected 'HxW (x,y,z)', got 'brick at 3 4'"


def test_bad_line_column_skips_indentation() -> None:
    error = raised("   1x1 (0,0)")
    assert (error.line, error.column) == (1, 4)
    assert "got '1x1 (0,0)'" in error.issues[0].message


def test_long_bad_line_is_shortened_in_the_message() -> None:
    error = raised("x" * 500)
    assert len(error.issues[0].message) < 100


def test_unknown_size_names_size_and_known_types() -> None:
    error = raised("1x1 (0,0,0)\n3x3 (0,0,0)\n")
    assert (error.line, error.column) == (2, 1)
    assert "3x3" in error.issues[0].message
    assert known_types() in error.issues[0].message


def test_huge_number_is_an_error() -> None:
    error = raised("1x1 (0,0,123456789012345678901234567890)")
    assert "too large" in error.issues[0].message


def test_every_bad_line_is_reported() -> None:
    text = "1x1 (0,0,0)\nnonsense\n3x3 (1,1,1)\n1x1 (0,0,0)\n1x1 (-1,0,0)\n"
    error = raised(text)
    assert [(i.pos.line, i.pos.column) for i in error.issues] == [(2, 1), (3, 1), (5, 1)]


def test_empty_file_has_no_bricks() -> None:
    error = raised("# nothing\n\n")
    assert "no bricks" in str(error)


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(st.text())
def test_garbage_raises_only_plan_errors(text: str) -> None:
    try:
        load_brickgpt(text, "garbage.txt")
    except PlanError as error:
        assert_positions(error)


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(st.lists(st.from_regex(BRICK_LIKE, fullmatch=True), max_size=8))
def test_brick_like_lines_raise_only_plan_errors(lines: list[str]) -> None:
    try:
        load_brickgpt("\n".join(lines), "bricks.txt")
    except PlanError as error:
        assert_positions(error)
