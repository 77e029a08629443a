"""Render the figure tables in ``docs/*.md`` from the result files in ``docs/results/``.

A table in the docs sits between two markers and is rewritten from its result, never by
hand::

    <!-- results: NAME -->          every scalar figure of docs/results/NAME.json, with its
    ...                             target where the benchmark states one
    <!-- /results -->

    <!-- results: NAME:TABLE -->    the table TABLE of that result (a list of rows)
    ...
    <!-- /results -->

Under each table: the command that produced the result, its date, commit (and whether the
tree had uncommitted changes) and the machine's load while it ran.

    .venv/bin/python benchmarks/render_docs.py            # rewrite the docs (make docs)
    .venv/bin/python benchmarks/render_docs.py --check    # exit 1 if any table is stale

``--check`` lists every marked table that differs from what its result renders to, and
every marker that names a missing result or table (``tests/benchmarks/test_render_docs.py``
runs it over the docs).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
RESULTS = DOCS / "results"

OPEN = re.compile(r"^<!-- results: (?P<name>[A-Za-z0-9_.-]+)(?::(?P<table>[^>]*?))? -->$")
CLOSE = "<!-- /results -->"


class RenderError(ValueError):
    """A marker that cannot be rendered: where (file:line) and why."""


def cell(value: Any) -> str:
    """One table cell: numbers as written (the benchmark rounds them), null as ``-``."""
    if value is None:
        text = "-"
    elif isinstance(value, bool):
        text = "yes" if value else "no"
    elif isinstance(value, float):
        text = f"{value:g}"
    else:
        text = str(value)
    return text.replace("|", "\\|").replace("\n", " ")


def table(columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    lines = ["| " + " | ".join(cell(c) for c in columns) + " |"]
    lines.append("|" + " --- |" * len(columns))
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return lines


def footer(result: Mapping[str, Any]) -> str:
    machine = result.get("machine", {})
    start, end = machine.get("load_start"), machine.get("load_end")
    load = (
        f", load average {start[0]:g} at the start, {end[0]:g} at the end" if start and end else ""
    )
    tree = " (the tree had uncommitted changes)" if result.get("dirty") else ""
    date = str(result.get("date", "?")).replace("T", " ").removesuffix("Z")
    return (
        f"Measured by `{result.get('command', '?')}` on {date} UTC, commit "
        f"{result.get('commit', '?')}{tree}, {machine.get('cores', '?')} cores{load}."
    )


def render_block(result: Mapping[str, Any], name: str | None = None) -> list[str]:
    """The lines between a marker pair: the table ``name`` (a list of rows) of ``result``,
    or with no name its scalar figures (and targets); then the footer."""
    figures: Mapping[str, Any] = result["figures"]
    if name is None:
        targets: Mapping[str, str] = result.get("targets", {})
        scalars = [(k, v) for k, v in figures.items() if not isinstance(v, list)]
        if not scalars:
            raise KeyError(f"result {result['name']!r} has no scalar figures")
        if targets:
            rows = [(k, v, targets.get(k)) for k, v in scalars]
            lines = table(("figure", "value", "target"), rows)
        else:
            lines = table(("figure", "value"), scalars)
    else:
        found = figures.get(name)
        if not isinstance(found, list):
            tables = [k for k, v in figures.items() if isinstance(v, list)]
            raise KeyError(f"result {result['name']!r} has no table {name!r} (tables: {tables})")
        columns: list[str] = []
        for row in found:
            columns += [c for c in row if c not in columns]
        lines = table(columns, [[row.get(c) for c in columns] for row in found])
    return [*lines, "", footer(result)]


def load_result(results: Path, name: str) -> dict[str, Any]:
    path = results / f"{name}.json"
    try:
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise KeyError(f"no result {path.relative_to(path.parents[2])}") from None
    except json.JSONDecodeError as e:
        raise KeyError(f"{path}: not JSON ({e})") from None
    return data


def render_text(text: str, results: Path, where: str) -> tuple[str, list[str]]:
    """``text`` with every marked table rendered again; and the markers whose table
    changed (``where:line: name``). Raises ``RenderError`` on a marker that cannot be
    rendered."""
    lines = text.split("\n")
    out: list[str] = []
    changed: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        out.append(line)
        m = OPEN.match(line.strip())
        if m is None:
            if line.strip().startswith("<!-- results"):
                raise RenderError(f"{where}:{i + 1}: not a results marker: {line.strip()!r}")
            if line.strip() == CLOSE:
                raise RenderError(f"{where}:{i + 1}: {CLOSE} without a marker before it")
            i += 1
            continue
        end = i + 1
        while end < len(lines) and lines[end].strip() != CLOSE:
            if OPEN.match(lines[end].strip()):
                raise RenderError(f"{where}:{end + 1}: a marker inside the one at line {i + 1}")
            end += 1
        if end == len(lines):
            raise RenderError(f"{where}:{i + 1}: no {CLOSE} after this marker")
        name, tab = m["name"], m["table"]
        try:
            block = render_block(load_result(results, name), tab or None)
        except KeyError as e:
            raise RenderError(f"{where}:{i + 1}: {e.args[0]}") from None
        if lines[i + 1 : end] != block:
            changed.append(f"{where}:{i + 1}: {name}{':' + tab if tab else ''}")
        out += block
        out.append(lines[end])
        i = end + 1
    return "\n".join(out), changed


def run(docs: Sequence[Path], results: Path, *, check: bool) -> list[str]:
    """Render every doc (rewrite it unless ``check``); the problems found, one a line."""
    problems: list[str] = []
    for doc in docs:
        where = str(doc.relative_to(REPO)) if doc.is_relative_to(REPO) else str(doc)
        text = doc.read_text(encoding="utf-8")
        try:
            new, changed = render_text(text, results, where)
        except RenderError as e:
            problems.append(str(e))
            continue
        if check:
            problems += [f"{c}: differs from what its result renders to" for c in changed]
        elif new != text:
            doc.write_text(new, encoding="utf-8")
            print(f"rendered {where}: {', '.join(c.split(': ', 1)[1] for c in changed)}")
    return problems


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if stale")
    ap.add_argument("docs", nargs="*", type=Path, help="markdown files (default: docs/*.md)")
    args = ap.parse_args(argv)
    docs = [p.resolve() for p in args.docs] or sorted(DOCS.glob("*.md"))
    problems = run(docs, RESULTS, check=args.check)
    for line in problems:
        print(line, file=sys.stderr)
    if problems and args.check:
        print("run `make docs` (benchmarks/render_docs.py) to render them", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
