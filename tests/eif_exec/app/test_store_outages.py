"""The store-fault suite: two ``eif-exec worker`` processes (simulated cells) and a fleet API
on a real PostgreSQL (a server of this module's own, since it is restarted, stopped and
has its connections cut) with six jobs, two of them mid-job when the store fails:

- ``pg_ctl restart -m fast``;
- ``pg_ctl stop -m fast``, down for some seconds, then started again;
- ``pg_terminate_backend`` of every connection.

Each time: the six jobs complete, no step finished twice, the workers live on; the API
answers throughout, a 503 with ``Retry-After`` naming the store while it is down (``/readyz``
too, ``/healthz`` a 200). No wall-clock threshold: the deadlines only guard against hangs;
what held a request before (the pool's 10 s wait for a connection, or its wait while it
backed off before replacing the connections a restart cut) is checked where it happens:
every wait of the API's store for a pooled connection is ``API_WAIT_S`` at most.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from api import app as api_app
from api.server import BackgroundServer
from api.settings import Settings
from eif_exec.events import JobStateChanged, StepFinished
from eif_exec.store import JobStore, open_store
from eif_exec.store.retry import API_WAIT_S

from ...conftest import PLANS
from ...pgserver import NOT_INSTALLED, PgServer, find_bin
from .test_worker_cli import TERMINAL, TWO, Workers, submit, wait

pytestmark = pytest.mark.timeout(600)

REQUEST_DEADLINE_S = 60.0
"""The probe's requests: only against a hang (a 5 s deadline, meant against the pool's 10 s
wait, failed at load 25-30: the machine, not the store)."""

POOL_WAITS: list[float | None] = []
"""Each timeout the API's store gave its pool's ``getconn`` (``api_pool_waits``)."""


@pytest.fixture(autouse=True)
def api_pool_waits(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[float | None]]:
    """The API's store with its pool's waits for a connection recorded (``POOL_WAITS``)."""

    def recorded(where: str | Path, *, wait_s: float | None = None) -> JobStore:
        store = open_store(where, wait_s=wait_s)
        pool = getattr(store, "_pool", None)
        if pool is not None:
            getconn = pool.getconn

            def waited(timeout: float | None = None) -> Any:
                POOL_WAITS.append(timeout)
                return getconn(timeout=timeout)

            monkeypatch.setattr(pool, "getconn", waited)
        return store

    monkeypatch.setattr(api_app, "open_store", recorded)
    POOL_WAITS.clear()
    yield POOL_WAITS
    POOL_WAITS.clear()


@pytest.fixture
def server() -> Iterator[PgServer]:
    bindir = find_bin()
    if bindir is None:
        pytest.skip(NOT_INSTALLED)
    pg = PgServer(bindir).start()
    try:
        yield pg
    finally:
        pg.stop()


class ApiProbe:
    """Polls the fleet API (a job list, /readyz, /healthz) until stopped; keeps what each
    request answered and how long it took."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.answers: list[tuple[str, int, float, str | None, str]] = []
        self.failures: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> ApiProbe:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(3 * REQUEST_DEADLINE_S + 10)  # a round of its three requests

    def _run(self) -> None:
        with httpx.Client(base_url=self.url, timeout=REQUEST_DEADLINE_S) as c:
            while not self._stop.is_set():
                for path in ("/api/v1/jobs", "/readyz", "/healthz"):
                    t0 = time.monotonic()
                    try:
                        r = c.get(path)
                    except httpx.HTTPError as exc:
                        self.failures.append(f"{path}: {type(exc).__name__}: {exc}")
                        continue
                    took = time.monotonic() - t0
                    self.answers.append(
                        (path, r.status_code, took, r.headers.get("retry-after"), r.text[:300])
                    )
                self._stop.wait(0.1)


def check_jobs(store: JobStore, ids: list[str]) -> None:
    for job_id in ids:
        job = store.get_job(job_id)
        assert job.state == "completed", (job_id, job.state, job.reason, job.error)
        events = store.events(job_id)
        finished = [e.step_id for e in events if isinstance(e, StepFinished) and e.ok]
        assert len(finished) == len(set(finished)), f"{job_id}: a step finished twice"
        assert len(finished) == job.steps_total, (job_id, len(finished), job.steps_total)
        rows = [s.step_id for s in store.steps(job_id) if s.ok]
        assert sorted(rows) == sorted(finished), f"{job_id}: steps rows differ from events"
        states = [e.state for e in events if isinstance(e, JobStateChanged)]
        assert states[0] == "running", states
        assert states[-1] == "completed", states


def run_fault(
    server: PgServer, tmp_path: Path, fault: Callable[[PgServer], None], *, down: bool
) -> ApiProbe:
    url = server.new_database()
    tower = (PLANS / "tower.yaml").read_text()
    workers = Workers(url, tmp_path)
    settings = Settings(store=url, data_dir=tmp_path / "api", record=False, port=0)
    try:
        with open_store(url) as store, BackgroundServer(settings) as api:
            jobs = [submit(store, tower, "tower.yaml", None) for _ in range(2)]
            jobs += [submit(store, TWO, "two.yaml", None) for _ in range(4)]
            ids = [j.id for j in jobs]
            procs = [workers.start("a"), workers.start("b")]
            # both workers mid-job (a tower each, some steps in)
            wait(store, ids[0], lambda j: j.cursor >= 3, "3 steps in")
            wait(store, ids[1], lambda j: j.cursor >= 3, "3 steps in")
            with ApiProbe(api.url) as probe:
                time.sleep(0.5)
                fault(server)
                for job_id in ids:
                    wait(store, job_id, lambda j: j.state in TERMINAL, "finished", 300)
                time.sleep(0.5)
            check_jobs(store, ids)
            held = [
                e.reason
                for job_id in ids
                for e in store.events(job_id)
                if isinstance(e, JobStateChanged) and e.state == "paused"
            ]
            if down:  # the running jobs waited at a safe point, saying why
                assert any("store is unreachable" in (r or "") for r in held), held
            for proc in procs:
                assert proc.poll() is None, proc.communicate()
            cells = {c.name: c for c in store.cells()}
            assert set(cells) == {"a", "b"}
    finally:
        workers.stop_all()
    assert not probe.failures, probe.failures[:5]
    # no request waited for the pool longer than the API's wait (then a 503 or a connection
    # of its own), through the fault and the pool's replacing its connections
    assert POOL_WAITS, "the API's store never asked its pool for a connection"
    assert all(w is not None and w <= API_WAIT_S for w in POOL_WAITS), max(
        POOL_WAITS, key=lambda w: float("inf") if w is None else w
    )
    if down:
        unavailable = [a for a in probe.answers if a[1] == 503]
        assert unavailable, "no 503 while the store was down"
        for path, _status, _took, retry_after, text in unavailable:
            assert path != "/healthz", "the process is alive: /healthz stays 200"
            assert retry_after is not None, (path, text)
            assert "store" in text, text
        assert {a[1] for a in probe.answers if a[0] == "/healthz"} == {200}
    assert {a[1] for a in probe.answers} <= {200, 503}, {a[:2] for a in probe.answers}
    took = sorted(a[2] for a in probe.answers)
    print(f"API answers: {len(took)}, median {took[len(took) // 2]:.3f} s, max {took[-1]:.3f} s")
    return probe


def test_a_fast_restart_mid_job(server: PgServer, tmp_path: Path) -> None:
    run_fault(server, tmp_path, PgServer.restart_fast, down=False)


def test_the_store_stopped_for_ten_seconds_mid_job(server: PgServer, tmp_path: Path) -> None:
    def stop_for_a_while(pg: PgServer) -> None:
        pg.halt()
        time.sleep(10)
        pg.resume()

    run_fault(server, tmp_path, stop_for_a_while, down=True)


def test_every_connection_terminated_mid_job(server: PgServer, tmp_path: Path) -> None:
    def cut(pg: PgServer) -> None:
        assert pg.terminate_all() > 0

    run_fault(server, tmp_path, cut, down=False)


def test_a_lease_not_renewed_in_time_stops_the_arm_and_is_taken_again(
    server: PgServer, tmp_path: Path
) -> None:
    """The store down longer than the lease (6 s here): the worker stops its arm when it
    could not renew for two thirds of it (4 s), before anyone could take the cell; when the
    store is back it takes the lease again, and its job, interrupted, is resumed and
    completes: no step finished twice."""
    url = server.new_database()
    workers = Workers(url, tmp_path)
    try:
        with open_store(url) as store:
            job = submit(store, (PLANS / "tower.yaml").read_text(), "tower.yaml", None)
            proc = workers.start("a", "--lease", "6")
            wait(store, job.id, lambda j: j.cursor >= 3, "3 steps in")
            server.halt()
            time.sleep(9)  # past the lease
            server.resume()
            wait(store, job.id, lambda j: j.state in TERMINAL, "finished", 300)
            check_jobs(store, [job.id])
            states = [
                (e.state, e.reason or "")
                for e in store.events(job.id)
                if isinstance(e, JobStateChanged)
            ]
            interrupted = [r for s, r in states if s == "interrupted"]
            assert interrupted, states
            assert any("lease" in r for r in interrupted), states
            assert proc.poll() is None
    finally:
        workers.stop_all()
    err = workers.errors[proc.pid]
    stopped = err.find("stopping the arm")
    retaken = err.find("the lease is taken again")
    assert 0 <= stopped < retaken, err[-3000:]


def test_a_second_worker_of_the_same_name_is_refused_after_the_lock_is_cut(
    server: PgServer, tmp_path: Path
) -> None:
    """The cell's lock connection cut (``pg_terminate_backend``): a second ``--name a`` gets
    the lock but not the lease, which the first goes on renewing: refused after waiting
    out one lease, while the first finishes its job alone."""
    url = server.new_database()
    workers = Workers(url, tmp_path)
    try:
        with open_store(url) as store:
            job = submit(store, (PLANS / "tower.yaml").read_text(), "tower.yaml", None)
            first = workers.start("a", "--lease", "4")
            wait(store, job.id, lambda j: j.cursor >= 2, "2 steps in")
            assert server.terminate_all() > 0
            second = workers.start("a", "--lease", "4")
            _out, err = second.communicate(timeout=120)
            assert second.returncode != 0
            assert "cell 'a' has a worker already" in err, err[-2000:]
            wait(store, job.id, lambda j: j.state in TERMINAL, "finished", 300)
            check_jobs(store, [job.id])
            assert first.poll() is None
            assert {c.worker for c in store.cells()} == {store.cells()[0].worker}
            assert store.cells()[0].worker.endswith(f":{first.pid}")
    finally:
        workers.stop_all()


def test_orphaned_jobs_are_rescued_and_can_be_cancelled_or_resumed_from_the_api(
    server: PgServer, tmp_path: Path
) -> None:
    """A worker SIGKILLed mid-job: once its lease (4 s) expires the API's rescuer marks its
    job interrupted; the API then resumes it (the next worker of its cell runs it to the
    end). A cancel asked while the dead worker's lease still ran is applied by the rescue:
    the job is cancelled, not left running for good."""
    url = server.new_database()
    tower = (PLANS / "tower.yaml").read_text()
    workers = Workers(url, tmp_path)
    settings = Settings(store=url, data_dir=tmp_path / "api", record=False, port=0)
    try:
        with (
            open_store(url) as store,
            BackgroundServer(settings) as api,
            httpx.Client(base_url=api.url, timeout=REQUEST_DEADLINE_S) as c,
        ):
            first = submit(store, tower, "tower.yaml", None)
            second = submit(store, tower, "tower.yaml", None)
            a = workers.start("a", "--lease", "4")
            wait(store, first.id, lambda j: j.cursor >= 2, "2 steps in")
            a.send_signal(signal.SIGKILL)
            a.wait(30)
            assert store.get_job(first.id).state == "running"  # as the dead worker left it
            wait(store, first.id, lambda j: j.state == "interrupted", "rescued", 60)
            reason = store.get_job(first.id).reason or ""
            assert "orphaned: the lease of" in reason, reason
            r = c.post(f"/api/v1/jobs/{first.id}/resume")
            assert r.status_code == 200, r.text
            b = workers.start("a", "--lease", "4")
            wait(store, second.id, lambda j: j.cursor >= 2, "2 steps in", 300)
            b.send_signal(signal.SIGKILL)
            b.wait(30)
            r = c.post(f"/api/v1/jobs/{second.id}/cancel")
            assert r.status_code == 200, r.text
            wait(store, second.id, lambda j: j.state == "cancelled", "cancelled", 60)
            assert "lease" in (store.get_job(second.id).reason or "")
            events = store.events(first.id)
            states = [e.state for e in events if isinstance(e, JobStateChanged)]
            assert states[:3] == ["running", "interrupted", "running"], states
            finished = [e.step_id for e in events if isinstance(e, StepFinished) and e.ok]
            assert len(finished) == len(set(finished))
    finally:
        workers.stop_all()
