"""The lab's task set as a regression (``benchmarks/bench_builds.py``): every task either
compiles with the benchmark's options, or is rejected before any motion naming each brick
and the physical reason (a press that needs a hold below: "needs support"); two of them
built in the simulator with 1.5 mm calibration error through the command line (the
benchmark builds them all). Skipped without ../shared."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from eif_exec.compiler import compile_plan
from eif_exec.core.errors import PlanError
from eif_exec.plan.expand import ResolvedPlan
from eif_exec.sources import load_file
from tests.conftest import REPO

sys.path.insert(0, str(REPO / "benchmarks"))

from bench_builds import LAB_OPTIONS

BUILDS = {
    "AI": 10, "RI": 12, "bridge": 36, "bridge_top": 20, "chair": 17, "stack_1x1": 8,
    "stairs": 10, "stairs_rotated": 13, "stairs_top": 4, "tower": 5,
}  # fmt: skip
SUPPORT = {
    # task: the bricks whose press needs a hold below (eif_exec.plan.stability): rejected
    # before motion naming each and "support"; they compile when the analysis is not asked
    # (after the compiler's choice of another knob pair where one needs no hold)
    "bridge": 18, "bridge_top": 16, "stairs": 1, "stairs_rotated": 2, "stairs_top": 1,
}  # fmt: skip
REJECTED = {
    # task: (bricks named, the physical reason every one of them is given)
    "test": (8, "needs pressing up from below, which a tool that presses down cannot do"),
    "wtts": (6, "overlaps"),  # two bricks on the same studs
}


def _load(datasets: Path, name: str) -> ResolvedPlan:
    path = datasets / "lab-tasks" / "assembly_tasks" / f"{name}.json"
    options = LAB_OPTIONS.get(path.name, [])
    return load_file(str(path), ground="--ground" in options, env_base="--env-base" in options)


def test_the_outcomes_cover_the_whole_task_set(datasets: Path) -> None:
    tasks = {p.stem for p in (datasets / "lab-tasks" / "assembly_tasks").glob("*.json")}
    assert tasks == set(BUILDS) | set(REJECTED)
    assert set(SUPPORT) <= set(BUILDS)
    assert set(LAB_OPTIONS) <= {f"{t}.json" for t in tasks}


@pytest.mark.parametrize("name", sorted(BUILDS))
def test_a_buildable_task_compiles_with_the_benchmarks_options(datasets: Path, name: str) -> None:
    program = compile_plan(_load(datasets, name))
    assert program.bricks == BUILDS[name]
    if name not in SUPPORT:  # every press holds without a support
        assert compile_plan(_load(datasets, name), support_arm=False).bricks == BUILDS[name]


@pytest.mark.parametrize("name", sorted(REJECTED))
def test_a_rejected_task_names_each_brick_and_the_reason(datasets: Path, name: str) -> None:
    count, reason = REJECTED[name]
    with pytest.raises(PlanError) as info:
        compile_plan(_load(datasets, name))
    issues = info.value.issues
    assert len(issues) == count
    assert len({i.message.split(" (")[0] for i in issues}) == count  # each brick once
    assert all(i.message.startswith("brick ") and reason in i.message for i in issues)


@pytest.mark.parametrize("name", sorted(SUPPORT))
def test_a_task_whose_press_needs_a_hold_is_rejected_naming_support(
    datasets: Path, name: str
) -> None:
    with pytest.raises(PlanError) as info:
        compile_plan(_load(datasets, name), support_arm=False)
    issues = info.value.issues
    assert len(issues) == SUPPORT[name]
    assert all(i.message.startswith("brick ") and "needs support" in i.message for i in issues)
    assert all("% of their" in i.message for i in issues)


def test_a_run_that_needs_a_hold_is_rejected_before_motion(datasets: Path, tmp_path: Path) -> None:
    path = datasets / "lab-tasks" / "assembly_tasks" / "stairs.json"
    cmd = [
        sys.executable, "-m", "eif_exec", "run", str(path), "--sim", "--json", "--no-record",
        "--data", str(tmp_path),
    ]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, check=False, timeout=100)
    assert r.returncode == 1
    lines = [line for line in r.stderr.splitlines() if line.startswith(f"{path}:")]
    # b9 is pressed at its last row, which needs no hold; b10 needs one at every row
    assert len(lines) == 1
    assert "needs support" in lines[0]
    assert "brick b10 " in lines[0]
    assert '"state"' not in r.stdout  # no job: rejected before any motion


@pytest.mark.parametrize("name", ["stack_1x1", "tower"])
def test_the_task_builds_in_the_simulator_with_calibration_error(
    datasets: Path, tmp_path: Path, name: str
) -> None:
    path = datasets / "lab-tasks" / "assembly_tasks" / f"{name}.json"
    cmd = [
        sys.executable, "-m", "eif_exec", "run", str(path), "--sim", "--json", "--no-record",
        "--data", str(tmp_path), "--calibration-error", "1.5", "--time-scale", "50",
        *LAB_OPTIONS.get(path.name, []),
    ]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, check=False, timeout=400)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["state"] == "completed"
    assert summary["bricks_placed"] == summary["bricks_total"] == BUILDS[name]
    assert summary["failures"] == []
