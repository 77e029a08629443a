"""The retention of finished jobs: ``retention_days`` and ``retention_bytes`` enforced at
start and every ``retention_every_s``, each deletion logged (the service's log, and the
audit log as done by ``retention``).

A finished job (completed, failed, cancelled) is deleted with its files (``job_files``:
its recording and the video made of it) once it finished more than ``retention_days``
ago, and, while the finished jobs' files take more than ``retention_bytes``, the job
finished longest ago goes first. Audit entries and deliveries older than
``retention_days`` go too. Queued, running, paused and interrupted jobs are never touched.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from api.settings import Settings
from eif_exec.store.base import AuditRecord, JobNotFoundError, JobStore, StoreError

log = logging.getLogger(__name__)

DAY_NS = 86_400 * 10**9
PAGE = 1000
ALL = 10**9
ACTOR = "retention"
"""The name the audit log gives the retention's deletions."""


def recordings_dir(data_dir: Path) -> Path:
    return data_dir / "recordings"


def job_files(data_dir: Path, job_id: str) -> list[Path]:
    """The files a job has under ``data_dir``: ``recordings/ID.*`` (the MCAP recording, its
    video ``ID.timelapse.webm``). ``job_id`` is a stored id (16 of ``[0-9a-z]``)."""
    folder = recordings_dir(data_dir)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.glob(f"{job_id}.*") if p.is_file())


def files_size(paths: list[Path]) -> int:
    total = 0
    for p in paths:
        with contextlib.suppress(OSError):
            total += p.stat().st_size
    return total


def delete_job_and_files(store: JobStore, data_dir: Path, job_id: str) -> int:
    """Delete a finished job (``NotFinishedError`` otherwise: nothing deleted) and then its
    files; the bytes the files took. A file that cannot be removed is logged."""
    files = job_files(data_dir, job_id)
    size = files_size(files)
    store.delete_job(job_id)
    for p in files:
        try:
            p.unlink(missing_ok=True)
        except OSError as exc:
            log.warning("job %s deleted, but not its file %s: %s", job_id, p, exc)
    return size


@dataclass
class RetentionRun:
    """What one run deleted."""

    jobs: list[str] = field(default_factory=list)
    bytes_freed: int = 0
    log_rows: int = 0


class Retention:
    """The retention of one app (see the module docstring)."""

    def __init__(
        self, settings: Settings, store: JobStore, clock: Callable[[], int] = time.time_ns
    ):
        self.store = store
        self.data_dir = settings.data_dir
        self.days = settings.retention_days
        self.max_bytes = settings.retention_bytes
        self.every_s = settings.retention_every_s
        self.clock = clock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def enabled(self) -> bool:
        return self.days is not None or self.max_bytes is not None

    def _delete(self, job_id: str, why: str, run: RetentionRun) -> int:
        try:
            size = delete_job_and_files(self.store, self.data_dir, job_id)
        except JobNotFoundError:  # another API process on the store took it first
            return 0
        run.jobs.append(job_id)
        run.bytes_freed += size
        log.info("retention: job %s deleted with %d bytes of files (%s)", job_id, size, why)
        try:
            self.store.add_audit(
                AuditRecord(
                    self.clock(), ACTOR, "system", "DELETE", f"/api/v1/jobs/{job_id}", 204, None
                )
            )
        except StoreError as exc:
            log.warning("retention: the deletion of job %s not in the audit log: %s", job_id, exc)
        return size

    def run_once(self) -> RetentionRun:
        """One pass: by age, then by size (``StoreError`` if the store fails meanwhile)."""
        run = RetentionRun()
        now = self.clock()
        if self.days is not None:
            cutoff = now - int(self.days * DAY_NS)
            while True:
                page = self.store.finished_jobs(before_ns=cutoff, limit=PAGE)
                for job in page:
                    self._delete(job.id, f"finished over {self.days:g} days ago", run)
                if len(page) < PAGE:
                    break
            run.log_rows = self.store.prune_logs(cutoff)
        if self.max_bytes is not None:
            # every finished job, oldest first, with the size of its files (a few bytes
            # each: a store of a million finished jobs is a few tens of MB here, once a run)
            finished = [
                (j.id, files_size(job_files(self.data_dir, j.id)))
                for j in self.store.finished_jobs(limit=ALL)
            ]
            total = sum(size for _, size in finished)
            for job_id, _size in finished:
                if total <= self.max_bytes:
                    break
                total -= self._delete(
                    job_id, f"the finished jobs' files took more than {self.max_bytes} bytes", run
                )
        if run.jobs or run.log_rows:
            log.info("retention: %d finished jobs deleted (%d bytes), %d audit and delivery rows",
                     len(run.jobs), run.bytes_freed, run.log_rows)  # fmt: skip
        return run

    def start(self) -> Callable[[], None]:
        """Run now and every ``every_s`` on a thread of its own; the function that stops it."""
        if not self.enabled:
            return lambda: None

        def loop() -> None:
            while True:
                try:
                    self.run_once()
                except StoreError as exc:
                    log.warning("retention: not enforced this time: %s", exc)
                if self._stop.wait(self.every_s):
                    return

        self._thread = threading.Thread(target=loop, name="eif-retention", daemon=True)
        self._thread.start()

        def stop() -> None:
            self._stop.set()
            if self._thread is not None:
                self._thread.join()

        return stop
