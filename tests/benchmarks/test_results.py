"""A benchmark's result file (``benchmarks/results.py``): what reproduces it (the command,
the commit) and qualifies it (date, machine, load) beside the figures, and figures that
are not JSON scalars or tables refused."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

sys.path.insert(0, str(REPO / "benchmarks"))

from results import command_line, write_result


def test_the_result_holds_the_command_commit_machine_and_figures(tmp_path: Path) -> None:
    argv = [str(REPO / "benchmarks" / "bench_x.py"), "--jobs", "5", "a b"]
    path = write_result(
        "x",
        {"rate": 1.5, "nan": float("nan"), "rows": [{"n": 1, "s": 0.1}]},
        argv=argv,
        targets={"rate": ">= 1"},
        directory=tmp_path,
    )
    data = json.loads(path.read_text(encoding="utf-8"))
    assert path == tmp_path / "x.json"
    assert data["command"].endswith("benchmarks/bench_x.py --jobs 5 'a b'")
    assert data["command"] == command_line(argv)
    assert len(data["commit"]) >= 7
    assert isinstance(data["dirty"], bool)
    assert data["date"].endswith("Z")
    machine = data["machine"]
    assert machine["cores"] >= 1
    assert machine["python"].count(".") == 2
    assert len(machine["load_start"]) == len(machine["load_end"]) == 3
    assert data["figures"] == {"rate": 1.5, "nan": None, "rows": [{"n": 1, "s": 0.1}]}
    assert data["targets"] == {"rate": ">= 1"}


@pytest.mark.parametrize(
    ("figures", "message"),
    [
        ({"t": {"a": 1}}, "figures[t]: a scalar or a list of rows"),
        ({"t": [1, 2]}, "figures[t][0]: a table row is a mapping"),
        ({"t": [{"a": [1]}]}, "figures[t][0][a]: a cell is a scalar"),
    ],
)
def test_figures_that_are_not_scalars_or_tables_are_refused(
    tmp_path: Path, figures: dict[str, object], message: str
) -> None:
    with pytest.raises(TypeError, match=message.replace("[", r"\[").replace("]", r"\]")):
        write_result("x", figures, directory=tmp_path)
    assert not (tmp_path / "x.json").exists()


def test_a_target_for_no_figure_is_refused(tmp_path: Path) -> None:
    with pytest.raises(KeyError, match="targets"):
        write_result("x", {"a": 1}, targets={"b": "2"}, directory=tmp_path)
