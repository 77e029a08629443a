"""Every example plan in plans/ validates and compiles."""

from __future__ import annotations

from pathlib import Path

import pytest

from eif_exec.compiler import compile_plan
from eif_exec.sources import load_file

from .conftest import PLANS

EXAMPLES = sorted(PLANS.rglob("*.yaml"))


def test_the_required_examples_exist() -> None:
    names = {p.stem for p in EXAMPLES}
    assert {"tower", "wall", "pyramid", "house", "gate", "disassemble_tower"} <= names


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: str(p.relative_to(PLANS)))
def test_example_compiles(path: Path) -> None:
    program = compile_plan(load_file(str(path)))
    assert program.bricks > 0
    kinds = {s.kind for s in program.steps}
    assert kinds >= {"peek", "pick", "place"}
