"""The cell service across a restart of the simulated cell, over real sockets: the queue
holds while the cell is gone, and runs when it is back (issue 13, finding 4)."""

from __future__ import annotations

import time
from pathlib import Path

from eif_exec.cell.devices import build_cell
from eif_exec.executor.cellservice import CellService
from eif_exec.plan.expand import ResolvedPlan
from eif_exec.store.sqlite import SqliteStore
from sim.cell import SimCell, empty_world
from sim.config import SimConfig, SimPorts
from tests.eif_exec.executor.conftest import TIME_SCALE, TWO


def test_queued_jobs_wait_for_a_restarted_cell_instead_of_failing(tmp_path: Path) -> None:
    sim = SimCell(SimConfig(time_scale=TIME_SCALE), empty_world())
    sim.start()
    current = [sim]

    def stage(rp: ResolvedPlan, done: set[str]) -> None:
        current[0].stage(rp, done)

    with SqliteStore(tmp_path / "eif.sqlite") as store, build_cell(sim.cell_config()) as cell:
        service = CellService(store, cell, tmp_path, record=False, stage=stage)
        service.start()
        try:
            sim.stop()  # the cell restarts: every peer gone
            jobs = [service.submit(TWO, "two.yaml", "yaml") for _ in range(2)]
            deadline = time.monotonic() + 120
            while service.reconnect_attempts < 2 and time.monotonic() < deadline:
                time.sleep(0.05)
            states = [store.get_job(j.id).state for j in jobs]
            assert "failed" not in states  # today each fails in 0.1 s ("tool: not connected")
            assert states[1] == "queued"
            assert service.connection == "reconnecting"
            # back on the same ports, a fresh world
            again = SimCell(
                SimConfig(time_scale=TIME_SCALE, ports=SimPorts(**sim.ports)), empty_world()
            )
            again.start()
            current[0] = again
            try:
                resumes = 0
                while time.monotonic() < deadline:
                    states = [store.get_job(j.id).state for j in jobs]
                    for job, state in zip(jobs, states, strict=True):
                        # the one the restart cut off (and, on a slow machine, one a camera
                        # timeout cut off twice): resumable, as an operator would
                        if state == "interrupted" and resumes < 4 and service.running is None:
                            service.resume(job.id)
                            resumes += 1
                    if all(s == "completed" for s in states):
                        break
                    time.sleep(0.1)
                assert states == ["completed", "completed"]
                assert str(service.connection) == "connected"
            finally:
                service.stop()
                again.stop()
        finally:
            service.stop()
            sim.stop()
