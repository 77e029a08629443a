"""Shared fixtures: the repository's plans and the shared reference datasets."""

from __future__ import annotations

import textwrap
from collections.abc import Callable
from pathlib import Path

import pytest

from eif_exec.compiler import compile_plan
from eif_exec.plan.expand import ResolvedPlan, resolve
from eif_exec.plan.loader import parse_plan
from eif_exec.program import Program

REPO = Path(__file__).resolve().parents[1]
PLANS = REPO / "plans"
DATASETS = REPO.parent / "shared" / "datasets"


@pytest.fixture
def datasets() -> Path:
    """The shared reference data; skips only where the folder is absent."""
    if not DATASETS.is_dir():
        pytest.skip(f"{DATASETS} is absent")
    return DATASETS


def resolve_text(text: str, name: str = "plan.yaml") -> ResolvedPlan:
    """A plan from inline YAML (dedented), flattened."""
    return resolve(parse_plan(textwrap.dedent(text), name))


def compile_text(text: str, name: str = "plan.yaml") -> Program:
    return compile_plan(resolve_text(text, name))


@pytest.fixture
def write_plan(tmp_path: Path) -> Callable[[str, str], Path]:
    """Write a dedented plan file under a temporary folder and return its path."""

    def write(name: str, text: str) -> Path:
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text), encoding="utf-8")
        return path

    return write
