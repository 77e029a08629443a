"""The docs' figure tables are what their result files render to
(``benchmarks/render_docs.py``, ``make docs``): a table edited by hand, a result run again
without ``make docs``, or a marker naming a result that does not exist fails here."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

sys.path.insert(0, str(REPO / "benchmarks"))

from render_docs import DOCS, OPEN, RESULTS, RenderError, render_block, render_text, run

RESULT = {
    "name": "made-up",
    "command": ".venv/bin/python benchmarks/bench_made_up.py --n 3",
    "commit": "abc1234",
    "dirty": False,
    "date": "2026-01-02T03:04:05Z",
    "seconds": 1.5,
    "machine": {"cores": 2, "load_start": [0.5, 0.4, 0.3], "load_end": [1.25, 0.5, 0.3]},
    "targets": {"latency ms": "<= 5 ms"},
    "figures": {
        "latency ms": 4.25,
        "found": "16/16",
        "ok": True,
        "missing": None,
        "rows": [{"size": 1000, "s": 0.065}, {"size": 10000, "s": 0.637, "note": "a|b"}],
    },
}
FOOTER = (
    "Measured by `.venv/bin/python benchmarks/bench_made_up.py --n 3` on 2026-01-02 03:04:05"
    " UTC, commit abc1234, 2 cores, load average 0.5 at the start, 1.25 at the end."
)


@pytest.fixture
def results(tmp_path: Path) -> Path:
    (tmp_path / "made-up.json").write_text(json.dumps(RESULT), encoding="utf-8")
    return tmp_path


def test_every_marked_table_in_the_docs_is_what_its_result_renders_to() -> None:
    docs = sorted(DOCS.glob("*.md"))
    marked = [d for d in docs if any(OPEN.match(x.strip()) for x in d.read_text().split("\n"))]
    assert DOCS / "performance.md" in marked  # the figures at a glance are rendered
    assert run(docs, RESULTS, check=True) == []


def test_scalars_render_with_their_targets_and_the_footer() -> None:
    assert render_block(RESULT) == [
        "| figure | value | target |",
        "| --- | --- | --- |",
        "| latency ms | 4.25 | <= 5 ms |",
        "| found | 16/16 | - |",
        "| ok | yes | - |",
        "| missing | - | - |",
        "",
        FOOTER,
    ]


def test_a_table_renders_every_column_of_its_rows() -> None:
    assert render_block(RESULT, "rows")[:4] == [
        "| size | s | note |",
        "| --- | --- | --- |",
        "| 1000 | 0.065 | - |",
        "| 10000 | 0.637 | a\\|b |",
    ]


def test_a_stale_table_is_found_and_rendered_again(results: Path) -> None:
    doc = (
        "# Figures\n\n<!-- results: made-up:rows -->\n| size | s |\n| 1 | 2 |\n<!-- /results -->\n"
    )
    new, changed = render_text(doc, results, "doc.md")
    assert changed == ["doc.md:3: made-up:rows"]
    assert new.split("\n")[3:8] == render_block(RESULT, "rows")[:5]
    assert render_text(new, results, "doc.md") == (new, [])  # rendered: nothing changes


def test_a_figure_changed_in_the_result_makes_the_check_fail(results: Path) -> None:
    doc = results / "doc.md"
    doc.write_text("<!-- results: made-up -->\n<!-- /results -->\n", encoding="utf-8")
    assert run([doc], results, check=True) == [
        f"{doc}:1: made-up: differs from what its result renders to"
    ]
    assert run([doc], results, check=False) == []
    assert run([doc], results, check=True) == []
    changed = json.loads(json.dumps(RESULT))
    changed["figures"]["latency ms"] = 6.5
    (results / "made-up.json").write_text(json.dumps(changed), encoding="utf-8")
    assert len(run([doc], results, check=True)) == 1


@pytest.mark.parametrize(
    ("doc", "error"),
    [
        ("<!-- results: gone -->\n<!-- /results -->", "doc.md:1: no result"),
        (
            "<!-- results: made-up:nope -->\n<!-- /results -->",
            "doc.md:1: result 'made-up' has no table 'nope'",
        ),
        ("x\n<!-- results: made-up -->\n", "doc.md:2: no <!-- /results --> after this marker"),
        ("<!-- /results -->", "doc.md:1: <!-- /results --> without a marker"),
        ("<!-- results made-up -->", "doc.md:1: not a results marker"),
    ],
)
def test_a_marker_that_cannot_be_rendered_says_where_and_why(
    results: Path, doc: str, error: str
) -> None:
    with pytest.raises(RenderError) as e:
        render_text(doc, results, "doc.md")
    assert str(e.value).startswith(error)
