"""The embedded default: ``serve --sim | --cell`` with the cell in a worker process of its
own, linked to the API by a socket pair (``eif_exec.executor.link``).

The API's process runs no executor; the job's events reach its SSE streams over the link;
the cell's routes are answered by the worker; the worker ends with the API (stopped, or
killed outright), and a worker killed mid-press leaves the arm not pressing (the
controller's watchdog); a worker that cannot bring its cell up fails the start with its
reason; the worker marks only its own cell's jobs interrupted on a store it shares."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import httpx
import pytest

from api import embedded
from api.app import STORE_FILE, build_state
from api.embedded import WorkerCell, WorkerSupervisor
from api.hub import EventHub
from eif_exec.cell.config import dump_cell_config
from eif_exec.compiler import compile_plan
from eif_exec.core.errors import EifError
from eif_exec.core.geometry import Pose
from eif_exec.core.view import SHIPPED_VIEW
from eif_exec.events import StepFinished
from eif_exec.executor.link import CellInfo
from eif_exec.plan.expand import resolve
from eif_exec.sources import load_source
from eif_exec.store import open_store
from sim.cell import SimCell
from sim.config import SimConfig
from sim.populate import world_from_plan

from ..watchdog import kill_mid_press
from .support import (
    PLANS,
    REPO,
    TWO_BRICKS,
    Running,
    settings,
    sse_events,
    start,
    submit,
    wait_state,
)


def _worker(running: Running) -> subprocess.Popen[bytes]:
    cell = running.state.cell
    assert isinstance(cell, WorkerCell)
    return cell.link.process


def _gone(pid: int) -> bool:
    """The process ended (a zombie nobody reaps counts as ended)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")


def _wait_gone(pid: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not _gone(pid):
        assert time.monotonic() < deadline, f"process {pid} still runs"
        time.sleep(0.05)


def test_the_job_runs_in_the_worker_and_its_events_stream_from_the_link(server: Running) -> None:
    worker = _worker(server)
    assert server.state.local is None
    assert worker.pid != os.getpid()
    c = server.client
    cells = c.get("/api/v1/cells").json()["items"]
    assert [x["worker"].rsplit(":", 1)[1] for x in cells] == [str(worker.pid)]
    job = submit(c, TWO_BRICKS)
    received: list[int] = []
    with c.stream("GET", f"/api/v1/jobs/{job['id']}/events") as stream:
        for ev in sse_events(stream):
            received.append(ev.id)
            if ev.event == "job_state" and ev.data["state"] in ("completed", "failed"):
                assert ev.data["state"] == "completed", ev.data
                break
    assert received == [e.seq for e in server.state.store.events(job["id"])]
    # the perception figures crossed the link too (frames without their JPEG)
    metrics = c.get("/metrics").text
    count = next(
        x for x in metrics.splitlines() if x.startswith("eif_perception_latency_seconds_count")
    )
    assert float(count.split()[-1]) > 0


def test_the_worker_stops_with_the_api(make_server: Callable[..., Running]) -> None:
    running = make_server()
    pid = _worker(running).pid
    running.close()
    _wait_gone(pid)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.timeout(300)
def test_the_worker_ends_when_the_api_process_is_killed(tmp_path: Path) -> None:
    port = _free_port()
    api = subprocess.Popen(
        [sys.executable, "-m", "eif_exec", "serve", "--sim", "--port", str(port),
         "--data", str(tmp_path / "data")],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 240
        cells: list[dict[str, str]] = []
        while not cells:
            assert api.poll() is None, api.communicate()[1].decode()
            assert time.monotonic() < deadline, "the service never came up"
            try:
                cells = httpx.get(f"http://127.0.0.1:{port}/api/v1/cells").json()["items"]
            except httpx.TransportError:
                time.sleep(0.2)
        pid = int(cells[0]["worker"].rsplit(":", 1)[1])
        assert pid != api.pid
        assert not _gone(pid)
        api.send_signal(signal.SIGKILL)  # no goodbye: the worker must notice by itself
        api.wait(10)
        _wait_gone(pid)
    finally:
        if api.poll() is None:
            api.kill()
        api.communicate()


@pytest.mark.timeout(300)
def test_a_killed_worker_leaves_the_arm_not_pressing(tmp_path: Path) -> None:
    """``serve --cell`` of a simulated cell run in this test at time scale 1: its worker is
    killed with SIGKILL once the tool touches a brick. The controller's press program sees
    its watchdog go stale and backs off; the API, still up (told not to start the worker
    again), answers the cell's routes with a 503 naming the worker's exit, and the job is
    interrupted with that reason."""
    rp = resolve(load_source(TWO_BRICKS, "two.yaml"))
    world = world_from_plan(rp, seed=0)
    with SimCell(SimConfig(time_scale=1.0), world) as sim:
        dump_cell_config(sim.cell_config(), tmp_path / "cell.yaml")
        running = start(
            settings(
                tmp_path / "data", sim=False, cell_config=tmp_path / "cell.yaml", record=False,
                worker_restarts=0,
            )
        )  # fmt: skip
        try:
            worker = _worker(running)
            job = submit(running.client, TWO_BRICKS)
            kill_mid_press(worker, sim, world)
            r = running.client.get("/api/v1/cell")
            assert r.status_code == 503, r.text
            assert "worker process" in r.json()["detail"]
            record = wait_state(running.client, job["id"], {"interrupted"})
            assert f"(pid {worker.pid}) exited with status -9" in record["reason"], record
        finally:
            running.close()


def test_a_dead_worker_is_started_again_and_its_job_resumes(
    make_server: Callable[..., Running],
) -> None:
    """The worker killed mid-job: the job is interrupted at once, naming the exit (on its
    SSE stream too), the API starts a new worker, which serves the cell's routes and takes
    up the queue, and the interrupted job resumes on it to completion, no step twice."""
    running = make_server()
    c = running.client
    old = _worker(running)
    job = submit(c, TWO_BRICKS)
    states: list[str] = []
    with c.stream("GET", f"/api/v1/jobs/{job['id']}/events") as stream:
        for ev in sse_events(stream):
            if ev.event == "step_finished" and "killed" not in states:
                states.append("killed")
                old.send_signal(signal.SIGKILL)
            if ev.event == "job_state":
                states.append(ev.data["state"])
                if ev.data["state"] == "interrupted":
                    assert f"(pid {old.pid}) exited with status -9" in ev.data["reason"]
                    break
    assert states[-1] == "interrupted", states
    deadline = time.monotonic() + 180.0
    while (r := c.get("/api/v1/cell")).status_code != 200 or _worker(running) is old:
        assert time.monotonic() < deadline, f"the worker was not started again: {r.text}"
        time.sleep(0.2)
    new = _worker(running)
    assert new.pid != old.pid
    assert new.poll() is None
    queued = submit(c, TWO_BRICKS)  # the new worker takes up the queue
    assert wait_state(c, queued["id"], {"completed", "failed"}, 180.0)["state"] == "completed"
    assert c.post(f"/api/v1/jobs/{job['id']}/resume").status_code == 200
    assert wait_state(c, job["id"], {"completed", "failed"}, 180.0)["state"] == "completed"
    events = running.state.store.events(job["id"])
    finished = [e.step_id for e in events if isinstance(e, StepFinished) and e.ok]
    assert len(finished) == len(set(finished)), "a step finished twice"


def test_a_worker_that_cannot_bring_its_cell_up_fails_the_start(tmp_path: Path) -> None:
    bad = tmp_path / "cell.yaml"
    bad.write_text("arm: {type: ur, host: 127.0.0.1}\nnot_a_section: 1\n")
    s = settings(tmp_path / "data", sim=False, cell_config=bad)
    loop = asyncio.new_event_loop()
    try:
        with pytest.raises(EifError, match="not_a_section"):
            build_state(s, EventHub(loop))
    finally:
        loop.close()


def test_only_its_own_cells_jobs_are_marked_interrupted(tmp_path: Path) -> None:
    """A store another cell's worker shares: its running job is not this cell's to mark."""
    data = tmp_path / "data"
    data.mkdir()
    program = compile_plan(resolve(load_source(TWO_BRICKS, "two.yaml")))
    with open_store(data / STORE_FILE) as store:
        ids = {}
        for cell in ("other", "simulated cell"):
            job = store.create_job(
                program=program, source_text=TWO_BRICKS, source_format="yaml", cell=cell
            )
            store.set_state(job.id, "running", "a worker that died")
            ids[cell] = job.id
    running = start(settings(data))
    try:
        c = running.client
        assert c.get(f"/api/v1/jobs/{ids['other']}").json()["state"] == "running"
        assert c.get(f"/api/v1/jobs/{ids['simulated cell']}").json()["state"] == "interrupted"
    finally:
        running.close()


def test_controls_reach_the_worker_and_come_back_with_their_status(server: Running) -> None:
    c = server.client
    job = submit(c, TWO_BRICKS)
    wait_state(c, job["id"], {"running"})
    assert c.post(f"/api/v1/jobs/{job['id']}/pause").status_code == 200
    wait_state(c, job["id"], {"paused"})
    before = c.get("/api/v1/cell").json()
    jog = c.post("/api/v1/cell/jog", json={"dx_mm": 1.0})  # a paused job lets the arm jog
    assert jog.status_code == 200, jog.text
    assert jog.json()["tcp_pose"]["x_mm"] != before["tcp_pose"]["x_mm"], (before, jog.json())
    r = c.post(f"/api/v1/jobs/{job['id']}/pause")
    assert r.status_code == 409
    assert r.json()["state"] == "paused"
    assert c.post(f"/api/v1/jobs/{job['id']}/cancel").status_code == 200
    assert wait_state(c, job["id"], {"cancelled"})["state"] == "cancelled"


def test_includes_travel_with_the_job_to_a_worker_without_the_library(server: Running) -> None:
    """The plan library is read by the API only: a plan's included files are stored with its
    job (shown by name), and the worker, which has no library, compiles and stages the job
    from them."""
    c = server.client
    job = submit(c, (PLANS / "gate.yaml").read_text())
    assert job["options"]["includes"] == ["parts/pillar.yaml"]
    job = wait_state(c, job["id"], {"running", "failed"})
    assert job["state"] == "running", job["reason"]
    assert c.post(f"/api/v1/jobs/{job['id']}/cancel").status_code == 200
    wait_state(c, job["id"], {"cancelled"})


class _FakeLink:
    """A worker that says hello and dies ``after_s`` later (``WorkerLink``'s surface)."""

    def __init__(self, on_lost: Callable[[str], None], after_s: float | None, pid: int) -> None:
        self.lost: str | None = None
        self.process = SimpleNamespace(pid=pid)
        self.closed = False
        if after_s is not None:
            threading.Timer(after_s, self._die, [on_lost]).start()

    def _die(self, on_lost: Callable[[str], None]) -> None:
        self.lost = f"the worker process (pid {self.process.pid}) exited with status -9"
        on_lost(self.lost)

    def wait_hello(self, timeout_s: float) -> CellInfo:
        return CellInfo("cell", Pose(), Pose(), SHIPPED_VIEW, True, self.process.pid)

    def close(self) -> None:
        self.closed = True


@pytest.mark.parametrize("limit", [0, 2])
def test_a_worker_that_keeps_dying_is_started_again_at_most_limit_times(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, limit: int
) -> None:
    """Every worker dies 50 ms after its hello: ``limit`` restarts in the window, each after
    its delay, then none; the running job is interrupted once, naming the first exit."""
    monkeypatch.setattr(embedded, "RESTART_DELAYS_S", (0.05, 0.1))
    started: list[_FakeLink] = []

    def start(listeners: list[Any], on_lost: Callable[[str], None]) -> Any:
        started.append(_FakeLink(on_lost, 0.05, 100 + len(started)))
        return started[-1]

    program = compile_plan(resolve(load_source(TWO_BRICKS, "two.yaml")))
    heard: list[Any] = []
    with open_store(tmp_path / STORE_FILE) as store:
        job = store.create_job(
            program=program, source_text=TWO_BRICKS, source_format="yaml", cell="cell"
        )
        store.set_state(job.id, "running")
        supervisor = WorkerSupervisor(start, store, limit, [heard.append])
        try:
            deadline = time.monotonic() + 10.0
            while len(started) < limit + 1 or not all(x.lost for x in started):
                assert time.monotonic() < deadline, f"{len(started)} started"
                time.sleep(0.01)
            time.sleep(0.5)  # longer than every delay: no more starts
            assert len(started) == limit + 1
            assert len(supervisor.restarts) == limit
            record = store.get_job(job.id)
            assert record.state == "interrupted"
            assert record.reason == "the worker process (pid 100) exited with status -9"
            assert [e.state for e in heard] == ["interrupted"]
        finally:
            supervisor.close()
        assert all(x.closed for x in started)
