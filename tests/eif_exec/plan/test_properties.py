"""Property tests: whatever a user writes, the result is a program or a positioned PlanError."""

from __future__ import annotations

from typing import Any

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from eif_exec.compiler import compile_plan
from eif_exec.core.bricks import brick_type
from eif_exec.core.errors import PlanError
from eif_exec.plan.expand import no_includes, resolve
from eif_exec.plan.loader import parse_plan
from eif_exec.program import Program

from ...conftest import PLANS

SEED_PLANS = [p.read_text() for p in sorted(PLANS.glob("*.yaml"))]
KEYS = ["type", "at", "rot", "id", "bricks", "repeat", "offset", "items", "board", "studs",
        "version", "mode", "order", "existing", "stock", "slots", "grasp", "inspect", "color",
        "include", "defaults", "pose", "x_mm", "meta", "gap"]  # fmt: skip
SCALARS = st.one_of(
    st.integers(-5, 40),
    st.sampled_from(["2x4", "1x2", "1x1", "2x5", "auto", "plan", "end", 90, 0, 1, "-", ""]),
    st.booleans(),
    st.none(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=5),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.sampled_from(KEYS), inner, max_size=4)
    ),
    max_leaves=25,
)


def outcome(text: str) -> Program | PlanError:
    """Compile ``text`` or return its PlanError; anything else propagates and fails the test."""
    try:
        return compile_plan(resolve(parse_plan(text, "fuzz.yaml"), no_includes))
    except PlanError as exc:
        return exc


def check(text: str) -> None:
    result = outcome(text)
    if isinstance(result, PlanError):
        assert result.issues
        for issue in result.issues:
            assert issue.pos.file == "fuzz.yaml"
            assert issue.pos.line >= 1
            assert issue.pos.column >= 1
            assert issue.message
    else:
        assert len({s.id for s in result.steps}) == len(result.steps)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(SEED_PLANS), st.data())
def test_mutated_plans_give_a_program_or_a_positioned_error(seed: str, data: st.DataObject) -> None:
    text = seed
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["delete", "insert", "swap", "dup"]))
        lines = text.splitlines(keepends=True)
        i = data.draw(st.integers(0, max(len(text) - 1, 0)))
        if op == "delete":
            n = data.draw(st.integers(1, 8))
            text = text[:i] + text[i + n :]
        elif op == "insert":
            text = text[:i] + data.draw(st.sampled_from(list(":[]{},-#&*!|>'\"\t 0x9"))) + text[i:]
        elif op == "swap" and len(lines) > 1:
            j = data.draw(st.integers(0, len(lines) - 1))
            k = data.draw(st.integers(0, len(lines) - 1))
            lines[j], lines[k] = lines[k], lines[j]
            text = "".join(lines)
        elif lines:
            j = data.draw(st.integers(0, len(lines) - 1))
            lines.insert(j, lines[j])
            text = "".join(lines)
    check(text)


def _plan_like(value: Any) -> dict[str, Any]:
    base: dict[str, Any] = {"version": 1}
    if isinstance(value, dict):
        base.update(value)
    else:
        base["bricks"] = value
    return base


@settings(max_examples=300, deadline=None)
@given(VALUES)
def test_random_documents_give_a_program_or_a_positioned_error(value: Any) -> None:
    check(yaml.safe_dump(_plan_like(value)))
    check(yaml.safe_dump(value))


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["1x2", "1x4", "2x2", "2x4", "1x1"]),
            st.integers(-1, 9),
            st.integers(-1, 9),
            st.integers(0, 4),
            st.sampled_from([0, 90]),
        ),
        max_size=25,
    ),
    st.sampled_from(["plan", "auto"]),
    st.sampled_from(["assemble", "disassemble"]),
)
def test_random_structures_compile_or_are_rejected_before_motion(
    bricks: list[tuple[str, int, int, int, int]], order: str, mode: str
) -> None:
    key = "bricks" if mode == "assemble" else "existing"
    items = "".join(
        f"  - {{type: {t}, at: [{x}, {y}, {z}], rot: {r}}}\n" for t, x, y, z, r in bricks
    )
    text = f"version: 1\nmode: {mode}\norder: {order}\nboard: {{studs: [10, 10]}}\n{key}:\n{items}"
    if not bricks:
        text = text.replace(f"{key}:\n", "")
    result = outcome(text)
    check(text)
    if isinstance(result, Program) and mode == "assemble":
        # every placed brick has its support placed before it
        placed: set[tuple[int, int, int]] = set()
        for step in result.steps:
            if step.kind == "place":
                x0, y0, layer = step.at
                cells = brick_type(step.brick_type).footprint(x0, y0, step.rot)
                assert layer == 1 or any((x, y, layer - 1) in placed for x, y in cells)
                placed.update((x, y, layer) for x, y in cells)
