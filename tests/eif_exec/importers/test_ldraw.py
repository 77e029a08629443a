"""LDraw import: the BrickGPT chair, rotations, colours, MPD submodels and every error."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eif_exec.core.errors import PlanError, SourcePos
from eif_exec.importers import ldraw
from eif_exec.importers.brickgpt import load_brickgpt
from eif_exec.importers.ldraw import LDU_PER_LAYER, LDU_PER_STUD, load_ldraw
from eif_exec.plan.loader import LoadedPlan

from .support import assert_positions, dataset, keys, plan_bricks

IDENTITY = "1 0 0 0 1 0 0 0 1"
TURN_90 = "0 0 1 0 1 0 -1 0 0"
TURN_180 = "-1 0 0 0 1 0 0 0 -1"
TURN_270 = "0 0 -1 0 1 0 1 0 0"

ColouredKey = tuple[str, int, int, int, int, object]


def coloured(loaded: LoadedPlan) -> list[ColouredKey]:
    return [(b.type, *b.at, b.rot or 0, b.color) for b in plan_bricks(loaded)]


def lines(*rows: str) -> str:
    return "\n".join(rows) + "\n"


def raised(text: str, file: str = "model.ldr") -> PlanError:
    with pytest.raises(PlanError) as info:
        load_ldraw(text, file)
    assert_positions(info.value)
    return info.value


def test_chair_ldr_matches_chair_txt() -> None:
    from_ldraw = load_ldraw(dataset("chair.ldr"), "chair.ldr")
    from_text = load_brickgpt(dataset("chair.txt"), "chair.txt")
    assert len(keys(from_ldraw)) == len(keys(from_text))
    assert set(keys(from_ldraw)) == set(keys(from_text))
    assert from_ldraw.plan.name == "chair"
    assert {b.color for b in plan_bricks(from_ldraw)} == {115}
    assert from_ldraw.source.value(("bricks", 1)) == SourcePos("chair.ldr", 3, 1)


def test_small_model_rotations_colours_and_names() -> None:
    text = lines(
        "0 Small test model",
        "0 Name: small.ldr",
        f"1 4 10 -24 10 {IDENTITY} 3005.dat",
        f"1 14 30 -24 20 {TURN_90} parts\\3004.DAT",
        "0 STEP",
        f"1 0x2FF8000 40 -24 30 {IDENTITY} 3004.dat",
        f"1 16 40 -48 40 {TURN_180} 3001.dat",
        f"  1 1 10 -48 80 {TURN_270} 3010",
        "2 24 0 0 0 20 0 0",
        "3 16 0 0 0 20 0 0 0 0 20",
        "4 16 0 0 0 20 0 0 20 0 20 0 0 20",
        "5 24 0 0 0 0 -24 0 20 0 0 -20 0 0",
        "",
    )
    loaded = load_ldraw(text, "models/small.ldr")
    assert loaded.plan.name == "small"
    assert coloured(loaded) == [
        ("1x1", 0, 0, 1, 0, 4),
        ("1x2", 1, 0, 1, 0, 14),
        ("1x2", 1, 1, 1, 90, "#ff8000"),
        ("2x4", 0, 1, 2, 90, 16),
        ("1x4", 0, 2, 2, 0, 1),
    ]
    positions = [loaded.source.value(("bricks", i)) for i in range(5)]
    assert [(p.line, p.column) for p in positions] == [(3, 1), (4, 1), (6, 1), (7, 1), (8, 3)]


def test_model_centred_on_the_origin_is_shifted_onto_the_board() -> None:
    text = lines(
        f"1 4 -20 -24 -20 {IDENTITY} 3003.dat",
        f"1 4 20 -48 20 {IDENTITY} 3003.dat",
        f"1 4 -40 -72 70 {IDENTITY} 3004.dat",
    )
    assert keys(load_ldraw(text, "centred.ldr")) == [
        ("2x2", 1, 0, 1, 0),
        ("2x2", 3, 2, 2, 0),
        ("1x2", 0, 5, 3, 90),
    ]


def test_ground_level_is_the_lowest_brick() -> None:
    text = lines(f"1 4 20 -240 20 {IDENTITY} 3003.dat", f"1 4 20 -264 20 {IDENTITY} 3003.dat")
    assert keys(load_ldraw(text, "high.ldr")) == [("2x2", 0, 0, 1, 0), ("2x2", 0, 0, 2, 0)]


def test_mpd_submodel_used_twice_is_composed() -> None:
    text = lines(
        "0 FILE main.ldr",
        "0 Name: main.ldr",
        f"1 4 0 0 0 {IDENTITY} leg.ldr",
        f"1 2 100 -24 40 {TURN_90} Leg.LDR",
        f"1 16 200 0 20 {IDENTITY} 3003.dat",
        "0 NOFILE",
        "0 FILE leg.ldr",
        f"1 16 20 0 10 {IDENTITY} 3004.dat",
        f"1 14 10 -24 10 {IDENTITY} 3005.dat",
        "0 NOFILE",
    )
    loaded = load_ldraw(text, "legs.mpd")
    assert loaded.plan.name == "legs"
    assert coloured(loaded) == [
        ("1x2", 0, 0, 1, 90, 4),
        ("1x1", 0, 0, 2, 0, 14),
        ("1x2", 5, 0, 2, 0, 2),
        ("1x1", 5, 1, 3, 0, 14),
        ("2x2", 9, 0, 1, 0, 16),
    ]
    lines_of_bricks = [loaded.source.value(("bricks", i)).line for i in range(5)]
    assert lines_of_bricks == [8, 9, 8, 9, 5]


def test_nested_submodels_compose_turns_and_inherit_colour() -> None:
    text = lines(
        "0 FILE top.ldr",
        f"1 1 0 0 0 {TURN_90} mid.ldr",
        f"1 16 10 0 10 {IDENTITY} 3005.dat",
        "0 FILE mid.ldr",
        f"1 16 40 0 0 {TURN_90} leaf.ldr",
        "0 FILE leaf.ldr",
        f"1 16 40 0 10 {IDENTITY} 3004.dat",
    )
    assert coloured(load_ldraw(text, "nested.mpd")) == [
        ("1x2", 0, 0, 1, 90, 1),
        ("1x1", 3, 3, 1, 0, 16),
    ]


def test_submodel_name_may_contain_spaces() -> None:
    text = lines(
        "0 FILE Main Model.ldr",
        f"1 4 0 0 0 {IDENTITY} my leg.LDR  ",
        "0 FILE My Leg.ldr",
        f"1 16 10 0 10 {IDENTITY} 3005.dat",
    )
    assert coloured(load_ldraw(text, "spaces.mpd")) == [("1x1", 0, 0, 1, 0, 4)]


def test_unused_submodel_adds_nothing() -> None:
    text = lines(
        "0 FILE main.ldr",
        f"1 4 10 0 10 {IDENTITY} 3005.dat",
        "0 FILE spare.ldr",
        f"1 4 10 0 10 {IDENTITY} 3001.dat",
    )
    assert keys(load_ldraw(text, "spare.mpd")) == [("1x1", 0, 0, 1, 0)]


def test_submodel_placed_many_times_expands_every_copy() -> None:
    copies = 100
    placements = [f"1 4 {40 * i} 0 0 {IDENTITY} row.ldr" for i in range(copies)]
    row = [f"1 16 20 {-LDU_PER_LAYER * k} 10 {IDENTITY} 3004.dat" for k in range(50)]
    text = lines("0 FILE main.ldr", *placements, "0 FILE row.ldr", *row)
    expanded = load_ldraw(text, "rows.mpd")
    assert len(expanded.plan.bricks) == copies * 50


def test_long_file_reads_every_brick() -> None:
    count = 5_000
    rows = [
        f"1 4 {LDU_PER_STUD * (i % 90) + 10} 0 {LDU_PER_STUD * (i // 90) + 10} {IDENTITY} 3005"
        for i in range(count)
    ]
    loaded = load_ldraw(lines(*rows, "0 STEP"), "long.ldr")
    assert len(loaded.plan.bricks) == count


def test_unsupported_parts_are_listed_by_line() -> None:
    text = lines(
        f"1 4 10 0 10 {IDENTITY} 3005.dat",
        f"1 4 20 0 40 {IDENTITY} 3020.dat",
        "0 STEP",
        f"1 4 20 0 40 {IDENTITY} 3040b.dat",
        f"1 4 20 0 40 {IDENTITY} foo.ldr",
    )
    error = raised(text)
    assert [i.pos.line for i in error.issues] == [2, 4, 5]
    first = error.issues[0].message
    assert first.startswith("unsupported part 3020.dat (not a basic brick; supported: 3005 1x1, ")
    assert "3001 2x4" in first
    assert "unsupported part 3040b.dat" in error.issues[1].message
    assert "unsupported part foo.ldr" in error.issues[2].message


@pytest.mark.parametrize(
    "matrix",
    [
        "1 0 0 0 0 -1 0 1 0",  # tilted: a quarter turn about X
        "0.7071 0 0.7071 0 1 0 -0.7071 0 0.7071",  # 45 degrees about Y
        "-1 0 0 0 1 0 0 0 1",  # mirrored
        "2 0 0 0 1 0 0 0 2",  # scaled
        "1 0 0 0 -1 0 0 0 -1",  # upside down
    ],
)
def test_matrix_other_than_a_quarter_turn_about_y_is_an_error(matrix: str) -> None:
    error = raised(lines(f"1 4 10 0 10 {IDENTITY} 3005.dat", f"1 4 10 0 10 {matrix} 3005.dat"))
    assert (error.line, error.column) == (2, 13)
    assert "not a rotation about the vertical axis" in str(error)


def test_matrix_within_rounding_is_accepted() -> None:
    text = lines("1 4 10 0 20 0.0000001 0 1 0 1 0 -0.9999999 0 0 3004.dat")
    assert keys(load_ldraw(text, "round.ldr")) == [("1x2", 0, 0, 1, 0)]


@pytest.mark.parametrize(
    ("row", "message"),
    [
        (f"1 4 5 0 10 {IDENTITY} 3005.dat", "not on the stud grid"),
        (f"1 4 10 0 30 {IDENTITY} 3003.dat", "not on the stud grid"),
        (f"1 4 20 0 10 {TURN_90} 3004.dat", "not on the stud grid"),
        (f"1 4 10 -12 10 {IDENTITY} 3005.dat", "not on a brick layer"),
    ],
)
def test_off_grid_position_is_an_error(row: str, message: str) -> None:
    error = raised(lines("0 off grid", row))
    assert (error.line, error.column) == (2, 1)
    assert message in str(error)


def test_off_grid_brick_in_submodel_points_into_the_submodel() -> None:
    text = lines(
        "0 FILE main.ldr",
        f"1 4 10 0 0 {IDENTITY} sub.ldr",
        "0 FILE sub.ldr",
        f"1 4 10 0 10 {IDENTITY} 3005.dat",
    )
    error = raised(text)
    assert [i.pos.line for i in error.issues] == [4]
    assert "X=20" in str(error)


def test_submodel_cycle_is_an_error() -> None:
    text = lines(
        "0 FILE a.ldr",
        f"1 4 10 0 10 {IDENTITY} 3005.dat",
        f"1 4 0 0 0 {IDENTITY} b.ldr",
        "0 FILE b.ldr",
        f"1 4 0 -24 0 {IDENTITY} A.ldr",
    )
    error = raised(text)
    assert len(error.issues) == 1
    assert str(error) == "model.ldr:5:1: submodel cycle: a.ldr -> b.ldr -> a.ldr"


def test_submodel_including_itself_is_an_error() -> None:
    text = lines("0 FILE a.ldr", f"1 4 0 0 0 {IDENTITY} a.ldr")
    assert str(raised(text)) == "model.ldr:2:1: submodel cycle: a.ldr -> a.ldr"


def test_submodels_nested_too_deep_are_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ldraw, "MAX_NESTING", 3)
    chain = [f"0 FILE m{k}.ldr\n1 4 0 0 0 {IDENTITY} m{k + 1}.ldr" for k in range(4)]
    text = lines(*chain, "0 FILE m4.ldr", f"1 4 10 0 10 {IDENTITY} 3005.dat")
    assert str(raised(text)) == "model.ldr:6:1: submodels nested more than 3 deep"


def test_model_expanding_to_too_many_bricks_is_an_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ldraw, "MAX_BRICKS", 5)
    text = lines(
        "0 FILE main.ldr",
        *[f"1 4 {40 * k} 0 0 {IDENTITY} pair.ldr" for k in range(3)],
        "0 FILE pair.ldr",
        f"1 4 20 0 10 {IDENTITY} 3004.dat",
        f"1 4 20 -24 10 {IDENTITY} 3004.dat",
    )
    assert str(raised(text)) == "model.ldr:4:1: model has more than 5 bricks"


@pytest.mark.parametrize(
    ("row", "column", "message"),
    [
        ("1 4 10 0 10 1 0 0 0 1 0 0 0 1", 1, "got 14 fields"),
        ("1", 1, "expected '1 <colour> x y z a b c d e f g h i <file>'"),
        (f"1 4 10 zero 10 {IDENTITY} 3005.dat", 8, "expected a number, got 'zero'"),
        (f"1 4 10 nan 10 {IDENTITY} 3005.dat", 8, "expected a number, got 'nan'"),
        (f"1 4 1e999 0 10 {IDENTITY} 3005.dat", 5, "expected a number, got '1e999'"),
        (f"1 red 10 0 10 {IDENTITY} 3005.dat", 3, "expected an LDraw colour code, got 'red'"),
        (f"   1 -4 10 0 10 {IDENTITY} 3005.dat", 6, "expected an LDraw colour code"),
        ("3 4 0 0 0 1 1", 1, "a type 3 line has 11 fields, not 7"),
        ("2 4 0 0 0 1 x 1", 13, "expected a number, got 'x'"),
        ("7 4 0 0 0", 1, "unknown line type '7'"),
        ("0 FILE", 1, "expected '0 FILE <name>'"),
    ],
)
def test_malformed_line_is_an_error_at_its_column(row: str, column: int, message: str) -> None:
    error = raised(lines(f"1 4 10 0 10 {IDENTITY} 3005.dat", row))
    assert (error.line, error.column) == (2, column)
    assert message in error.issues[0].message


def test_submodel_defined_twice_is_an_error() -> None:
    text = lines("0 FILE a.ldr", f"1 4 10 0 10 {IDENTITY} 3005.dat", "0 FILE A.LDR")
    assert str(raised(text)) == (
        "model.ldr:3:1: submodel 'A.LDR' is defined twice (first at line 1)"
    )


def test_every_bad_line_is_reported() -> None:
    text = lines(
        f"1 4 10 0 10 {IDENTITY} 3020.dat",
        "1 4 10 0",
        f"1 4 15 0 10 {IDENTITY} 3005.dat",
        "1 4 10 0 10 1 0 0 0 0 1 0 1 0 3005.dat",
    )
    assert [i.pos.line for i in raised(text).issues] == [1, 2, 3, 4]


def test_empty_model_has_no_bricks() -> None:
    error = raised(lines("0 just a comment", "2 24 0 0 0 20 0 0"))
    assert (error.line, error.column) == (1, 1)
    assert "no bricks" in str(error)


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(st.text())
def test_garbage_raises_only_plan_errors(text: str) -> None:
    try:
        load_ldraw(text, "garbage.ldr")
    except PlanError as error:
        assert_positions(error)


TURNS = [IDENTITY, TURN_90, TURN_180, TURN_270]


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(
    st.lists(
        st.tuples(st.integers(-5, 5), st.integers(-5, 5), st.integers(0, 5), st.integers(0, 3)),
        min_size=1,
        max_size=10,
    )
)
def test_one_by_two_bricks_land_on_their_studs(rows: list[tuple[int, int, int, int]]) -> None:
    def row(i: int, j: int, level: int, turns: int) -> str:
        along_x, along_y = (2, 1) if turns % 2 == 0 else (1, 2)
        centre_x = LDU_PER_STUD * i + along_x * LDU_PER_STUD // 2
        centre_z = LDU_PER_STUD * j + along_y * LDU_PER_STUD // 2
        return f"1 4 {centre_x} {-LDU_PER_LAYER * level} {centre_z} {TURNS[turns]} 3004.dat"

    shift_x = max(0, -min(r[0] for r in rows))
    shift_y = max(0, -min(r[1] for r in rows))
    ground = min(r[2] for r in rows)
    expected = [
        ("1x2", i + shift_x, j + shift_y, level - ground + 1, 90 if turns % 2 == 0 else 0)
        for i, j, level, turns in rows
    ]
    assert keys(load_ldraw(lines(*(row(*r) for r in rows)), "grid.ldr")) == expected


COLOUR = st.sampled_from(["4", "16", "0x2FF0000"])
ACROSS = st.sampled_from(["-20", "0", "10", "20", "30"])
HEIGHT = st.sampled_from(["0", "-24", "-48", "-12"])
MATRIX = st.sampled_from([*TURNS, "1 0 0 0 0 1 0 1 0"])
NAME = st.sampled_from(["3005.dat", "3004.dat", "3001.DAT", "3020.dat", "a.ldr", "b.ldr"])
TYPE1 = st.builds("1 {} {} {} {} {} {}".format, COLOUR, ACROSS, HEIGHT, ACROSS, MATRIX, NAME)
META = st.sampled_from(["0 FILE a.ldr", "0 FILE b.ldr", "0 STEP", "", "2 24 0 0 0 1 1 1"])


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(st.lists(TYPE1 | META, max_size=12))
def test_ldraw_like_lines_raise_only_plan_errors(rows: list[str]) -> None:
    try:
        load_ldraw("\n".join(rows), "tokens.mpd")
    except PlanError as error:
        assert_positions(error)
