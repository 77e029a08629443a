"""A fleet through the API: two ``eif-exec serve --store postgresql://...`` processes (no
cell of their own) and two ``eif-exec worker`` processes on one real PostgreSQL. Both APIs
show the same cells, jobs and event streams; a job for a named cell runs there; requests
about a cell the API does not run are clear errors."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from ..conftest import REPO
from .support import TERMINAL, TWO_BRICKS, YAML, sse_events

pytestmark = pytest.mark.timeout(600)
"""Four processes and their jobs: longer than the suite's 120 s on a loaded machine (it ran
out at load 25-30 in the CI run of 06:16 UTC, Dec 25), and its deadlines run to 240 s."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class Fleet:
    def __init__(self, url: str, tmp: Path) -> None:
        self.url, self.tmp = url, tmp
        self.procs: list[subprocess.Popen[bytes]] = []

    def _start(self, *args: str) -> subprocess.Popen[bytes]:
        proc = subprocess.Popen(
            [sys.executable, "-m", "eif_exec", *args], cwd=REPO,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        self.procs.append(proc)
        return proc

    def api(self) -> httpx.Client:
        port = _free_port()
        proc = self._start(
            "serve", "--store", self.url, "--port", str(port), "--data", str(self.tmp / "api")
        )
        client = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30.0)
        deadline = time.monotonic() + 120
        while True:
            assert proc.poll() is None, "the API process stopped"
            try:
                if client.get("/healthz").status_code == 200:
                    return client
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "the API never answered"
            time.sleep(0.2)

    def worker(self, name: str) -> None:
        self._start(
            "worker", "--sim", "--store", self.url, "--name", name, "--time-scale", "50",
            "--data", str(self.tmp / name), "--no-record",
        )  # fmt: skip

    def stop(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def fleet(pg_url: str, tmp_path: Path) -> Iterator[Fleet]:
    f = Fleet(pg_url, tmp_path)
    try:
        yield f
    finally:
        f.stop()


def _cells(client: httpx.Client, names: set[str]) -> dict[str, dict[str, object]]:
    deadline = time.monotonic() + 120
    while True:
        cells = {c["name"]: c for c in client.get("/api/v1/cells").json()["items"]}
        if names <= {n for n, c in cells.items() if c["alive"]}:
            return cells
        assert time.monotonic() < deadline, f"cells never all alive: {cells}"
        time.sleep(0.2)


def test_two_apis_and_two_workers_on_one_store(fleet: Fleet) -> None:
    one, two = fleet.api(), fleet.api()
    try:
        fleet.worker("a")
        fleet.worker("b")
        cells = _cells(one, {"a", "b"})
        assert {c["state"] for c in cells.values()} <= {"idle", "running"}
        assert set(_cells(two, {"a", "b"})) == {"a", "b"}

        r = one.post("/api/v1/jobs?cell=nowhere", content=TWO_BRICKS.encode(), headers=YAML)
        assert r.status_code == 422
        assert "no cell 'nowhere' has a worker" in r.text
        assert one.get("/api/v1/cell").status_code == 404  # no cell in an API process

        r = one.post("/api/v1/jobs?cell=b", content=TWO_BRICKS.encode(), headers=YAML)
        assert r.status_code == 201, r.text
        job = r.json()
        assert job["for_cell"] == "b"
        streams: list[list[tuple[int, str]]] = [[], []]

        def follow(k: int, client: httpx.Client) -> None:
            with client.stream("GET", f"/api/v1/jobs/{job['id']}/events") as s:
                streams[k].extend((e.id, e.event) for e in sse_events(s))

        # both APIs stream the job live as the worker runs it, through the notifications
        followers = [threading.Thread(target=follow, args=(k, c)) for k, c in enumerate((one, two))]
        for t in followers:
            t.start()
        for t in followers:
            t.join(240)
        assert streams[0] == streams[1]
        assert streams[0][-1] == (streams[0][-1][0], "job_state")
        seqs = [seq for seq, _ in streams[0]]
        assert seqs == list(range(1, len(seqs) + 1))
        done = [c.get(f"/api/v1/jobs/{job['id']}").json() for c in (one, two)]
        assert done[0] == done[1]
        assert (done[0]["state"], done[0]["cell"]) == ("completed", "b")

        anyone = [
            one.post("/api/v1/jobs", content=TWO_BRICKS.encode(), headers=YAML).json()
            for _ in range(2)
        ]
        for j in anyone:
            deadline = time.monotonic() + 240
            while (got := two.get(f"/api/v1/jobs/{j['id']}").json())["state"] not in TERMINAL:
                assert time.monotonic() < deadline, got
                time.sleep(0.2)
            assert got["state"] == "completed"
            assert got["cell"] in {"a", "b"}
        assert one.get("/api/v1/jobs").json() == two.get("/api/v1/jobs").json()

        # a worker's running job paused, resumed and cancelled through either API
        tower = (REPO / "plans" / "tower.yaml").read_text()
        long = one.post("/api/v1/jobs?cell=a", content=tower.encode(), headers=YAML).json()
        path = f"/api/v1/jobs/{long['id']}"

        def reach(client: httpx.Client, state: str) -> dict[str, object]:
            deadline = time.monotonic() + 240
            while (got := client.get(path).json())["state"] != state:
                assert time.monotonic() < deadline, (state, got)
                time.sleep(0.1)
            return got  # type: ignore[no-any-return]

        reach(two, "running")
        assert one.post(path + "/pause").status_code == 200
        reach(two, "paused")
        assert one.post(path + "/pause").status_code == 409  # paused already
        assert two.post(path + "/resume").status_code == 200
        reach(one, "running")
        assert one.post(path + "/cancel").status_code == 200
        ended = reach(two, "cancelled")
        assert ended["cell"] == "a"
    finally:
        one.close()
        two.close()


def test_an_api_without_a_cell_needs_a_store_that_announces(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "eif_exec", "serve", "--data", str(tmp_path)],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 2
    assert "--store postgresql://" in out.stderr
