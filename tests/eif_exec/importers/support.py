"""Helpers shared by the importer tests."""

from __future__ import annotations

import pytest

from eif_exec.core.errors import PlanError
from eif_exec.plan.loader import LoadedPlan
from eif_exec.plan.model import Brick

from ...conftest import DATASETS

BrickKey = tuple[str, int, int, int, int]


def dataset(name: str) -> str:
    """A BrickGPT data set file's text; the test is skipped when the data sets are absent."""
    if not DATASETS.is_dir():
        pytest.skip(f"data sets folder {DATASETS} is absent")
    return (DATASETS / "brickgpt" / name).read_text(encoding="utf-8")


def plan_bricks(loaded: LoadedPlan) -> list[Brick]:
    bricks = [b for b in loaded.plan.bricks if isinstance(b, Brick)]
    assert len(bricks) == len(loaded.plan.bricks)
    return bricks


def keys(loaded: LoadedPlan) -> list[BrickKey]:
    """(type, x, y, layer, rot) of every brick, in plan order."""
    return [(b.type, *b.at, b.rot or 0) for b in plan_bricks(loaded)]


def assert_positions(error: PlanError) -> None:
    """Every issue has a position a person can go to."""
    assert error.issues
    for issue in error.issues:
        assert issue.pos.line >= 1
        assert issue.pos.column >= 1
