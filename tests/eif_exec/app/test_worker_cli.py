"""``eif-exec worker``: real worker processes (each with its simulated cell) on a real
PostgreSQL store: jobs for a cell or any, each run once on one cell; a worker killed with
SIGKILL mid-job, restarted, resumes the job without repeating a finished step; a second
worker for a held cell is refused; a worker killed mid-press (SQLite store, the cell in
this process) leaves the arm not pressing and still."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from eif_exec.cell.config import dump_cell_config
from eif_exec.compiler import compile_plan
from eif_exec.events import JobStateChanged, StepFinished
from eif_exec.plan.expand import resolve
from eif_exec.sources import load_source
from eif_exec.store import JobRecord, JobStore, open_store
from sim.cell import SimCell
from sim.config import SimConfig
from sim.populate import world_from_plan

from ...conftest import PLANS, REPO
from ...watchdog import kill_mid_press

TERMINAL = {"completed", "failed", "cancelled"}
TWO = """\
version: 1
name: two
board: {studs: [16, 16]}
bricks:
  - {type: 2x4, at: [6, 5, 1]}
  - {type: 2x4, at: [5, 6, 2], rot: 90}
"""


class Workers:
    def __init__(self, url: str, data: Path) -> None:
        self.url, self.data = url, data
        self.procs: list[subprocess.Popen[str]] = []
        self.errors: dict[int, str] = {}
        """A stopped worker's stderr, by pid."""

    def start(self, name: str, *extra: str) -> subprocess.Popen[str]:
        proc = subprocess.Popen(
            [
                sys.executable, "-m", "eif_exec", "worker", "--sim", "--store", self.url,
                "--name", name, "--data", str(self.data / name), "--time-scale", "50",
                "--no-record", *extra,
            ],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        self.procs.append(proc)
        return proc

    def stop_all(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.procs:
            try:
                _, err = proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                _, err = proc.communicate()
            self.errors[proc.pid] = err or ""


@pytest.fixture
def workers(pg_url: str, tmp_path: Path) -> Iterator[Workers]:
    w = Workers(pg_url, tmp_path)
    try:
        yield w
    finally:
        w.stop_all()


def submit(store: JobStore, text: str, name: str, cell: str | None) -> JobRecord:
    program = compile_plan(resolve(load_source(text, name)))
    return store.create_job(program=program, source_text=text, source_format="yaml", for_cell=cell)


def wait(store: JobStore, job_id: str, until: object, what: str, timeout_s: float = 240) -> None:
    deadline = time.monotonic() + timeout_s
    while not until(store.get_job(job_id)):  # type: ignore[operator]
        assert time.monotonic() < deadline, f"{job_id}: never {what}: {store.get_job(job_id)}"
        time.sleep(0.1)


def test_two_cells_run_four_jobs_once_each_through_a_kill_and_a_restart(
    pg_url: str, workers: Workers
) -> None:
    tower = (PLANS / "tower.yaml").read_text()
    with open_store(pg_url) as store:
        long_a = submit(store, tower, "tower.yaml", "a")
        jobs = [long_a, submit(store, TWO, "two.yaml", "b")]
        jobs += [submit(store, TWO, "two.yaml", None) for _ in range(2)]
        a = workers.start("a")
        workers.start("b")
        wait(store, long_a.id, lambda j: j.cursor >= 6, "6 steps in")
        os.kill(a.pid, signal.SIGKILL)  # mid-job: no goodbye
        a.wait(30)
        before = {s.step_id for s in store.steps(long_a.id) if s.ok}
        assert store.get_job(long_a.id).state == "running"  # as the dead worker left it
        restarted = workers.start("a")
        for job in jobs:
            wait(store, job.id, lambda j: j.state in TERMINAL, "finished")
        done = {j.id: store.get_job(j.id) for j in jobs}
        assert {j.state for j in done.values()} == {"completed"}
        assert done[long_a.id].cell == "a"
        assert done[jobs[1].id].cell == "b"
        assert {j.cell for j in done.values()} <= {"a", "b"}
        for job in jobs:  # one cell ran each, once: one running -> completed story
            events = store.events(job.id)
            states = [e.state for e in events if isinstance(e, JobStateChanged)]
            expected = ["running", "completed"]
            if job.id == long_a.id:
                expected = ["running", "interrupted", "running", "completed"]
            assert states == expected, (job.id, states)
            finished = [e.step_id for e in events if isinstance(e, StepFinished) and e.ok]
            assert len(finished) == len(set(finished)), f"{job.id}: a step finished twice"
        after = [s.step_id for s in store.steps(long_a.id) if s.ok]
        assert before <= set(after)
        assert len(after) == 24
        assert restarted.poll() is None
        cells = {c.name: c for c in store.cells()}
        assert set(cells) == {"a", "b"}
        assert cells["a"].worker.endswith(f":{restarted.pid}")


def test_a_second_worker_for_a_held_cell_is_refused(pg_url: str, workers: Workers) -> None:
    first = workers.start("a")
    with open_store(pg_url) as store:
        deadline = time.monotonic() + 120
        while not store.cells():
            assert first.poll() is None, first.communicate()
            assert time.monotonic() < deadline, "the first worker never reported"
            time.sleep(0.1)
    second = workers.start("a")
    _, err = second.communicate(timeout=120)
    assert second.returncode == 1
    assert "cell 'a' has a worker already" in err
    assert first.poll() is None


@pytest.mark.timeout(300)
def test_a_worker_killed_mid_press_leaves_the_arm_not_pressing(tmp_path: Path) -> None:
    """A worker process (``--cell``: the simulated cell runs in this test, at time scale 1)
    is killed with SIGKILL once the tool touches a brick (a pick's press). The controller's
    press program sees its watchdog go stale, stops, backs off, and the arm holds still;
    the store keeps the job as the dead worker left it (``running``), for the next worker
    of the cell to resume. (Backed off from a pick, the tool still touches the brick it has
    caught: the world's load cell reads a few newtons, less than the press reached.)"""
    rp = resolve(load_source(TWO, "two.yaml"))
    world = world_from_plan(rp, seed=0)
    store_path = tmp_path / "eif.sqlite"
    with SimCell(SimConfig(time_scale=1.0), world) as sim, open_store(store_path) as store:
        config = sim.cell_config()
        dump_cell_config(config, tmp_path / "cell.yaml")
        job = submit(store, TWO, "two.yaml", "sim")
        worker = subprocess.Popen(
            [
                sys.executable, "-m", "eif_exec", "worker", "--cell", str(tmp_path / "cell.yaml"),
                "--store", str(store_path), "--name", "sim", "--data", str(tmp_path), "--no-record",
            ],
            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            press = kill_mid_press(worker, sim, world)
        finally:
            if worker.poll() is None:
                worker.kill()
            worker.communicate()
        assert press.max_force_n < 100.0
        assert store.get_job(job.id).state == "running"
