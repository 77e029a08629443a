"""``eif-exec run``: a plan built end to end in the simulated cell, resumed after SIGKILL."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from eif_exec.app.cli import main
from eif_exec.app.run_cli import format_summary
from eif_exec.cell.config import dump_cell_config
from eif_exec.recorder import read_recording
from eif_exec.store.sqlite import SqliteStore
from tests.conftest import PLANS, REPO, compile_text
from tests.eif_exec.cell.test_open import unreachable_cell
from tests.eif_exec.executor.conftest import TWO


def test_run_sim_builds_and_summarises(tmp_path: Path) -> None:
    plan = tmp_path / "two.yaml"
    plan.write_text(TWO, encoding="utf-8")
    out = io.StringIO()
    data = tmp_path / "data"
    status = main(
        ["run", str(plan), "--sim", "--calibration-error", "1.2", "--seed", "4",
         "--time-scale", "50", "--data", str(data), "--json"],
        out,
    )  # fmt: skip
    assert status == 0
    summary = json.loads(out.getvalue().strip().splitlines()[-1])
    assert summary["state"] == "completed"
    assert (summary["bricks_total"], summary["bricks_placed"]) == (2, 2)
    assert summary["failures"] == []
    assert summary["defects"] == []
    assert summary["median_servo_iterations_per_peek"] <= 3
    # the bound is the motion at the arm's real speed: at time scale 50 no ratio to it
    assert summary["timing"]["bound_seconds"] > 0
    assert (summary["timing"]["ratio"], summary["timing"]["time_scale"]) == (None, 50)
    assert "time scale 50: measured/bound at --time-scale 1" in format_summary(summary)
    recording = read_recording(summary["recording"])
    assert recording.complete
    assert [e.seq for e in recording.events()] == list(range(1, len(recording.events()) + 1))
    assert recording.topic("/eif/camera")


def test_run_sim_with_a_wide_camera_peeks_at_a_spanning_pair(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan, wide = str(PLANS / "bridge_two_studs.yaml"), str(REPO / "docs/examples/camera-wide.yaml")
    data, out = tmp_path / "data", io.StringIO()
    status = main(
        ["run", plan, "--sim", "--camera", wide, "--calibration-error", "1.5", "--seed", "2",
         "--time-scale", "50", "--data", str(data), "--no-record", "--json"],
        out,
    )  # fmt: skip
    assert status == 0
    summary = json.loads(out.getvalue().strip().splitlines()[-1])
    assert (summary["state"], summary["bricks_placed"], summary["defects"]) == ("completed", 3, [])
    with SqliteStore(data / "eif.sqlite") as store:
        steps = {s.step_id: s for s in store.steps(summary["job_id"])}
    assert "span/peek-2" not in steps  # one peek at both supports, compiled for the camera
    assert steps["span/peek"].ok
    assert steps["span/inspect"].measured["position_error_mm"] < 0.2
    # the camera option is the simulator's: a cell's camera is its config's
    assert main(["run", plan, "--cell", "cell.yaml", "--camera", wide], io.StringIO()) == 2
    assert "--camera is for --sim" in capsys.readouterr().err


def test_a_job_killed_mid_build_resumes_and_completes(tmp_path: Path) -> None:
    data = tmp_path / "data"
    cmd = [sys.executable, "-m", "eif_exec", "run", "--sim", "--time-scale", "50",
           "--data", str(data), "--json"]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [*cmd, str(PLANS / "tower.yaml"), "--calibration-error", "1.0"],
        cwd=REPO, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # one line per placed brick (stderr is not a terminal)
            if line.startswith("[2/6 bricks]"):
                break
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if proc.stderr is not None:
            proc.stderr.close()
    with SqliteStore(data / "eif.sqlite") as store:
        (job,) = store.list_jobs()
        assert job.state == "running"  # as the killed process left it
        done_before = [s.step_id for s in store.steps(job.id)]
    assert 7 <= len(done_before) < 24  # at least through the second place
    resumed = subprocess.run(
        [*cmd, "--resume", job.id], cwd=REPO, capture_output=True, text=True, env=env,
        timeout=300, check=False,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    summary = json.loads(resumed.stdout.strip().splitlines()[-1])
    assert summary["state"] == "completed"
    assert summary["bricks_placed"] == 6
    with SqliteStore(data / "eif.sqlite") as store:
        steps = [s.step_id for s in store.steps(job.id)]
        events = store.events(job.id)
    # no finished step ran again, and every step finished
    assert len(steps) == len(set(steps)) == 24
    assert steps[: len(done_before)] == done_before
    assert [e.seq for e in events] == list(range(1, len(events) + 1))
    # one recording: the killed run's part carried over, then the rest, readable whole
    recording = read_recording(summary["recording"])
    recorded = [e.seq for e in recording.events()]
    assert recorded == sorted(set(recorded))
    finished = [e for e in recording.events() if e.kind == "step_finished"]
    assert len(finished) == 24


def test_resuming_a_failed_job_says_why_without_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "data"
    data.mkdir()
    with SqliteStore(data / "eif.sqlite") as store:
        program = compile_text(TWO)
        job = store.create_job(program=program, source_text=TWO, source_format="yaml")
        store.set_state(job.id, "running")
        store.set_state(job.id, "failed", "a failure")
    status = main(["run", "--resume", job.id, "--sim", "--data", str(data)], io.StringIO())
    err = capsys.readouterr().err
    assert status == 1
    assert f"job {job.id}: cannot go from 'failed' to 'running'" in err
    assert "Traceback" not in err


def test_a_cell_lost_before_a_resumed_job_starts_leaves_it_resumable(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "data"
    data.mkdir()
    with SqliteStore(data / "eif.sqlite") as store:
        job = store.create_job(program=compile_text(TWO), source_text=TWO, source_format="yaml")
        store.set_state(job.id, "running")
        store.set_state(job.id, "interrupted", "device lost")
    cell = tmp_path / "cell.yaml"
    dump_cell_config(unreachable_cell(), cell)
    status = main(["run", "--resume", job.id, "--cell", str(cell), "--data", str(data)])
    err = capsys.readouterr().err
    assert status == 3  # resumable, not failed
    assert f"resume with: eif-exec run --resume {job.id}" in err
    with SqliteStore(data / "eif.sqlite") as store:
        assert store.get_job(job.id).state == "interrupted"
