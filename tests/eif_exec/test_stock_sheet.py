"""The stock sheet of a compiled program (``eif_exec.stock_sheet``): the slots the program
uses, where they are and what goes in them; a program of another plan is refused."""

from __future__ import annotations

import pytest

from eif_exec.compiler import compile_plan
from eif_exec.core.errors import EifError
from eif_exec.plan.expand import resolve
from eif_exec.plan.loader import load_plan_file, parse_plan
from eif_exec.stock_sheet import stock_sheet
from tests.conftest import REPO

PLANS = REPO / "plans"

LISTED = """\
version: 1
name: listed
stock:
  slots:
    - {id: low, type: 2x4, at: [0, 0, 1]}
    - {id: high, type: 2x4, at: [0, 0, 2]}
bricks:
  - {type: 2x4, at: [4, 4, 1], color: "#ff0000"}
  - {type: 2x4, at: [4, 4, 2], color: [0, 0, 255]}
"""


def test_the_house_has_one_slot_per_brick_in_build_order() -> None:
    rp = resolve(load_plan_file(PLANS / "house.yaml"))
    sheet = stock_sheet(rp, compile_plan(rp))
    assert sheet.bricks == 26
    assert [s.bricks[0] for s in sheet.slots] == [b.id for b in rp.bricks]
    assert [s.slot for s in sheet.slots] == [f"s{i}" for i in range(1, 27)]
    assert {s.at[2] for s in sheet.slots} == {1}  # laid out flat on the storage plate
    assert [s.color for s in sheet.slots].count("red") == 1  # the lintel


def test_listed_slots_are_emptied_from_the_top() -> None:
    rp = resolve(parse_plan(LISTED, "listed.yaml"))
    sheet = stock_sheet(rp, compile_plan(rp))
    assert [(s.slot, s.at, s.color) for s in sheet.slots] == [
        ("high", (0, 0, 2), "#ff0000"),
        ("low", (0, 0, 1), [0, 0, 255]),
    ]


def test_a_disassembly_lists_the_slots_it_fills() -> None:
    rp = resolve(load_plan_file(PLANS / "disassemble_tower.yaml"))
    sheet = stock_sheet(rp, compile_plan(rp))
    assert sheet.mode == "disassemble"
    assert sheet.bricks == 6
    assert [b for s in sheet.slots for b in s.bricks] == ["e6", "e5", "e4", "e3", "e2", "e1"]


def test_a_program_of_another_plan_is_refused() -> None:
    house = resolve(load_plan_file(PLANS / "house.yaml"))
    tower = resolve(load_plan_file(PLANS / "tower.yaml"))
    with pytest.raises(EifError, match="not in plan house"):
        stock_sheet(house, compile_plan(tower))
