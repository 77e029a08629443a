"""What a fault does to a job (issue 13): a full store or recording disk, a lost cell under
the service's queue, a resume's story in the recording. Fake devices, real SQLite and MCAP
files."""

from __future__ import annotations

import errno
import time
from pathlib import Path
from typing import Any

import pytest

from eif_exec.events import Event, JobStateChanged, LogLine
from eif_exec.executor.cellservice import CellService
from eif_exec.executor.runner import JobControl
from eif_exec.executor.service import run_stored_job
from eif_exec.plan.expand import ResolvedPlan
from eif_exec.recorder import read_any
from eif_exec.store.base import StoreError
from eif_exec.store.sqlite import SqliteStore
from sim.populate import world_from_plan
from tests.eif_exec.executor.bench import bench
from tests.eif_exec.executor.test_job_unit import at_safe_height


class FillingStore(SqliteStore):
    """A store whose disk fills up after ``room`` more events."""

    def __init__(self, path: Path, room: int) -> None:
        super().__init__(path)
        self.room = room

    def persist(self, event: Event) -> None:
        if self.room <= 0:
            raise StoreError(f"{self.path}: database or disk is full")
        self.room -= 1
        super().persist(event)


def test_a_full_store_stops_the_job_lifted_clear_with_the_stores_error(tmp_path: Path) -> None:
    b = bench()
    store = FillingStore(tmp_path / "eif.sqlite", room=10**6)
    with store:
        job = store.create_job(program=b.program, source_text=b.text, source_format="yaml")

        def fill(e: object) -> None:
            if isinstance(e, JobStateChanged) and e.state == "running":
                store.room = 3  # a few events into the first step

        b.listen(fill)
        recording = tmp_path / "job.mcap"
        with pytest.raises(StoreError, match="disk is full"):
            run_stored_job(store, job.id, b.cell, recording=recording, listeners=(fill,))
        assert store.get_job(job.id).state == "running"  # it could not even write that
        assert at_safe_height(b)  # but the arm is clear of the structure
        store.room = 10**6  # space freed: the next start marks it interrupted, resumable
        assert store.mark_interrupted() == [job.id]
        record = run_stored_job(store, job.id, b.cell, recording=recording)
        assert record.state == "completed"
        # the recording tells the whole story, the interruption the store wrote included
        events = read_any(recording).events()
        states = [(e.state, e.reason) for e in events if isinstance(e, JobStateChanged)]
        assert ("interrupted", "service stopped") in states
        assert states[-1][0] == "completed"


def test_a_lost_recording_is_an_event_a_flag_and_never_silent(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    b = bench()
    seen: list[Any] = []
    with SqliteStore(tmp_path / "eif.sqlite") as store:
        job = store.create_job(program=b.program, source_text=b.text, source_format="yaml")
        written = 0
        real_open = open

        class Full:
            """The recording's file on a disk that fills after 20 kB."""

            def __init__(self, f: Any) -> None:
                self.f = f

            def write(self, data: bytes) -> int:
                nonlocal written
                written += len(data)
                if written > 20_000:
                    raise OSError(errno.ENOSPC, "No space left on device")
                return int(self.f.write(data))

            def __getattr__(self, name: str) -> Any:
                return getattr(self.f, name)

        def fake_open(path: Any, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
            f = real_open(path, mode, *args, **kwargs)
            return Full(f) if str(path).endswith(".mcap") and "w" in mode else f

        monkeypatch.setattr("eif_exec.recorder.mcap_recorder.open", fake_open, raising=False)
        record = run_stored_job(store, job.id, b.cell, recording=tmp_path / "job.mcap",
                                listeners=(seen.append,))  # fmt: skip
        events = store.events(job.id)
    assert record.state == "completed"  # the job goes on: the store has everything
    assert "No space left" in str(record.options.get("recording_error"))
    lost = [e for e in events if isinstance(e, LogLine) and "recording" in e.message]
    assert len(lost) == 1
    assert lost[0].level == "error"
    assert any(isinstance(e, LogLine) and e.level == "error" for e in seen)


def test_the_queue_waits_for_a_lost_cell_and_runs_when_it_is_back(tmp_path: Path) -> None:
    b = bench()
    with SqliteStore(tmp_path / "eif.sqlite") as store:

        def stage(rp: ResolvedPlan, done: set[str]) -> None:
            fresh = world_from_plan(rp)  # a fresh board for each job, as the sim cell's
            b.world.restage(fresh.plates, fresh.bricks, fresh.seed)

        b.camera.disconnect()
        b.camera.unreachable = True  # the cell is gone (restarting)
        service = CellService(store, b.cell, tmp_path, record=False, stage=stage,
                              loader=lambda text, name, fmt: b.plan)  # fmt: skip
        service.start()
        try:
            first = service.submit(b.text, "one.yaml", "yaml")
            second = service.submit(b.text, "one.yaml", "yaml")
            deadline = time.monotonic() + 60
            while service.reconnect_attempts < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert service.connection == "reconnecting"
            assert service.reconnect_attempts >= 2
            assert "unreachable" in str(service.connection_error)
            # the queue holds: nothing failed, nothing ran
            assert [store.get_job(j.id).state for j in (first, second)] == ["queued", "queued"]
            b.camera.unreachable = False  # the cell is back
            while time.monotonic() < deadline:
                states = [store.get_job(j.id).state for j in (first, second)]
                if states == ["completed", "completed"]:
                    break
                time.sleep(0.1)
            assert states == ["completed", "completed"]
            assert str(service.connection) == "connected"  # (a mypy narrowing above)
            assert service.reconnect_attempts == 0
        finally:
            service.stop()


def test_a_job_interrupted_by_a_lost_device_resumes_and_repeats_no_finished_step(
    tmp_path: Path,
) -> None:
    b = bench()
    with SqliteStore(tmp_path / "eif.sqlite") as store:
        job = store.create_job(program=b.program, source_text=b.text, source_format="yaml")
        calls = b.tool.calls["force_n"]
        b.tool.fail("disconnect", at=calls + 3, method="force_n")  # mid-press of the pick

        def gone(e: object) -> None:
            if isinstance(e, LogLine) or not hasattr(e, "device"):
                return
            b.tool.unreachable = True

        record = run_stored_job(store, job.id, b.cell, recording=None, listeners=(gone,))
        assert record.state == "interrupted"
        assert (record.reason or "").startswith("device lost: tool")
        done = [s.step_id for s in store.steps(job.id)]
        b.tool.unreachable = False
        b.cell.reconnect("tool")
        record = run_stored_job(store, job.id, b.cell, recording=None, control=JobControl())
        assert record.state == "completed"
        steps = [s.step_id for s in store.steps(job.id)]
    assert steps[: len(done)] == done
    assert len(steps) == len(set(steps))  # no finished step repeated
